"""/diagnostics of the simulator and the recorder (servo_sil.ros.diagnostics), read by a plain
rclpy subscriber in another process while a real-time run goes."""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from servo_sil import exit_status
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun
from servo_sil.ros.diagnostics import ERROR, OK, WARN, Health, milliseconds, p99

HERE = Path(__file__).resolve().parent


def test_levels_are_those_of_diagnostic_status() -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    assert [bytes([level]) for level in (OK, WARN, ERROR)] == [
        DiagnosticStatus.OK,
        DiagnosticStatus.WARN,
        DiagnosticStatus.ERROR,
    ]


def test_figures_are_formatted_as_the_summary_formats_them() -> None:
    assert milliseconds(None) == "-" and milliseconds(0.0006123) == "0.612"
    assert p99([]) is None
    assert p99([float(i) for i in range(101)]) == pytest.approx(99.0)


@pytest.mark.ros
def test_a_status_names_its_node_with_the_namespace(tmp_path: Path) -> None:
    import rclpy
    from rclpy.context import Context

    from servo_sil.ros.diagnostics import NodeDiagnostics

    context = Context()
    rclpy.init(args=[], context=context)
    try:
        node = rclpy.create_node("servo_simulator", namespace="/robot1", context=context)
        health = Health(WARN, "2 of 1000 commands not on time", (("steps", "1000"),))
        array = NodeDiagnostics(node, "loop", lambda: health).message(health)
        (status,) = array.status
        assert status.name == "robot1/servo_simulator: loop"
        assert status.hardware_id == "servo_sil/robot1"
        assert status.level == bytes([WARN]) and status.message == health.message
        assert [(kv.key, kv.value) for kv in status.values] == [("steps", "1000")]
        assert abs(array.header.stamp.sec - time.time()) < 5  # wall clock
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def read_statuses(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_plain_subscriber_reads_the_loop_health_that_the_statistics_report(
    tmp_path: Path, processes: Any, ros_env: dict[str, str]
) -> None:
    out, ready = tmp_path / "diagnostics.jsonl", tmp_path / "listener.ready"
    listener = HERE / "diagnostics_listener.py"
    processes.start("listener", [sys.executable, str(listener), str(out), str(ready), "180"])
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ready.exists(), "the listener did not subscribe"
    outcome = launch(
        GraphRun(
            controller="asmc",
            clock_mode="realtime",
            duration=4.0,
            realtime_priority=0,
            domain_id=int(ros_env["ROS_DOMAIN_ID"]),
            name="diagnostics",
            runs_root=tmp_path / "runs",
            bags_root=tmp_path / "bags",
        ),
        say=print,
    )
    # A real-time run on a loaded machine may fail its loop health (exit status 3); what this
    # test checks is that /diagnostics says what the statistics say, whatever they are.
    assert outcome.status in (exit_status.OK, exit_status.LOOP_HEALTH), outcome.failures
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        statuses = read_statuses(out)
        if any(s["message"].startswith("bag closed") for s in statuses):
            break
        time.sleep(0.2)
    loop = [s for s in statuses if s["name"] == "servo_simulator: loop"]
    recording = [s for s in statuses if s["name"] == "bag_recorder: recording"]
    assert {s["hardware_id"] for s in statuses} == {"servo_sil"}

    # During the run: about once a second, steps growing, the active controller named.
    # (a status of the run is "stepping", or a WARN/ERROR naming late commands or the watchdog)
    stepping = [s for s in loop if not s["message"].startswith(("waiting", "finished"))]
    assert len(stepping) >= 2, [s["message"] for s in loop]
    steps = [int(s["values"]["steps"]) for s in stepping]
    assert steps == sorted(steps) and 0 < steps[0] < 4000
    assert all(s["values"]["active controller"] == "asmc" for s in stepping)
    gaps = [b["stamp"] - a["stamp"] for a, b in itertools.pairwise(stepping)]
    assert all(0.5 < gap < 3.0 for gap in gaps), gaps

    # The last report is the run's statistics.
    final = loop[-1]
    assert final["message"].startswith("finished: 4000 steps")
    stats = outcome.stats
    assert stats is not None
    values = final["values"]
    for key, name in [
        ("steps", "steps"),
        ("commands on time", "commands_on_time"),
        ("commands late", "commands_late"),
        ("commands missing", "commands_missing"),
        ("zero-torque (watchdog) steps", "watchdog_steps"),
    ]:
        assert int(values[key]) == int(stats[name]), key
    assert float(values["real-time factor"]) == pytest.approx(stats["real_time_factor"], 1e-5)
    p99_ms = 1e3 * stats["command_latency_s"]["p99"]
    assert float(values["command latency p99 [ms]"]) == pytest.approx(p99_ms, abs=6e-4)
    share = 100.0 * stats["commands_on_time"] / stats["steps"]
    assert float(values["on-time share [%]"]) == pytest.approx(share, 1e-5)
    expected_level = OK if stats["commands_missing"] == 0 and stats["watchdog_steps"] == 0 else WARN
    assert final["level"] == expected_level

    # The recorder's: messages recorded, and at the end what the run's accounting says.
    assert recording, "no report of the recorder"
    closed = recording[-1]
    assert closed["message"].startswith("bag closed")
    assert outcome.recording is not None
    recorded = sum(r for _, r in outcome.recording.values())
    assert int(closed["values"]["messages recorded"]) == recorded
    assert int(closed["values"]["lost"]) == outcome.messages_lost
    assert closed["values"]["bag"] == str(outcome.bag)
