"""Test helper: a plain rclpy node with ``use_sim_time`` that subscribes to /joint_states.

``python sim_time_subscriber.py OUT.json COUNT TIMEOUT``: prints ``subscribed`` once its
subscription exists, then records for each JointState its header stamp and the node's clock at
reception (ns) until COUNT arrived, TIMEOUT s passed, or 2 s passed without one after the first;
writes them to OUT.json as ``{"stamps": [...], "clock": [...]}``.
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


def main(out: str, count: str, timeout: str) -> int:
    rclpy.init()
    node = rclpy.create_node(
        "sim_time_subscriber", parameter_overrides=[Parameter("use_sim_time", value=True)]
    )
    stamps: list[int] = []
    clock: list[int] = []

    def take(message: JointState) -> None:
        stamps.append(message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec)
        clock.append(node.get_clock().now().nanoseconds)

    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, "/joint_states", take, qos)
    print("subscribed", flush=True)
    deadline = time.monotonic() + float(timeout)
    last = time.monotonic()
    while len(stamps) < int(count) and time.monotonic() < deadline:
        before = len(stamps)
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(stamps) > before:
            last = time.monotonic()
        elif stamps and time.monotonic() - last > 2.0:
            break
    with open(out, "w", encoding="utf-8") as stream:
        json.dump({"stamps": stamps, "clock": clock}, stream)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
