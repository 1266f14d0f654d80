"""Test helper process: publishes a known number of messages on the graph's topics at a fixed rate.

Every tick k publishes one message on each topic of ``graph_topics(controllers)``: ``/clock`` at
k periods, stamped JointStates whose ``position[0]`` is k, and a JointTrajectory whose point holds
k. Publishing starts once every publisher has a subscriber (plus ``--settle`` seconds) and the
report (JSON) lists what was published per topic and the wall time of each tick.

Run: ``python graph_publisher.py --count 2000 --controllers smc --report out.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from servo_sil.interfaces import CLOCK_TYPE, JOINT_NAME, REFERENCE_TYPE, GraphNames, graph_topics

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ros_node import shut_down

#: The graph's full topic names (root namespace).
REFERENCE_TOPIC = GraphNames().reference
NS = 1_000_000_000


def qos_for(topic: str, depth: int = 1000) -> QoSProfile:
    """The graph's QoS: reliable and deep; the reference also transient-local."""
    durability = (
        DurabilityPolicy.TRANSIENT_LOCAL if topic == REFERENCE_TOPIC else DurabilityPolicy.VOLATILE
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


def message(msgtype: str, k: int, period_ns: int):
    """Message number ``k`` of a topic of type ``msgtype``."""
    stamp_ns = k * period_ns
    stamp = Time(sec=stamp_ns // NS, nanosec=stamp_ns % NS)
    if msgtype == CLOCK_TYPE:
        return Clock(clock=stamp)
    if msgtype == REFERENCE_TYPE:
        msg = JointTrajectory()
        msg.header.stamp = stamp
        msg.joint_names = [JOINT_NAME]
        msg.points = [JointTrajectoryPoint(positions=[float(k)], velocities=[0.5 * k])]
        return msg
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [JOINT_NAME]
    msg.position = [float(k)]
    msg.velocity = [k * 1e-3]
    msg.effort = [-float(k)]
    return msg


def main(argv: list[str] | None = None) -> int:
    """Publish, then write the report."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--count", type=int, default=1000, help="ticks to publish")
    parser.add_argument("--rate", type=float, default=1000.0, help="ticks per second")
    parser.add_argument("--controllers", nargs="*", default=["smc"])
    parser.add_argument("--topics", nargs="*", help="only these topics of the graph")
    parser.add_argument("--settle", type=float, default=0.5, help="s after subscribers match")
    parser.add_argument("--linger", type=float, default=1.0, help="s to stay up after the end")
    parser.add_argument("--wait", type=float, default=30.0, help="s to wait for subscribers")
    parser.add_argument("--depth", type=int, default=1000, help="publisher history depth")
    parser.add_argument(
        "--wait-acked", type=float, default=0.0, help="s to wait for every subscriber's acks"
    )
    parser.add_argument("--report", required=True, help="JSON report path")
    args = parser.parse_args(argv)

    rclpy.init(args=[])
    node = rclpy.create_node("graph_publisher")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    topics = graph_topics(args.controllers)
    if args.topics:
        topics = {t: topics[t] for t in args.topics}
    types = {"rosgraph_msgs/msg/Clock": Clock, "sensor_msgs/msg/JointState": JointState}
    types["trajectory_msgs/msg/JointTrajectory"] = JointTrajectory
    publishers = {
        t: node.create_publisher(types[ty], t, qos_for(t, args.depth)) for t, ty in topics.items()
    }
    period_ns = round(NS / args.rate)
    report: dict[str, object] = {"topics": {t: 0 for t in topics}, "tick_wall_ns": []}
    try:
        deadline = time.monotonic() + args.wait
        while any(p.get_subscription_count() == 0 for p in publishers.values()):
            if time.monotonic() > deadline:
                print("no subscribers", file=sys.stderr)
                return 3
            executor.spin_once(timeout_sec=0.02)
        end_settle = time.monotonic() + args.settle
        while time.monotonic() < end_settle:
            executor.spin_once(timeout_sec=0.02)
        ticks: list[int] = report["tick_wall_ns"]  # type: ignore[assignment]
        counts: dict[str, int] = report["topics"]  # type: ignore[assignment]
        start = time.monotonic()
        for k in range(args.count):
            due = start + k / args.rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            ticks.append(time.time_ns())
            for topic, publisher in publishers.items():
                publisher.publish(message(topics[topic], k, period_ns))
                counts[topic] += 1
        report["elapsed_s"] = time.monotonic() - start
        if args.wait_acked > 0:
            acked_by = time.monotonic() + args.wait_acked
            report["all_acked"] = all(
                p.wait_for_all_acked(Duration(seconds=max(0.0, acked_by - time.monotonic())))
                for p in publishers.values()
            )
            report["acked_after_s"] = time.monotonic() - start - report["elapsed_s"]
        Path(args.report).write_text(json.dumps(report))
        end_linger = time.monotonic() + args.linger
        while time.monotonic() < end_linger:
            executor.spin_once(timeout_sec=0.05)
    finally:
        shut_down(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
