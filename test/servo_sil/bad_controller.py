"""Test helper: a stand-in "smc" controller (``python bad_controller.py [BEHAVIOUR [ARG]]``).

``scripted`` (the default) answers every state with a scripted torque: step k % 10 == 3: NaN;
== 5: +Inf; == 7: 1e6 N m (beyond max_torque); otherwise 1.0 N m. ``slow-first S`` takes S
seconds over its first answer (a law that warms up), then answers every state with 1.0 N m.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

import rclpy
from sensor_msgs.msg import JointState

from servo_sil import interfaces
from servo_sil.ros.messages import STREAM_QOS, SampleClock, effort_msg, stamp_ns_of
from servo_sim.parameters import load_parameters

SCRIPT = {3: math.nan, 5: math.inf, 7: 1e6}


def scripted() -> Callable[[int], float]:
    """Torque of the scripted stand-in for a stamp."""
    clock = SampleClock(load_parameters("simulation")["control_period"])
    return lambda stamp: SCRIPT.get(clock.step_of(stamp) % 10, 1.0)


def slow_first(delay: float) -> Callable[[int], float]:
    """1 N m for every stamp, the first one ``delay`` s late."""
    answered = False

    def torque(_stamp: int) -> float:
        nonlocal answered
        if not answered:
            time.sleep(delay)
            answered = True
        return 1.0

    return torque


def main() -> None:
    behaviour = sys.argv[1] if len(sys.argv) > 1 else "scripted"
    torque = slow_first(float(sys.argv[2])) if behaviour == "slow-first" else scripted()
    rclpy.init()
    node = rclpy.create_node("bad_controller")
    publisher = node.create_publisher(JointState, interfaces.command_topic("smc"), STREAM_QOS)

    def answer(msg: JointState) -> None:
        stamp = stamp_ns_of(msg.header.stamp)
        publisher.publish(effort_msg(stamp, torque(stamp), "smc"))

    node.create_subscription(JointState, interfaces.JOINT_STATE_TOPIC, answer, STREAM_QOS)
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
