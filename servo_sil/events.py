"""What the nodes tell the launcher, as data: typed event records in one JSON-lines file per
process, in the run folder (``runs/<name>/events/<pid>.jsonl``).

A node reports its start-up, that it is ready, its progress, the faults it sees and its end
figures with :func:`emit`; the launcher and :mod:`servo_sil.graph.respawn` read them with
:class:`EventReader` / :func:`read_events`. Log lines are for people only: rewording one changes
nothing a tool reads.

Why files: a line is appended with one ``write`` on a file opened ``O_APPEND``, so records of a
process that is killed stop at its last complete line (a cut line is skipped), every process
(a respawned one too, under its new pid) has its own file, and the run folder keeps them for
whoever looks afterwards. Without ``$SERVO_SIL_EVENTS_DIR`` (a node started by hand),
:func:`emit` does nothing. No rclpy here: the records are read by tools that have none.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

#: The folder each process of a run writes its events to (set by the launcher).
EVENTS_DIR_ENV = "SERVO_SIL_EVENTS_DIR"


@dataclass(frozen=True)
class Event:
    """One record: which node, which process, when (wall clock, s since the epoch)."""

    kind: ClassVar[str] = "event"
    node: str
    pid: int = field(default_factory=os.getpid)
    wall_time: float = field(default_factory=time.time)

    def to_json(self) -> dict[str, Any]:
        return {"event": self.kind, **dataclasses.asdict(self)}


@dataclass(frozen=True)
class NodeReady(Event):
    """The node is constructed: parameters declared, readers and writers created."""

    kind: ClassVar[str] = "node_ready"


@dataclass(frozen=True)
class SimulationStarted(Event):
    """The simulator found the graph and starts stepping (just before step 0)."""

    kind: ClassVar[str] = "simulation_started"
    steps: int = 0
    control_period: float = 0.0
    clock_mode: str = ""
    active_controller: str = ""
    layout: str = ""


@dataclass(frozen=True)
class Progress(Event):
    """``step`` of ``steps`` integrated."""

    kind: ClassVar[str] = "progress"
    step: int = 0
    steps: int = 0

    @property
    def percent(self) -> int:
        return 100 * self.step // self.steps if self.steps else 100

    def describe(self) -> str:
        return f"progress {self.percent} % (step {self.step})"


@dataclass(frozen=True)
class CommandsMissing(Event):
    """The active controller sent no fresh command within ``command_timeout``: zero torque
    from ``step`` (the watchdog), until its commands resume."""

    kind: ClassVar[str] = "commands_missing"
    controller: str = ""
    step: int = 0


@dataclass(frozen=True)
class CommandsResumed(Event):
    """The active controller's commands are applied again from ``step``."""

    kind: ClassVar[str] = "commands_resumed"
    controller: str = ""
    step: int = 0


@dataclass(frozen=True)
class FirstCommand(Event):
    """A controller's first command: the step it answered, the newest state it had by then,
    its first state, and how long after the first state it answered (s)."""

    kind: ClassVar[str] = "first_command"
    step: int = 0
    newest_state_step: int = 0
    first_state_step: int = 0
    after_first_state: float = 0.0


@dataclass(frozen=True)
class SimulationFinished(Event):
    """The simulator's end figures (the full record is ``simulator_stats.json``)."""

    kind: ClassVar[str] = "simulation_finished"
    steps: int = 0
    real_time_factor: float | None = None
    commands_missing: int = 0
    commands_late: int = 0
    stopped_by: str | None = None


@dataclass(frozen=True)
class NodeFailed(Event):
    """A node stopped its process on an error (``run_nodes``: the process exits with status 2,
    or 1 for an unforeseen exception): ``starting`` when the node refused to start (a parameter
    it refuses, a graph that did not connect), else an error while it ran (a bag it cannot
    write); ``error`` is the message, ``errno`` the name of the OS error behind it (``ENOSPC``)
    when there is one, ``process`` the process's name (several nodes share one when composed)."""

    kind: ClassVar[str] = "node_failed"
    process: str = ""
    starting: bool = False
    error: str = ""
    errno: str | None = None

    def describe(self) -> str:
        """``servo_simulator refused to start: inertia must be > 0 ...``."""
        how = "refused to start" if self.starting else "failed"
        cause = f" ({self.errno})" if self.errno and self.errno not in self.error else ""
        return f"{self.node} {how}: {self.error}{cause}"


@dataclass(frozen=True)
class NodeStopped(Event):
    """The nodes of a process stop on a stop signal (``SIGINT``, ``SIGTERM``) it received."""

    kind: ClassVar[str] = "node_stopped"
    process: str = ""
    signal: str = ""


#: Every record type by its ``event`` name.
EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (
        NodeReady,
        SimulationStarted,
        Progress,
        CommandsMissing,
        CommandsResumed,
        FirstCommand,
        SimulationFinished,
        NodeFailed,
        NodeStopped,
    )
}


def event_from_json(data: Mapping[str, Any]) -> Event | None:
    """The record of one parsed line (None: an unknown kind, from a newer version)."""
    cls = EVENT_TYPES.get(str(data.get("event")))
    if cls is None:
        return None
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in data.items() if k in names})


class EventLog:
    """Appends a process's events to its file (one ``write`` per record, ``O_APPEND``)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._fd: int | None = None

    def emit(self, event: Event) -> None:
        if self.path is None:
            return
        if self._fd is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.write(self._fd, (json.dumps(event.to_json()) + "\n").encode())


_LOG: dict[int, EventLog] = {}


def process_log() -> EventLog:
    """This process's event log: ``$SERVO_SIL_EVENTS_DIR/<pid>.jsonl``, or one that writes
    nowhere without the variable (a new one after a fork: its own pid, its own file)."""
    pid = os.getpid()
    if pid not in _LOG:
        folder = os.environ.get(EVENTS_DIR_ENV)
        _LOG.clear()
        _LOG[pid] = EventLog(Path(folder) / f"{pid}.jsonl" if folder else None)
    return _LOG[pid]


def emit(event: Event) -> None:
    """Report ``event`` to whoever supervises this process (see the module docstring)."""
    process_log().emit(event)


class EventReader:
    """Reads the events of a run's folder as they come: each call to :meth:`new` returns the
    complete records appended since the last call, file by file in time order."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._offsets: dict[Path, int] = {}

    def new(self) -> list[Event]:
        found: list[Event] = []
        for path in sorted(self.folder.glob("*.jsonl")) if self.folder.is_dir() else []:
            found += self._read(path)
        return sorted(found, key=lambda event: event.wall_time)

    def _read(self, path: Path) -> Iterator[Event]:
        start = self._offsets.get(path, 0)
        try:
            with path.open("rb") as stream:
                stream.seek(start)
                data = stream.read()
        except OSError:
            return
        complete = data[: data.rfind(b"\n") + 1]  # a line being written waits for the next call
        self._offsets[path] = start + len(complete)
        for line in complete.splitlines():
            try:
                event = event_from_json(json.loads(line))
            except (ValueError, TypeError):
                continue  # a line cut by a crash, or written by something else
            if event is not None:
                yield event


def read_events(folder: Path) -> list[Event]:
    """Every complete event of a run's ``events/`` folder, in time order."""
    return EventReader(folder).new()
