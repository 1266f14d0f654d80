"""Test helper: a stand-in "smc" controller that answers every state with a scripted torque.

Step k % 10 == 3: NaN; == 5: +Inf; == 7: 1e6 N m (beyond max_torque); otherwise 1.0 N m.
"""

from __future__ import annotations

import math

import rclpy
from sensor_msgs.msg import JointState

from servo_sil import interfaces
from servo_sil.ros.messages import STREAM_QOS, SampleClock, effort_msg, stamp_ns_of
from servo_sim.parameters import load_parameters

SCRIPT = {3: math.nan, 5: math.inf, 7: 1e6}


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("bad_controller")
    clock = SampleClock(load_parameters("simulation")["control_period"])
    publisher = node.create_publisher(JointState, interfaces.command_topic("smc"), STREAM_QOS)

    def answer(msg: JointState) -> None:
        stamp = stamp_ns_of(msg.header.stamp)
        torque = SCRIPT.get(clock.step_of(stamp) % 10, 1.0)
        publisher.publish(effort_msg(stamp, torque, "smc"))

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
