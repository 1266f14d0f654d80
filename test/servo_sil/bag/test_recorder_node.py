"""Recorder node against a synthetic 1 kHz publisher: nothing lost, SIGKILL + repair, readiness."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import bag_fixtures
import numpy as np
import pytest

from servo_sil.bag.reader import BagReader
from servo_sil.bag.recorder_node import graph_topic_type, recorder_command, wait_for_recorder
from servo_sil.bag.repair import repair_bag
from servo_sil.errors import SilError
from servo_sil.interfaces import CLOCK_TOPIC, GraphNames, graph_topics

#: The graph's full topic names (root namespace).
REFERENCE_TOPIC = GraphNames().reference
command_topic = GraphNames().command

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

SETTINGS = {"clock_mode": "lockstep", "note": "a 'quoted', {braced}: value", "gains": [1.5, 2]}


def publisher_command(report: Path, count: int, controllers: list[str], *extra: str) -> list[str]:
    return [
        sys.executable,
        str(bag_fixtures.GRAPH_PUBLISHER),
        "--count",
        str(count),
        "--controllers",
        *controllers,
        "--report",
        str(report),
        *extra,
    ]


def tick_of(topic: str, msg) -> int:
    """The k a graph_publisher message carries."""
    if topic == CLOCK_TOPIC:
        return round((msg.clock.sec * 1e9 + msg.clock.nanosec) / 1e6)
    if hasattr(msg, "points"):  # the reference and the chunked streams
        return round(msg.points[0].positions[0])
    return round(msg.position[0])


def recorded_ticks(bag_path: Path) -> dict[str, list[int]]:
    ticks: dict[str, list[int]] = {}
    with BagReader(bag_path) as bag:
        for topic, _stamp, msg in bag.decoded():
            ticks.setdefault(topic, []).append(tick_of(topic, msg))
    return ticks


def start_recorder(processes, tmp_path: Path, **kwargs):
    ready = tmp_path / "recorder.ready"
    proc = processes.start(
        "bag_recorder", recorder_command(tmp_path / "bag", ready_file=ready, **kwargs)
    )
    return proc, ready


def test_a_recorder_discovers_the_graph_of_its_own_namespace_only() -> None:
    assert graph_topic_type("/servo/smc/internals") == "trajectory_msgs/msg/JointTrajectory"
    assert graph_topic_type("/robot1/servo/smc/internals") is None
    assert graph_topic_type("/robot1/servo/smc/internals", "/robot1") is not None
    assert graph_topic_type("/robot1/clock", "/robot1") == "rosgraph_msgs/msg/Clock"
    assert graph_topic_type("/clock", "/robot1") is None
    assert graph_topic_type("/diagnostics") is None  # wall-clock health: not recorded


def test_records_every_message_and_the_settings(processes, tmp_path: Path) -> None:
    controllers = ["smc", "asmc"]
    recorder, ready = start_recorder(
        processes, tmp_path, settings=SETTINGS, controllers=controllers
    )
    publisher = processes.start(
        "publisher", publisher_command(tmp_path / "report.json", 1500, controllers)
    )
    topics = wait_for_recorder(ready, timeout=30, process=recorder)
    assert topics == sorted(graph_topics(controllers))
    assert publisher.popen.wait(timeout=60) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    cpu_before = Path(f"/proc/{recorder.pid}/stat").read_text().split()
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=20) == 0
    ticks = recorded_ticks(tmp_path / "bag")
    assert {t: len(v) for t, v in ticks.items()} == report["topics"]
    for topic, values in ticks.items():
        assert values == list(range(1500)), topic
    with BagReader(tmp_path / "bag") as bag:
        assert bag.settings == SETTINGS
        # On the simulation timeline: the stamps of ticks 0 and 1499, 1 ms apart (the wall time
        # the publisher took depends on the machine's load).
        assert bag.duration_ns == 1_499_000_000
        qos = bag.topics[REFERENCE_TOPIC].offered_qos_profiles[0]
        assert qos["reliability"] == "reliable" and qos["durability"] == "transient_local"
    log = recorder.log_tail(5)
    assert "recorded 12000 messages" in log
    cpu_s = (int(cpu_before[13]) + int(cpu_before[14])) / 100
    print(f"recorder: {cpu_s:.2f} s CPU for 12000 messages incl. start-up")


def test_sigkill_then_repair_loses_at_most_a_quarter_second(processes, tmp_path: Path) -> None:
    recorder, ready = start_recorder(processes, tmp_path, settings=SETTINGS, controllers=["smc"])
    publisher = processes.start(
        "publisher",
        publisher_command(tmp_path / "report.json", 3000, ["smc"], "--settle", "0.3"),
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    time.sleep(0.3 + 1.5)  # settle, then about half of the run
    killed_at = time.time_ns()
    recorder.popen.send_signal(signal.SIGKILL)
    recorder.popen.wait(timeout=10)
    assert publisher.popen.wait(timeout=60) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    wall = np.asarray(report["tick_wall_ns"])
    assert not (tmp_path / "bag" / "metadata.yaml").exists()

    repaired = repair_bag(tmp_path / "bag")
    assert repaired.settings_found
    ticks = recorded_ticks(tmp_path / "bag")
    assert set(ticks) == set(graph_topics(["smc"]))
    published_before_kill = int(np.sum(wall < killed_at))
    assert 500 < published_before_kill < 3000, "the kill did not land mid-run"
    must_have = int(np.sum(wall < killed_at - 250_000_000))
    for topic, values in ticks.items():
        assert values == list(range(len(values))), topic  # a gap-free prefix
        assert len(values) >= must_have, (topic, len(values), must_have)
        lost_s = (killed_at - wall[len(values) - 1]) / 1e9
        print(f"{topic}: {len(values)} recovered, data lost {lost_s * 1000:.0f} ms")


def test_a_stalled_recorder_catches_up_without_loss(processes, tmp_path: Path) -> None:
    """A 1.5 s stall of the recorder (SIGSTOP; the VM stalls now and then) loses nothing when
    the publishers keep 10 s of history and send heartbeats every 100 ms: reliable
    retransmission fills the gap and the recorder's deep queues absorb the burst.

    (With Fast DDS' default 3 s heartbeat the gap is often repaired only after the publisher
    exited, i.e. never; with 1 s of history a longer stall is lost for good.)"""
    profile = bag_fixtures.REPO / "config" / "fastdds_profiles.xml"
    processes.env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    processes.env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    recorder, ready = start_recorder(processes, tmp_path, controllers=["smc"])
    publisher = processes.start(
        "publisher",
        publisher_command(
            tmp_path / "report.json", 3500, ["smc"], "--depth", "10000", "--wait-acked", "5"
        ),
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    time.sleep(1.0)
    recorder.popen.send_signal(signal.SIGSTOP)
    try:
        time.sleep(1.5)
    finally:
        recorder.popen.send_signal(signal.SIGCONT)
    assert publisher.popen.wait(timeout=60) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=30) == 0
    ticks = recorded_ticks(tmp_path / "bag")
    assert len(ticks) == 6
    missing = {t: sorted(set(range(3500)) - set(v)) for t, v in ticks.items()}
    assert missing == {t: [] for t in ticks}
    assert all(v == list(range(3500)) for v in ticks.values())
    assert report["all_acked"] and report["acked_after_s"] < 1.0


def test_late_topics_are_discovered_and_ready_waits(processes, tmp_path: Path) -> None:
    recorder, ready = start_recorder(processes, tmp_path, controllers=["smc"])
    first = processes.start(
        "first", publisher_command(tmp_path / "first.json", 300, ["smc"], "--linger", "3")
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    late_topic = command_topic("asmc")
    late = processes.start(
        "late",
        publisher_command(tmp_path / "late.json", 200, ["asmc"], "--topics", late_topic),
    )
    assert late.popen.wait(timeout=60) == 0 and first.popen.wait(timeout=60) == 0
    recorder.popen.send_signal(signal.SIGTERM)
    assert recorder.popen.wait(timeout=20) == 0
    ticks = recorded_ticks(tmp_path / "bag")
    assert ticks[late_topic] == list(range(200))
    assert ticks[command_topic("smc")] == list(range(300))


def test_wait_for_recorder_reports_a_failed_start(processes, tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "something").write_text("occupied")
    recorder, ready = start_recorder(processes, tmp_path)
    with pytest.raises(SilError, match="exists already"):
        wait_for_recorder(ready, timeout=30, process=recorder)
    assert recorder.popen.returncode == 2
