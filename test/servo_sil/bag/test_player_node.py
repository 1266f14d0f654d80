"""Replay fidelity: a bag replayed into the recorder comes back byte for byte, on time."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import bag_fixtures
import numpy as np
import pytest

from servo_sil.bag.player_node import PlayOptions, play_bag
from servo_sil.bag.reader import BagReader
from servo_sil.bag.recorder_node import recorder_command, wait_for_recorder
from servo_sil.interfaces import CLOCK_TOPIC, GraphNames

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

HERE = Path(__file__).resolve().parent
NS = 1_000_000_000


def replay_command(bag: Path, *options: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "servo_sil",
        "replay",
        str(bag),
        "--wait-for-subscribers",
        "--delay",
        "0.3",
        "-q",
        *options,
    ]


def record(processes, tmp_path: Path, name: str, topics: list[str]):
    """Start a recorder of ``topics`` into tmp_path/name; returns (process, bag path). It logs
    reception times (``timeline:=wall_clock``): the tests measure when the replay published."""
    ready = tmp_path / f"{name}.ready"
    proc = processes.start(
        f"recorder_{name}",
        recorder_command(
            tmp_path / name,
            ready_file=ready,
            topics=topics,
            extra={"ready_delay": 0.0, "timeline": "wall_clock"},
        ),
    )
    return proc, ready


def stop(proc) -> None:
    proc.popen.send_signal(signal.SIGINT)
    assert proc.popen.wait(timeout=20) == 0


def messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with BagReader(bag) as reader:
        for m in reader.messages():
            out.setdefault(m.topic, []).append((m.log_time_ns, m.data))
    return out


def timing_error_ms(original: list[int], replayed: list[int], rate: float) -> np.ndarray:
    """Replayed times minus scheduled ones (original offsets / rate), median removed, ms."""
    a = (np.asarray(original) - original[0]) / rate
    b = np.asarray(replayed, dtype=float) - replayed[0]
    d = b - a
    return (d - np.median(d)) / 1e6


def test_replay_reproduces_bytes_and_timing(processes, tmp_path: Path) -> None:
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=1200, gap_every=300)
    topics = list(content)
    recorder, ready = record(processes, tmp_path, "copy", topics)
    player = processes.start("player", replay_command(source))
    # The recorder subscribes once the player's publishers exist.
    wait_for_recorder(ready, timeout=30, process=recorder)
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    stop(recorder)
    copy = messages(tmp_path / "copy")
    for topic in topics:
        assert [d for _, d in copy[topic]] == [d for _, d in content[topic]], topic
    stamps = [s for s, _ in content[JOINT_STATE_TOPIC]]
    got = [s for s, _ in copy[JOINT_STATE_TOPIC]]
    error = np.abs(timing_error_ms(stamps, got, 1.0))
    intervals = np.diff(got) / 1e6
    print(
        f"replay timing vs bag: median {np.median(error):.2f} ms, p95"
        f" {np.percentile(error, 95):.2f} ms, max {error.max():.2f} ms"
    )
    assert np.median(error) < 2.0 and np.percentile(error, 90) < 10.0
    assert (got[-1] - got[0]) / (stamps[-1] - stamps[0]) == pytest.approx(1.0, abs=0.03)
    # The three 20 ms holes of the bag are where they were.
    holes = np.flatnonzero(np.diff(stamps) > 10_000_000)
    assert holes.tolist() == [299, 599, 899]
    assert np.all(intervals[holes] > 12.0)
    log = player.log_tail(12)
    assert "replayed 3600 messages" in log and "publish time - schedule: p50" in log


def test_rate_topics_offset_and_generated_clock(processes, tmp_path: Path) -> None:
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=800)
    recorder, ready = record(processes, tmp_path, "fast", [JOINT_STATE_TOPIC, CLOCK_TOPIC])
    player = processes.start(
        "player",
        replay_command(
            source,
            "--rate",
            "2",
            "--topics",
            JOINT_STATE_TOPIC,
            "--exclude",
            CLOCK_TOPIC,
            "--start-offset",
            "0.2",
            "--clock",
            "50",
        ),
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    stop(recorder)
    fast = messages(tmp_path / "fast")
    assert set(fast) == {JOINT_STATE_TOPIC, CLOCK_TOPIC}  # --clock: the bag's /clock comes too
    expected = [d for _, d in content[JOINT_STATE_TOPIC][200:]]
    assert [d for _, d in fast[JOINT_STATE_TOPIC]] == expected
    stamps = [s for s, _ in content[JOINT_STATE_TOPIC][200:]]
    got = [s for s, _ in fast[JOINT_STATE_TOPIC]]
    assert (got[-1] - got[0]) / (stamps[-1] - stamps[0]) == pytest.approx(0.5, abs=0.05)
    assert len(fast[CLOCK_TOPIC]) == 600

    # A bag without /clock: --clock generates one from the log times.
    only_state = tmp_path / "only_state"
    with BagReader(source) as bag:
        from servo_sil.bag.writer import BagWriter

        with BagWriter(only_state) as out:
            topic = out.add_topic(JOINT_STATE_TOPIC, bag.topics[JOINT_STATE_TOPIC].msgtype)
            for m in bag.messages([JOINT_STATE_TOPIC], stop_ns=bag.start_ns + 300_000_000):
                out.write(topic, m.log_time_ns, m.data)
            first = bag.start_ns
    recorder, ready = record(processes, tmp_path, "clocked", [JOINT_STATE_TOPIC, CLOCK_TOPIC])
    player = processes.start("player2", replay_command(only_state, "--clock", "100"))
    wait_for_recorder(ready, timeout=30, process=recorder)
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    stop(recorder)
    with BagReader(tmp_path / "clocked") as bag:
        clocks = [m for t, _, m in bag.decoded([CLOCK_TOPIC])]
    stamps = [c.clock.sec * NS + c.clock.nanosec for c in clocks]
    second = first + 1000  # write_small_bag offsets each topic by 1 us: /joint_states is 2nd
    assert stamps == [second + 10_000_000 * i for i in range(30)]
    assert "/clock (generated)" in player.log_tail(12)


def test_start_paused_waits_for_the_parameter(processes, tmp_path: Path) -> None:
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=200)
    recorder, ready = record(processes, tmp_path, "paused", [REFERENCE_TOPIC])
    player = processes.start(
        "player", replay_command(source, "--start-paused", "--topics", REFERENCE_TOPIC)
    )
    resume = processes.start("resume", [sys.executable, str(HERE / "resume_player.py"), "1.5"])
    wait_for_recorder(ready, timeout=30, process=recorder)
    assert resume.popen.wait(timeout=60) == 0, resume.log_tail()
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    stop(recorder)
    resumed_at = int(resume.log_tail(1).strip())
    copy = messages(tmp_path / "paused")[REFERENCE_TOPIC]
    assert [d for _, d in copy] == [d for _, d in content[REFERENCE_TOPIC]]
    assert copy[0][0] >= resumed_at  # nothing was published while paused
    assert "paused: press Enter" in player.log_tail(20)


def test_play_bag_loops(ros_env, processes, tmp_path: Path, monkeypatch) -> None:
    for name in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(name, ros_env[name])
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=100)
    recorder, ready = record(processes, tmp_path, "loops", [CLOCK_TOPIC])
    options = PlayOptions(
        rate=4.0,
        loop=True,
        max_loops=3,
        topics=[CLOCK_TOPIC],
        wait_for_subscribers=True,
        delay=0.3,
    )
    report = play_bag(source, options)
    wait_for_recorder(ready, timeout=5, process=recorder)
    stop(recorder)
    assert report.loops == 3 and report.published == {CLOCK_TOPIC: 300}
    assert report.timing()["p50_ms"] < 5.0
    once = [d for _, d in content[CLOCK_TOPIC]]
    assert [d for _, d in messages(tmp_path / "loops")[CLOCK_TOPIC]] == once * 3


def wait_for_line(proc, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in (proc.log_path.read_text() if proc.log_path.exists() else ""):
        assert proc.alive() and time.monotonic() < deadline, proc.log_tail()
        time.sleep(0.05)


def test_a_subscriber_that_exists_gets_every_state_on_the_bags_clock(
    processes, tmp_path: Path
) -> None:
    """Default options: a use_sim_time node started before the replay (another process) receives
    every JointState of the bag, in order, its clock following the bag's /clock."""
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=2001, start_ns=0)
    stamps = [s for s, _ in content[JOINT_STATE_TOPIC]]
    out = tmp_path / "received.json"
    subscriber = processes.start(
        "subscriber",
        [sys.executable, str(HERE / "sim_time_subscriber.py"), str(out), str(len(stamps)), "60"],
    )
    wait_for_line(subscriber, "subscribed", timeout=30)
    time.sleep(3.0)  # the subscriber exists well before the replay starts
    player = processes.start(
        "player", [sys.executable, "-m", "servo_sil", "replay", str(source), "--clock", "-q"]
    )
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    assert subscriber.popen.wait(timeout=30) == 0, subscriber.log_tail()
    received = json.loads(out.read_text())
    # Stamps of the fixture: tick k at k ms (+ 1 us for /joint_states, the second topic).
    header = [round(s / 1e6) for s in stamps]
    assert [round(s / 1e6) for s in received["stamps"]] == header, (
        f"{len(received['stamps'])} of {len(stamps)} received"
    )
    clock = np.asarray(received["clock"], dtype=float) / 1e9
    print(
        f"{len(received['stamps'])} of {len(stamps)} states; node clock at reception minus"
        f" stamp: median {np.median(clock - np.asarray(header) / 1e3) * 1e3:.1f} ms"
    )
    # The node's clock is the bag's: simulation seconds from 0 on, never going back.
    assert np.all(np.diff(clock) >= 0) and clock[0] >= 0.0 and clock[-1] <= header[-1] / 1e3 + 1
    assert abs(np.median(clock - np.asarray(header) / 1e3)) < 0.05


def test_wait_for_subscribers_waits_for_the_chosen_topics_only(processes, tmp_path: Path) -> None:
    """``--topics /joint_states --clock --wait-for-subscribers``: a subscriber on /joint_states
    alone is enough (the /clock that --clock adds has none), and it gets every state."""
    source = tmp_path / "source"
    content = bag_fixtures.write_small_bag(source, ticks=300)
    recorder, ready = record(processes, tmp_path, "states", [JOINT_STATE_TOPIC])
    player = processes.start(
        "player",
        replay_command(source, "--topics", JOINT_STATE_TOPIC, "--clock", "--wait-timeout", "20"),
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    stop(recorder)
    log = player.log_tail(20)
    assert "no subscriber after" not in log, log
    assert "| /clock " in log  # replayed too, though nobody waited for it
    got = messages(tmp_path / "states")[JOINT_STATE_TOPIC]
    assert [d for _, d in got] == [d for _, d in content[JOINT_STATE_TOPIC]]
