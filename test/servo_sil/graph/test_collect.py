"""The figures phase (servo_sil.graph.collect): accounting that survives death, a dead node named
as dead, the stop's cause, the exit statuses."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from servo_sil import exit_status
from servo_sil.bag.writer import BagWriter
from servo_sil.events import NodeFailed
from servo_sil.graph.collect import RunOutcome, death_effect, recording_accounting
from servo_sil.graph.health import Outage
from servo_sil.graph.spec import GraphRun, resolve
from servo_sil.graph.stop import StopReport, stop_cause
from servo_sil.graph.supervise import FATAL, SIGNAL, TIMEOUT, Death, Supervision
from servo_sil.interfaces import JOINT_STATE_TYPE, GraphNames
from servo_sil.ros.ledger import PublishLedger

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bag"))
import bag_fixtures

#: The full name of the states topic (as the ledgers and the bag hold it).
STATE_TOPIC = GraphNames().joint_states


def ledger(folder: Path, process: str, done: int, attempted: int) -> None:
    """A process's publish ledger as a process killed inside its last publish leaves it."""
    counts = PublishLedger(folder, process)
    slot = counts.slot(STATE_TOPIC)
    counts.counters[2 * slot] = attempted
    counts.counters[2 * slot + 1] = done


def bag(folder: Path, messages: int, finish: bool = True) -> Path:
    writer = BagWriter(folder, chunk_size=1024)
    writer.open()
    topic = writer.add_topic(STATE_TOPIC, JOINT_STATE_TYPE)
    for k in range(messages):
        writer.write(topic, 1_000_000 * (k + 1), bag_fixtures.cdr(JOINT_STATE_TYPE, k))
    if finish:
        writer.close()
    else:  # as a killed recorder leaves it: what it flushed, no summary, no metadata.yaml
        writer.flush()
        writer.sync()
        writer._abandon()
    return folder


@pytest.mark.parametrize(
    ("recorded", "lost", "foreign"),
    [
        (100, 0, 0),  # everything it published for sure
        (101, 0, 0),  # and the message it was killed sending: not another graph's
        (98, 2, 0),
        (103, 0, 2),  # beyond what it even attempted: another graph's
    ],
)
def test_foreign_only_beyond_what_was_attempted(
    tmp_path: Path, recorded: int, lost: int, foreign: int
) -> None:
    run_dir = tmp_path / "run"
    ledger(run_dir / "published", "servo_simulator", done=60, attempted=61)
    ledger(run_dir / "published", "servo_simulator.1", done=40, attempted=40)  # respawned
    recording, attempted, finished = recording_accounting(run_dir, bag(tmp_path / "bag", recorded))
    assert finished and recording[STATE_TOPIC] == (100, recorded)
    assert attempted[STATE_TOPIC] == 101
    outcome = RunOutcome(0, {}, None, run_dir, [], [], recording=recording, attempted=attempted)
    assert (outcome.messages_lost, outcome.messages_foreign) == (lost, foreign)


def test_an_unfinished_bag_is_counted_from_its_file(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    ledger(run_dir / "published", "servo_simulator", done=500, attempted=500)
    recording, _, finished = recording_accounting(run_dir, bag(tmp_path / "bag", 500, False))
    published, recorded = recording[STATE_TOPIC]
    assert not finished and published == 500 and 0 < recorded <= 500


def death(**fields: object) -> Death:
    values: dict[str, object] = {
        "process": "smc_controller",
        "node": "smc_controller",
        "pid": 4242,
        "returncode": -signal.SIGKILL,
        "wall_time": 1_700_000_000.0,
        "since_launch": 7.25,
        "step": 4012,
        "sim_time": 4.012,
    }
    return Death(**{**values, **fields})  # type: ignore[arg-type]


def test_a_dead_node_is_named_with_how_and_when() -> None:
    killed = death()
    assert killed.failed and killed.signal_name == "SIGKILL"
    text = killed.description
    assert text.startswith("smc_controller (pid 4242) was killed by SIGKILL at step 4012")
    assert "(t = 4.012 s; " in text and "7.2 s after the launch)" in text
    stopped = death(returncode=0, stopped_on="SIGTERM")
    assert not stopped.failed
    assert stopped.how() == "stopped on SIGTERM (not sent by this run; exit status 0)"
    full = NodeFailed(
        "bag_recorder",
        error="cannot write bag bags/x: [Errno 28] No space left on device",
        errno="ENOSPC",
    )
    recorder = death(process="servo_graph", node="bag_recorder", returncode=2, fault=full)
    assert recorder.how() == (
        "failed: cannot write bag bags/x: [Errno 28] No space left on device (ENOSPC)"
    )
    assert recorder.description.startswith("bag_recorder (servo_graph, pid 4242) failed at step")
    assert death(step=None, sim_time=None).when().startswith(" before the first step (")


def test_a_controllers_death_names_the_outage_that_followed(tmp_path: Path) -> None:
    spec = resolve(
        GraphRun(controller="smc", name="x", runs_root=tmp_path, bags_root=tmp_path, duration=8)
    )
    found = [Outage("smc", 2000, 2100), Outage("smc", 4064, None)]
    taken: set[int] = set()
    text = death_effect(death(), spec, found, 8000, taken)
    assert text == (
        "; zero torque (watchdog) followed: 3936 steps, steps 4064-7999 (t = 4.064-8.000 s,"
        " to the end)"
    )
    assert taken == {1}
    standby = death(node="dsmc_controller", process="dsmc_controller")
    assert "no zero-torque step followed" in death_effect(standby, spec, found, 8000, set())
    # A respawned instance killed before its first command dies within the outage its first
    # instance's death began (already named): said so, not "no zero-torque step followed".
    respawned = death(process="smc_controller.1", step=6573, sim_time=6.573)
    assert death_effect(respawned, spec, found, 8000, taken) == (
        "; it died within the zero-torque outage of steps 4064-7999 (t = 4.064-8.000 s, to the"
        " end) (named above)"
    )
    after = death(process="smc_controller.1", step=2150, sim_time=2.15)
    assert "no zero-torque step followed" in death_effect(after, spec, found, 8000, {0, 1})
    simulator = death(node="servo_graph", process="servo_graph")
    assert death_effect(simulator, spec, [], 4012, set()) == (
        "; the run ended after 4012 of its 8000 steps"
    )


def test_the_stop_cause_is_what_ended_the_run(tmp_path: Path) -> None:
    spec = resolve(GraphRun(name="x", runs_root=tmp_path, bags_root=tmp_path, timeout=12.0))
    assert stop_cause(spec, Supervision(ended_by=SIGNAL, signal_name="SIGHUP")) == "SIGHUP"
    assert stop_cause(spec, Supervision(ended_by=TIMEOUT)) == "--timeout 12 s"
    ending = death(process="bag_recorder", node="bag_recorder")
    assert stop_cause(spec, Supervision(ended_by=FATAL, ending=ending)) == (
        "bag_recorder was killed by SIGKILL"
    )
    assert stop_cause(spec, Supervision(ended_by="finished")) is None


def test_the_exit_statuses_are_distinct() -> None:
    named = [v for k, v in vars(exit_status).items() if k.isupper() and k != "SIGNAL_BASE"]
    assert {exit_status.OK, exit_status.LOOP_HEALTH, exit_status.FORCED} <= set(named)
    stops = (exit_status.SIGNAL_BASE + s for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    statuses = [*named, *stops]
    assert len(set(statuses)) == len(statuses)
    report = StopReport("signal", "SIGTERM", False, (), 128 + signal.SIGTERM, "SIGTERM")
    outcome = RunOutcome(report.status, None, None, Path(os.devnull), [], [], stop=report)
    assert outcome.stop_cause == "SIGTERM"
