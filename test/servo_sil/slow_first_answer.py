"""Test helper: a stand-in "smc" controller whose first answer takes ``sys.argv[1]`` seconds
(a law that warms up), then answers every state at once with 1 N m."""

from __future__ import annotations

import sys
import time

import rclpy
from sensor_msgs.msg import JointState

from servo_sil import interfaces
from servo_sil.ros.messages import STREAM_QOS, effort_msg, stamp_ns_of


def main() -> None:
    delay = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("slow_first_answer")
    publisher = node.create_publisher(JointState, interfaces.command_topic("smc"), STREAM_QOS)
    answered = False

    def answer(msg: JointState) -> None:
        nonlocal answered
        if not answered:
            time.sleep(delay)
            answered = True
        publisher.publish(effort_msg(stamp_ns_of(msg.header.stamp), 1.0, "smc"))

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
