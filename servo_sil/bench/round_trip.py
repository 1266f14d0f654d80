"""The floors: the bare round trip of one JointState (:mod:`servo_sil.bench.pingpong`)."""

from __future__ import annotations

import json
import subprocess
import sys

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.stats import summarize

#: The floors: (processes, payload) of the bare round trip (servo_sil.bench.pingpong).
ROUND_TRIPS: tuple[tuple[str, str], ...] = (
    ("two", "msg"), ("two", "raw"), ("one", "msg"), ("one", "raw")
)  # fmt: skip
#: The floor of each layout's step: its transport, raw bytes.
LAYOUT_FLOOR: dict[str, str] = {"separate": "two_raw", "composed": "one_raw"}


def round_trip_times(options: BenchOptions, processes: str, payload: str) -> list[float]:
    """Round-trip times (s) of one variant of :mod:`servo_sil.bench.pingpong`."""
    from servo_sil.graph.processes import (
        ProcessGroup,
        fresh_domain_id,
        node_command,
        ros_environment,
    )

    raw = ["--raw"] if payload == "raw" else []
    count = ["--count", str(options.round_trip_count)]
    folder = options.work_dir / "pingpong" / f"{processes}_{payload}"
    env = ros_environment(fresh_domain_id(), folder / "ros_log")
    ping = [sys.executable, "-m", "servo_sil.bench.pingpong"]
    with ProcessGroup(env, log_dir=folder) as group:
        if processes == "two":
            group.start("bench_echo", [*node_command("servo_sil.bench.pingpong"), "echo", *raw])
            command = [*ping, "ping", *raw, *count]
        else:
            command = [*ping, "one", *raw, *count]
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise BenchError(f"round-trip measurement failed: {done.stderr.strip()[-400:]}")
    return list(json.loads(done.stdout))


def measure_round_trip(options: BenchOptions, say: Say = print) -> Figures:
    """The floors: one JointState out and back with a WaitSet and take, no executor, between
    two processes and between two nodes of one process, as message objects and as raw bytes."""
    figures: Figures = {}
    for processes, payload in ROUND_TRIPS:
        stats = summarize(round_trip_times(options, processes, payload)) or {}
        what = (
            f"round trip, {'two processes' if processes == 'two' else 'one process, two nodes'},"
            f" {'raw CDR bytes' if payload == 'raw' else 'message objects'}"
        )
        key = f"round_trip.{processes}_{payload}"
        say(f"  {what}: p50 {1e6 * stats['p50']:.0f} us, p99 {1e6 * stats['p99']:.0f} us")
        figures[f"{key}.p50_us"] = figure(f"{what}: p50", "us", [1e6 * stats["p50"]])
        figures[f"{key}.p99_us"] = figure(f"{what}: p99", "us", [1e6 * stats["p99"]])
    for layout, floor in LAYOUT_FLOOR.items():
        p50 = figures[f"round_trip.{floor}.p50_us"]["value"]
        assert p50 is not None  # every floor was measured above
        figures[f"round_trip.{layout}_rtf_ceiling"] = figure(
            f"{layout}: lockstep ceiling, 1 ms / round-trip p50 ({floor.replace('_', ', ')})",
            "x",
            [1e3 / p50],
        )
    return figures
