"""The launcher's phases one by one, on stand-in processes: supervision (deaths and their cause,
respawn, the start signal, progress, the deadline), the stop (order, forced, the reason) and the
figures (``RunOutcome``)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from servo_sil.events import EventLog, Progress, SimulationStarted
from servo_sil.graph.collect import collect
from servo_sil.graph.processes import ForcedStopError
from servo_sil.graph.spec import GraphRun, RunSpec, resolve
from servo_sil.graph.stop import FORCED_STATUS, stop_graph, stop_order
from servo_sil.graph.supervise import FATAL, FINISHED, SIGNAL, TIMEOUT, Supervisor


@dataclass
class FakePopen:
    returncode: int | None = None

    def poll(self) -> int | None:
        return self.returncode


@dataclass
class FakeProcess:
    """A stand-in for :class:`~servo_sil.graph.processes.ManagedProcess`."""

    name: str
    pid: int = field(default_factory=os.getpid)
    popen: FakePopen = field(default_factory=FakePopen)
    log_path: Path | None = None

    def alive(self) -> bool:
        return self.popen.returncode is None

    def log_tail(self, lines: int = 15) -> str:
        return f"last words of {self.name}"

    def die(self, code: int) -> None:
        self.popen.returncode = code


@dataclass
class FakeGroup:
    """A stand-in for :class:`~servo_sil.graph.processes.ProcessGroup`: records what it does."""

    processes: list[FakeProcess] = field(default_factory=list)
    stopped: list[str] = field(default_factory=list)
    force_at: str | None = None
    closed: bool = False

    def start(self, name: str, command: list[str]) -> FakeProcess:
        proc = FakeProcess(name)
        self.processes.append(proc)
        return proc

    def stop(
        self, proc: FakeProcess, grace: float = 5.0, term_grace: float | None = None
    ) -> int | None:
        if proc.name == self.force_at:
            raise ForcedStopError
        self.stopped.append(proc.name)
        proc.popen.returncode = proc.popen.returncode if proc.popen.returncode is not None else 0
        return proc.popen.returncode

    def kill_all(self) -> list[str]:
        alive = [p.name for p in self.processes if p.alive()]
        for proc in self.processes:
            if proc.alive():
                proc.die(-9)
        return alive

    def close(self) -> None:
        self.closed = True


def spec_of(tmp_path: Path, **options: object) -> RunSpec:
    options.setdefault("record", False)
    options.setdefault("layout", "separate")
    return resolve(
        GraphRun(
            runs_root=tmp_path / "runs",
            bags_root=tmp_path / "bags",
            name="phases",
            duration=0.3,
            **options,
        )
    )


@pytest.fixture
def started(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # -> (Supervisor, FakeGroup, said)
    """A supervisor with the separate layout's processes started on a fake group."""
    import servo_sil.graph.supervise as supervise

    monkeypatch.setattr(supervise.shm, "registry", lambda domain: tmp_path / "registry.json")
    said: list[str] = []

    def make(**options: object) -> tuple[Supervisor, FakeGroup, list[str]]:
        spec = spec_of(tmp_path, **options)
        spec.folder.path.mkdir(parents=True, exist_ok=True)
        group = FakeGroup()
        supervisor = Supervisor(spec, group, 7, said.append)  # type: ignore[arg-type]
        nodes = ["reference_generator", *(f"{c}_controller" for c in spec.controllers)]
        supervisor.start({node: ["true"] for node in [*nodes, "servo_simulator"]})
        return supervisor, group, said

    return make


def test_a_dead_controller_after_the_start_is_a_failure_the_run_survives(started) -> None:
    supervisor, _group, _ = started(controller="smc")
    supervisor.record.startup_seconds = 1.0
    supervisor.procs["smc_controller"].die(-9)
    assert supervisor.poll() is True
    (death,) = supervisor.record.deaths
    assert (death.process, death.returncode, death.signal_name) == ("smc_controller", -9, "SIGKILL")
    assert not death.fatal and not death.respawned and death.failed
    assert death.description.startswith(
        f"smc_controller (pid {os.getpid()}) was killed by SIGKILL before the first step ("
    )  # no ledger of the simulator here: not stepping as far as the launcher can tell
    assert "last words" not in death.description  # a signal: the log's tail says nothing of it
    supervisor.procs["reference_generator"].die(1)
    supervisor.poll()
    assert "exited with status 1" in supervisor.record.deaths[-1].description
    assert "last words of reference_generator" in supervisor.record.deaths[-1].description


def test_a_dead_reference_ends_the_run(started) -> None:
    supervisor, _, _ = started()
    supervisor.procs["reference_generator"].die(1)
    assert supervisor.poll() is False
    assert supervisor.record.ended_by == FATAL and supervisor.record.deaths[0].fatal


def test_a_dead_controller_is_respawned_unless_it_refused_its_start(started) -> None:
    supervisor, _group, said = started(controller="smc", respawn=True)
    supervisor.record.startup_seconds = 1.0
    supervisor.procs["smc_controller"].die(-9)
    assert supervisor.poll() is True
    assert supervisor.record.respawns == ["smc_controller"]
    (restart,) = supervisor.record.restarts
    assert restart.process is supervisor.procs["smc_controller"] and restart.process.name == (
        "smc_controller.1"
    )
    assert said[-1].startswith("  smc_controller was killed by SIGKILL before the first step (")
    assert said[-1].endswith("): respawning")
    assert json.loads(supervisor.spec.folder.pids.read_text())["smc_controller.1"] == os.getpid()
    supervisor.procs["smc_controller"].die(2)  # a refused start-up: another would refuse too
    supervisor.poll()
    assert supervisor.record.respawns == ["smc_controller"]
    assert not supervisor.record.deaths[-1].respawned


def test_ready_and_progress_come_from_the_events(started) -> None:
    supervisor, group, said = started()
    log = EventLog(supervisor.spec.folder.events / f"{os.getpid()}.jsonl")
    log.emit(SimulationStarted("servo_simulator", steps=300))
    log.emit(Progress("servo_simulator", step=30, steps=300))
    assert supervisor.wait_until_ready() is True
    assert supervisor.record.startup_seconds is not None
    assert [line for line in said if not line.startswith("network:")] == [
        "  progress 10 % (step 30)"
    ]
    group.processes[-1].die(0)  # the simulator finished
    supervisor.supervise()
    assert supervisor.record.ended_by == FINISHED and supervisor.record.failures == []


def test_the_deadline_stops_the_run(started) -> None:
    supervisor, _, _ = started()
    supervisor.deadline = 0.0
    assert supervisor.wait_until_ready() is False
    assert supervisor.record.ended_by == TIMEOUT
    assert "did not finish within" in supervisor.record.failures[0]


def test_stop_goes_in_order_and_says_why(started) -> None:
    supervisor, group, said = started()
    group.processes.append(FakeProcess("bag_recorder"))
    order = [p.name for p in stop_order(group)]  # type: ignore[arg-type]
    assert order[0] == "servo_simulator" and order[-1] == "bag_recorder"
    supervisor.stopped_by(15)
    report = stop_graph(supervisor.spec, group, supervisor.record, said.append)  # type: ignore[arg-type]
    assert group.stopped[0] == "servo_simulator" and group.stopped[-1] == "bag_recorder"
    assert (report.reason, report.signal_name, report.status) == (SIGNAL, "SIGTERM", 143)
    assert group.closed and not report.forced


def test_a_forced_stop_kills_the_rest(started) -> None:
    supervisor, group, said = started()
    group.force_at = "reference_generator"
    report = stop_graph(supervisor.spec, group, supervisor.record, said.append)  # type: ignore[arg-type]
    assert report.forced and report.status == FORCED_STATUS
    assert "reference_generator" in report.killed
    assert said[-1].startswith("forced stop: killed")


def test_the_figures_of_a_finished_run(started) -> None:
    supervisor, group, said = started()
    stats = {"steps": 300}
    supervisor.spec.folder.stats.write_text(json.dumps(stats))
    group.processes[-1].die(0)
    supervisor.supervise()
    report = stop_graph(supervisor.spec, group, supervisor.record, said.append)  # type: ignore[arg-type]
    outcome = collect(supervisor, report, 1.5)
    assert (outcome.status, outcome.stats, outcome.failures) == (0, stats, [])
    assert outcome.stop is report and outcome.total_seconds == 1.5
    assert set(outcome.nodes) == {"reference_generator", "asmc_controller", "servo_simulator"}
    group.processes[0].popen.returncode = 3  # a process that ended badly is a failure
    assert collect(supervisor, report, 1.5).status == 1
