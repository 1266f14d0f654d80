"""The bare rclpy round trip a lockstep step cannot beat: one JointState out, one back.

Measured with the graph's own machinery (a WaitSet and take, :mod:`servo_sil.ros.hot_loop`, the
graph's QoS), as message objects or as raw CDR bytes, between two processes or between two nodes
of one process (one context, one thread: the composed layout's transport).

``python -m servo_sil.bench.pingpong echo [--raw]`` answers every message on ``/bench/ping``
on ``/bench/pong``; ``python -m servo_sil.bench.pingpong ping [--raw] --count N`` sends N
messages one at a time, each after the previous answer, and prints the round-trip times as JSON
(seconds);
``python -m servo_sil.bench.pingpong one [--raw] --count N`` does both in one process.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState

from servo_sil.ros.hot_loop import HotInput, HotLoop
from servo_sil.ros.messages import STREAM_QOS, joint_state_msg, state_bytes
from servo_sil.ros.node_support import ensure_localhost_discovery, make_executor

PING_TOPIC = "/bench/ping"
PONG_TOPIC = "/bench/pong"


def add_echo(loop: HotLoop, raw: bool) -> Node:
    """A node on ``loop`` that republishes every ping as a pong."""
    node = rclpy.create_node("bench_echo")
    publisher = node.create_publisher(JointState, PONG_TOPIC, STREAM_QOS)
    loop.executor.add_node(node)
    loop.add(HotInput(node, JointState, PING_TOPIC, STREAM_QOS, publisher.publish, raw=raw))
    return node


def measure(loop: HotLoop, raw: bool, count: int, warmup: int, timeout: float) -> list[float]:
    """Round-trip times of ``count`` pings after ``warmup`` unmeasured ones."""
    node = rclpy.create_node("bench_ping")
    answers = [0]
    publisher = node.create_publisher(JointState, PING_TOPIC, STREAM_QOS)
    loop.executor.add_node(node)
    loop.add(
        HotInput(
            node,
            JointState,
            PONG_TOPIC,
            STREAM_QOS,
            lambda _m: answers.__setitem__(0, answers[0] + 1),
            raw=raw,
        )
    )
    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() < 1 or node.count_publishers(PONG_TOPIC) < 1:
        if time.monotonic() > deadline:
            raise SystemExit("bench ping: no echo node found")
        loop.poll(0.05)
    loop.run_until(lambda: False, 0.5)
    message: Any = state_bytes(0, 0.0, 0.0, 0.0) if raw else joint_state_msg(0, 0.0, 0.0, 0.0)
    times: list[float] = []
    for i in range(warmup + count):
        wanted = answers[0] + 1
        start = time.perf_counter()
        publisher.publish(message)
        answered = lambda wanted=wanted: answers[0] >= wanted  # noqa: E731
        if not loop.run_until(answered, timeout):
            raise SystemExit("bench ping: an answer did not come back")
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``echo``, ``ping`` or ``one``."""
    parser = argparse.ArgumentParser(prog="python -m servo_sil.bench.pingpong", allow_abbrev=False)
    parser.add_argument("role", choices=("echo", "ping", "one"))
    parser.add_argument("--raw", action="store_true", help="raw CDR bytes, not message objects")
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--duration", type=float, default=60.0, help="echo: stop after S s")
    parser.add_argument("--timeout", type=float, default=20.0)
    args = parser.parse_args(argv)
    ensure_localhost_discovery()
    rclpy.init()
    loop = HotLoop(rclpy.get_default_context(), make_executor())
    try:
        if args.role == "echo":
            add_echo(loop, args.raw)
            end = time.monotonic() + args.duration
            while rclpy.ok() and time.monotonic() < end:
                loop.poll(0.1)
        else:
            if args.role == "one":
                add_echo(loop, args.raw)
            times = measure(loop, args.raw, args.count, args.warmup, args.timeout)
            json.dump(times, sys.stdout)
    except KeyboardInterrupt:
        pass
    finally:
        loop.destroy()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
