"""Events as data (:mod:`servo_sil.events`): written one line per record, read back typed, as
they come, whatever a crash left."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from servo_sil import events
from servo_sil.events import (
    EVENT_TYPES,
    CommandsMissing,
    EventLog,
    EventReader,
    FirstCommand,
    Progress,
    SimulationStarted,
    event_from_json,
    read_events,
)


def test_every_record_round_trips_through_its_json_line() -> None:
    for kind, cls in EVENT_TYPES.items():
        event = cls("node", pid=1, wall_time=2.0)
        line = json.dumps(event.to_json())
        assert json.loads(line)["event"] == kind
        assert event_from_json(json.loads(line)) == event


def test_a_log_appends_and_a_reader_returns_what_is_new(tmp_path: Path) -> None:
    log = EventLog(tmp_path / "7.jsonl")
    reader = EventReader(tmp_path)
    assert reader.new() == []
    first = Progress("servo_simulator", pid=7, wall_time=1.0, step=10, steps=100)
    log.emit(first)
    assert reader.new() == [first]
    second = CommandsMissing("servo_simulator", pid=7, wall_time=2.0, controller="smc", step=11)
    log.emit(second)
    assert reader.new() == [second]
    assert read_events(tmp_path) == [first, second]
    assert first.describe() == "progress 10 % (step 10)"


def test_files_of_several_processes_come_back_in_time_order(tmp_path: Path) -> None:
    EventLog(tmp_path / "2.jsonl").emit(Progress("b", pid=2, wall_time=3.0, step=1, steps=2))
    EventLog(tmp_path / "1.jsonl").emit(SimulationStarted("a", pid=1, wall_time=1.0))
    EventLog(tmp_path / "1.jsonl").emit(FirstCommand("c", pid=1, wall_time=2.0))
    assert [e.wall_time for e in read_events(tmp_path)] == [1.0, 2.0, 3.0]


def test_a_cut_line_waits_and_a_broken_or_unknown_one_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "3.jsonl"
    whole = json.dumps(Progress("n", pid=3, wall_time=1.0, step=1, steps=2).to_json())
    path.write_text(f'{{"event": "from_a_newer_version", "node": "n"}}\nnot json\n{whole}\n{{"ev')
    reader = EventReader(tmp_path)
    assert [type(e) for e in reader.new()] == [Progress]
    with path.open("a") as stream:  # the writer finishes the line it was cut in
        stream.write('ent": "progress", "node": "n", "pid": 3, "wall_time": 2.0, "step": 2}\n')
    assert [e.wall_time for e in reader.new()] == [2.0]


def test_without_the_variable_a_node_reports_to_nobody(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(events.EVENTS_DIR_ENV, raising=False)
    monkeypatch.setattr(events, "_LOG", {})
    events.emit(Progress("n", step=1, steps=1))
    assert events.process_log().path is None
    monkeypatch.setenv(events.EVENTS_DIR_ENV, str(tmp_path))
    monkeypatch.setattr(events, "_LOG", {})
    events.emit(Progress("n", step=1, steps=1))
    assert [type(e) for e in read_events(tmp_path)] == [Progress]
    assert (tmp_path / f"{os.getpid()}.jsonl").is_file()


def test_a_killed_process_keeps_every_complete_record(tmp_path: Path) -> None:
    script = (
        "import os, signal\n"
        "from servo_sil.events import Progress, emit\n"
        "for k in range(1, 101):\n"
        "    emit(Progress('servo_simulator', step=k, steps=100))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    env = os.environ | {events.EVENTS_DIR_ENV: str(tmp_path)}
    child = subprocess.run([sys.executable, "-c", script], env=env, timeout=60, check=False)
    assert child.returncode == -9
    assert [e.step for e in read_events(tmp_path)] == list(range(1, 101))  # type: ignore[attr-defined]
