"""Test publisher for the ``servo-sil topic`` tests: known messages at a known rate, bounded run.

Publishes ``sensor_msgs/JointState`` on ``/joint_states`` at ``--rate`` Hz (reliable, volatile,
depth 10; header stamps advance 1 ms per message whatever the rate), one
``trajectory_msgs/JointTrajectory`` on ``/servo/reference`` with a reliable, transient-local
publisher (so only a subscriber that asks for transient-local gets it after the fact), and
subscribes to ``/servo/test/effort_command``.
Exits by itself after ``--duration`` seconds, or on SIGINT/SIGTERM.

Run: ``python test/servo_sil/topic_publisher.py --rate 200 --duration 20``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_node import shut_down

NODE_NAME = "topic_test_publisher"
STATE_TOPIC = "/joint_states"
REFERENCE_TOPIC = "/servo/reference"
COMMAND_TOPIC = "/servo/test/effort_command"
JOINT = "servo_joint"
FRAME = "test_frame"
POSITION = 0.25
VELOCITY = -1.5
EFFORT = 0.125
REFERENCE_POSITION = 1.0
REFERENCE_VELOCITY = 0.5


def main(argv: list[str] | None = None) -> int:
    """Publish until ``--duration`` has passed; print ``ready`` once everything is created."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rate", type=float, default=200.0, help="JointState rate, Hz")
    parser.add_argument("--duration", type=float, default=20.0, help="run time, s")
    args = parser.parse_args(argv)

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    def on_sigterm(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_sigterm)
    rclpy.init()
    node = rclpy.create_node(NODE_NAME)
    state_publisher = node.create_publisher(JointState, STATE_TOPIC, 10)
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    reference_publisher = node.create_publisher(JointTrajectory, REFERENCE_TOPIC, latched)
    node.create_subscription(JointState, COMMAND_TOPIC, lambda _msg: None, 10)

    reference = JointTrajectory()
    reference.header.frame_id = FRAME
    reference.joint_names = [JOINT]
    point = JointTrajectoryPoint()
    point.positions = [REFERENCE_POSITION]
    point.velocities = [REFERENCE_VELOCITY]
    point.accelerations = [0.0]
    point.time_from_start.nanosec = 1_000_000
    reference.points = [point]
    reference_publisher.publish(reference)

    sequence = 0

    def publish_state() -> None:
        nonlocal sequence
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(sequence * 1_000_000, 10**9)
        msg.header.frame_id = FRAME
        msg.name = [JOINT]
        msg.position = [POSITION]
        msg.velocity = [VELOCITY]
        msg.effort = [EFFORT]
        state_publisher.publish(msg)
        sequence += 1

    node.create_timer(1.0 / args.rate, publish_state)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("ready", flush=True)
    end = time.monotonic() + args.duration
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shut_down(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
