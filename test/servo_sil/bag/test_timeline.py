"""Bags on the simulation's timeline: log time = source stamp, checked with an independent MCAP
reader on real runs; older (wall-clock) bags still open in ``plot``, ``replay`` and ``bag info``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from servo_sil.bag.reader import BagReader, read_information
from servo_sil.bag.timeline import (
    SIMULATION,
    WALL_CLOCK,
    SimTimeline,
    has_source_stamp,
    source_stamp_ns,
    timeline_of,
)
from servo_sil.bag.writer import BagWriter
from servo_sil.interfaces import CLOCK_TOPIC, GraphNames, applied_samples

#: The graph's full topic names (root namespace).
APPLIED_EFFORT_TOPIC = GraphNames().applied_effort
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference

NS = 1_000_000_000


def _serialize(msgtype: str, msg: object) -> bytes:
    from servo_sil.bag.schemas import typestore

    return bytes(typestore().serialize_cdr(msg, msgtype))


def test_source_stamp_read_from_cdr_of_any_stamped_type() -> None:
    from servo_sil.bag.schemas import typestore

    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=3, nanosec=250_000_000)
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="x")
    clock = _serialize("rosgraph_msgs/msg/Clock", types["rosgraph_msgs/msg/Clock"](clock=stamp))
    wrench = _serialize(
        "geometry_msgs/msg/WrenchStamped",
        types["geometry_msgs/msg/WrenchStamped"](
            header=header,
            wrench=types["geometry_msgs/msg/Wrench"](
                force=types["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
                torque=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
        ),
    )
    assert source_stamp_ns(clock) == source_stamp_ns(wrench) == 3_250_000_000
    assert has_source_stamp("geometry_msgs/msg/WrenchStamped")
    assert has_source_stamp("rosgraph_msgs/msg/Clock")
    assert not has_source_stamp("std_msgs/msg/Float64")
    assert not has_source_stamp("no_such/msg/Type")
    with pytest.raises(ValueError):
        source_stamp_ns(b"\x00\x01\x00\x00")


def test_unstamped_messages_take_the_newest_clock() -> None:
    from servo_sil.bag.schemas import typestore

    types = typestore().types
    timeline = SimTimeline()
    value = _serialize("std_msgs/msg/Float64", types["std_msgs/msg/Float64"](data=1.5))
    plain = timeline.stamped("/x", "std_msgs/msg/Float64")
    assert timeline.times("/x", plain, value) == (0, 0)  # before the first /clock
    for sec, nanosec in ((0, 5_000_000), (0, 7_000_000)):
        clock = types["rosgraph_msgs/msg/Clock"](
            clock=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        )
        data = _serialize("rosgraph_msgs/msg/Clock", clock)
        stamped = timeline.stamped(CLOCK_TOPIC, "rosgraph_msgs/msg/Clock")
        assert timeline.times(CLOCK_TOPIC, stamped, data) == (nanosec, nanosec)
    assert timeline.times("/x", plain, value) == (7_000_000, 7_000_000)
    assert timeline_of({"servo_sil_timeline": "simulation"}) == SIMULATION
    assert timeline_of({}) == WALL_CLOCK


# -- real runs --------------------------------------------------------------------------------
def raw_records(bag: Path) -> dict[str, list[tuple[int, int, object]]]:
    """Topic -> [(log time, publish time, decoded message)], read with mcap + mcap_ros2 (not the
    project's reader), in file order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, int, object]]] = {}
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=False
        ):
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, decoded)
            )
    return out


def stamp_of(topic: str, msg: object) -> int:
    stamp = msg.clock if topic == CLOCK_TOPIC else msg.header.stamp  # type: ignore[attr-defined]
    return stamp.sec * NS + stamp.nanosec


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One short recorded run per clock mode (ASMC, 0.5 s)."""
    from servo_sil.graph.launch import launch
    from servo_sil.graph.spec import GraphRun

    root = tmp_path_factory.mktemp("timeline")
    bags = {}
    for mode in ("lockstep", "realtime"):
        run = GraphRun(
            controller="asmc",
            clock_mode=mode,
            duration=0.5,
            name=f"tl_{mode}",
            runs_root=root / "runs",
            bags_root=root / "bags",
        )
        outcome = launch(run, say=print)
        assert outcome.status == 0, outcome.failures
        assert outcome.messages_lost == 0
        bags[mode] = outcome.bag
    return bags


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_log_time_is_the_source_stamp(runs: dict[str, Path], mode: str) -> None:
    bag = runs[mode]
    records = raw_records(bag)
    assert set(records) >= {CLOCK_TOPIC, JOINT_STATE_TOPIC, REFERENCE_TOPIC, APPLIED_EFFORT_TOPIC}
    with BagReader(bag) as reader:
        types = {name: t.msgtype for name, t in reader.topics.items()}
    for topic, rows in records.items():
        logs = np.array([log for log, _, _ in rows])
        if has_source_stamp(types[topic]):  # else: the newest /clock (e.g. change records)
            assert [log for log, _, _ in rows] == [stamp_of(topic, m) for _, _, m in rows], topic
        assert [pub for _, pub, _ in rows] == list(logs), topic
        assert np.all(np.diff(logs) >= 0), f"{topic}: log times go back"
    # The state every 1 ms from 0 to the end; nothing starts before the first /clock.
    states = np.array([log for log, _, _ in records[JOINT_STATE_TOPIC]])
    assert_allclose(np.diff(states), 1_000_000, rtol=0, atol=0)
    first_clock = records[CLOCK_TOPIC][0][0]
    assert first_clock == 0
    assert min(log for rows in records.values() for log, _, _ in rows) == first_clock
    assert records[REFERENCE_TOPIC][0][0] >= first_clock
    # metadata.yaml: the simulated span.
    info = read_information(bag)
    assert info["duration"]["nanoseconds"] == 500_000_000
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert info["custom_data"]["servo_sil_timeline"] == SIMULATION
    with BagReader(bag) as reader:
        assert reader.duration_ns == 500_000_000
        assert reader.timeline == SIMULATION
        merged = [m.log_time_ns for m in reader.messages()]  # the reference is written ahead
        assert merged == sorted(merged)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_effort_is_the_applied_effort_one_step_earlier(runs: dict[str, Path]) -> None:
    records = raw_records(runs["lockstep"])
    applied = {
        stamp: torque
        for _, _, m in records[APPLIED_EFFORT_TOPIC]
        for stamp, torque, _ in applied_samples(m)
    }
    states = [(log, m.effort[0]) for log, _, m in records[JOINT_STATE_TOPIC] if log > 0]
    assert len(states) == 500
    assert [effort for _, effort in states] == [applied[log - 1_000_000] for log, _ in states]


def old_style_copy(bag: Path, out: Path, wall_start_ns: int = 1_765_000_000 * NS) -> Path:
    """The bag as recorded before the simulation timeline: wall-clock log times in arrival
    order (squeezed, as a fast lockstep run was), no timeline entry."""
    with BagReader(bag) as reader:
        topics = reader.topics
        settings = reader.settings
        messages = list(reader.messages())
    order = sorted(range(len(messages)), key=lambda i: (messages[i].topic != REFERENCE_TOPIC, i))
    with BagWriter(out, settings=settings) as writer:
        ids = {
            name: writer.add_topic(name, t.msgtype, offered_qos_profiles=t.offered_qos_profiles)
            for name, t in topics.items()
        }
        for n, i in enumerate(order):
            writer.write(ids[messages[i].topic], wall_start_ns + n * 40_000, messages[i].data)
    assert timeline_of(dict(read_information(out).get("custom_data") or {})) == WALL_CLOCK
    return out


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_older_bags_still_open_in_plot_replay_and_info(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    from servo_sil.analysis.runs import load_run
    from servo_sil.bag.player_node import PlayOptions, play_bag

    new = runs["lockstep"]
    old = old_style_copy(new, tmp_path / "old")
    # plot: both kinds give the same per-sample log (the loader aligns by header stamp).
    new_run, old_run = load_run(new), load_run(old)
    for column in ("t", "x", "x_ref", "u", "s"):
        assert_allclose(old_run.log[column], new_run.log[column])
    # bag info names the timeline of each.
    for bag, expected in ((new, "simulation time"), (old, "wall clock")):
        out = subprocess.run(
            [sys.executable, "-m", "servo_sil", "bag", "info", str(bag), "--json"],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
        info = json.loads(out.stdout)
        assert info["timeline"] == ("simulation" if bag == new else "wall_clock")
        text = subprocess.run(
            [sys.executable, "-m", "servo_sil", "bag", "info", str(bag)],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        ).stdout
        assert expected in text
    # replay: the new bag is paced at simulation time, the old one as recorded.
    said: list[str] = []
    spans = {}
    for bag in (new, old):
        report = play_bag(bag, PlayOptions(topics=[JOINT_STATE_TOPIC]), say=said.append)
        assert report.published[JOINT_STATE_TOPIC] == 501
        spans[bag] = (report.bag_span_s, report.elapsed_s)
    assert spans[new][0] == pytest.approx(0.5)
    assert spans[new][1] >= 0.5
    assert spans[old][0] < 0.5
    assert any("wall clock" in line for line in said)
