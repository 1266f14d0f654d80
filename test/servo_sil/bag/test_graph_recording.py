"""The real graph recorded: nothing lost in either clock mode; a replay into a fresh controller
reproduces the recorded commands."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import pytest

from servo_sil.bag.reader import BagReader
from servo_sil.bag.recorder_node import recorder_command, wait_for_recorder
from servo_sil.graph.launch import launch
from servo_sil.graph.prepare import controller_module
from servo_sil.graph.processes import node_command
from servo_sil.graph.spec import GraphRun
from servo_sil.interfaces import GraphNames, read_publish_counts, run_topics

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference
command_topic = GraphNames().command

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(240)]


def published_counts(run_dir: Path) -> dict[str, int]:
    """What every node of a run says it published, per topic (their ledgers)."""
    return read_publish_counts(run_dir / "published")


def commands(bag: Path, controller: str) -> list[tuple[int, float]]:
    """(stamp ns, torque) of every command of ``controller`` in a bag."""
    with BagReader(bag) as reader:
        return [
            (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.effort[0])
            for _, _, msg in reader.decoded([command_topic(controller)])
        ]


def record_run(tmp_path: Path, clock_mode: str, controller: str = "smc", duration: float = 0.5):
    """Launch one recorded run; returns its outcome."""
    run = GraphRun(
        controller=controller,
        clock_mode=clock_mode,
        duration=duration,
        name=f"rec_{clock_mode}",
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
    )
    outcome = launch(run, say=print)
    assert outcome.status == 0, outcome.failures
    return outcome


@pytest.mark.parametrize("clock_mode", ["lockstep", "realtime"])
def test_graph_bag_holds_every_published_message(tmp_path: Path, clock_mode: str) -> None:
    outcome = record_run(tmp_path, clock_mode)
    published = published_counts(outcome.run_dir)
    assert set(published) == set(run_topics(["smc"]))
    with BagReader(outcome.bag) as bag:
        recorded = {name: topic.message_count for name, topic in bag.topics.items()}
        assert bag.settings["clock_mode"] == clock_mode
        assert bag.settings["controllers"] == ["smc"]
    assert recorded == published
    assert published[JOINT_STATE_TOPIC] == 501  # 500 samples and the final state


def test_replay_into_fresh_controller_reproduces_commands(tmp_path: Path, processes) -> None:
    outcome = record_run(tmp_path, "lockstep", controller="asmc")
    original = commands(outcome.bag, "asmc")
    assert len(original) == 501
    ready = tmp_path / "replayed.ready"
    controller = processes.start("asmc", node_command(controller_module("asmc")))
    recorder = processes.start(
        "recorder",
        recorder_command(tmp_path / "replayed", ready_file=ready, topics=[command_topic("asmc")]),
    )
    wait_for_recorder(ready, timeout=30, process=recorder)
    player = processes.start(
        "player",
        [
            sys.executable,
            "-m",
            "servo_sil",
            "replay",
            str(outcome.bag),
            "--topics",
            JOINT_STATE_TOPIC,
            REFERENCE_TOPIC,
            "--wait-for-subscribers",
            "--delay",
            "0.3",
            "-q",
        ],
    )
    assert player.popen.wait(timeout=60) == 0, player.log_tail()
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=20) == 0
    assert controller.alive()
    assert commands(tmp_path / "replayed", "asmc") == original
