"""The bare rclpy round trip the graph's lockstep step cannot beat: one JointState out, one back.

``python -m servo_sil.pingpong echo`` answers every message on ``/bench/ping`` on ``/bench/pong``;
``python -m servo_sil.pingpong ping --count N`` sends N messages one at a time, each after the
previous answer, and prints the round-trip times as JSON (seconds). Same QoS and executor as the
graph's nodes (:func:`servo_sil.ros.node_support.make_executor`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from sensor_msgs.msg import JointState

from servo_sil.ros.messages import STREAM_QOS
from servo_sil.ros.node_support import ensure_localhost_discovery, make_executor

PING_TOPIC = "/bench/ping"
PONG_TOPIC = "/bench/pong"


def echo(duration: float) -> None:
    """Answer pings for ``duration`` seconds (or until SIGINT)."""
    node = rclpy.create_node("bench_echo")
    publisher = node.create_publisher(JointState, PONG_TOPIC, STREAM_QOS)
    node.create_subscription(JointState, PING_TOPIC, publisher.publish, STREAM_QOS)
    executor = make_executor()
    executor.add_node(node)
    end = time.monotonic() + duration
    while rclpy.ok() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)


def ping(count: int, warmup: int, timeout: float) -> list[float]:
    """Round-trip times of ``count`` pings after ``warmup`` unmeasured ones."""
    node = rclpy.create_node("bench_ping")
    answers = [0]
    publisher = node.create_publisher(JointState, PING_TOPIC, STREAM_QOS)
    node.create_subscription(
        JointState, PONG_TOPIC, lambda _msg: answers.__setitem__(0, answers[0] + 1), STREAM_QOS
    )
    executor = make_executor()
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() < 1 or node.count_publishers(PONG_TOPIC) < 1:
        if time.monotonic() > deadline:
            raise SystemExit("bench ping: no echo node found")
        executor.spin_once(timeout_sec=0.05)
    settle = time.monotonic() + 0.5
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.05)
    message = JointState(name=["servo_joint"], position=[0.0], velocity=[0.0], effort=[0.0])
    times: list[float] = []
    for i in range(warmup + count):
        wanted = answers[0] + 1
        start = time.perf_counter()
        publisher.publish(message)
        while answers[0] < wanted:
            executor.spin_once(timeout_sec=1.0)
            if time.perf_counter() - start > timeout:
                raise SystemExit("bench ping: an answer did not come back")
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``echo`` or ``ping``."""
    parser = argparse.ArgumentParser(prog="python -m servo_sil.pingpong")
    parser.add_argument("role", choices=("echo", "ping"))
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--duration", type=float, default=60.0, help="echo: stop after S s")
    parser.add_argument("--timeout", type=float, default=20.0)
    args = parser.parse_args(argv)
    ensure_localhost_discovery()
    rclpy.init()
    try:
        if args.role == "echo":
            echo(args.duration)
        else:
            json.dump(ping(args.count, args.warmup, args.timeout), sys.stdout)
    except KeyboardInterrupt:
        pass
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
