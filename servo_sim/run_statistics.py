"""The typed record of one simulator run (what ``simulator_stats.json`` holds).

Pure Python: the simulator node writes it, the run summary, the demo and the benchmark read it
back with :meth:`RunStatistics.from_json` instead of looking up string keys.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar, cast

import numpy as np

from servo_sim.multiplexer import MuxStatistics

Record = TypeVar("Record", bound="FlatRecord")


class FlatRecord:
    """A dataclass of plain fields whose JSON is the dict of its fields (``None``: no record)."""

    @classmethod
    def from_json(cls: type[Record], data: Mapping[str, Any] | None) -> Record | None:
        """The record of ``data`` (``None`` for an empty or missing one)."""
        if not data:
            return None
        return cls(**{f.name: data[f.name] for f in fields(cast(Any, cls))})

    def to_json(self) -> dict[str, Any]:
        """The dict of the record's fields."""
        return {f.name: getattr(self, f.name) for f in fields(cast(Any, self))}


@dataclass(frozen=True)
class TimingSummary(FlatRecord):
    """Count, min, p50, p99, max and mean of a timing series, in seconds."""

    count: int
    min: float
    p50: float
    p99: float
    max: float
    mean: float


@dataclass(frozen=True)
class Stalls(FlatRecord):
    """Real time: the stalls of the loop, stretches of consecutive steps whose tick came more
    than ``threshold`` s late (the loop then catches up, step after step, each less late).

    Attributes
    ----------
    threshold : float
        Lateness beyond which a step is stalled, s.
    count : int
        Stalls (maximal stretches of stalled steps).
    steps : int
        Stalled steps.
    longest : float
        The largest lateness of a step, s: how long the loop stood still at most.
    longest_step : int
        The step of that lateness (the first step after the loop stood still).
    """

    threshold: float
    count: int
    steps: int
    longest: float
    longest_step: int

    @classmethod
    def of(cls, lateness: Sequence[float], threshold: float) -> Stalls:
        """The stalls of a run whose step k's tick came ``lateness[k]`` s late."""
        late = np.asarray(lateness, dtype=float)
        stalled = late > threshold
        starts = int(np.count_nonzero(stalled[1:] & ~stalled[:-1])) + int(stalled[:1].sum())
        worst = int(np.argmax(late)) if late.size else 0
        return cls(
            threshold=float(threshold),
            count=starts,
            steps=int(np.count_nonzero(stalled)),
            longest=float(late[worst]) if late.size else 0.0,
            longest_step=worst,
        )


@dataclass
class RunStatistics:
    """One simulator run.

    Attributes
    ----------
    node : str
        The simulator's node name.
    clock_mode : str
        ``lockstep`` or ``realtime``.
    layout : str
        ``separate`` or ``composed`` (the process layout of the graph).
    steps : int
        Control steps simulated.
    samples_published : int
        State samples published on ``/joint_states`` during the steps.
    simulated_seconds, wall_seconds : float
        Simulated time and the wall time of the stepping loop.
    first_step_wall_time : float or None
        ``time.time()`` at step 0.
    active_controller : str
        The controller applied at the end.
    mux : MuxStatistics
        The command multiplexer's accounting.
    command_latency : TimingSummary or None
        State published to the active controller's command received, s.
    publish_lateness : TimingSummary or None
        Real time: state publish time minus its absolute deadline, s.
    cpu_seconds : float or None
        CPU time of the simulator's process (every thread) over the stepping loop: with the
        composed layout, the graph's CPU but for a recorder of its own.
    scheduling : str
        The stepping thread's scheduling policy (``SCHED_FIFO 20``, ``normal``).
    clock_published : int
        ``/clock`` messages published (the final one included).
    changes : list of dict
        Parameter changes as they took effect (``servo_sim.schedule.AppliedChange.to_dict``).
    changes_refused : list of str
        Scheduled changes the simulator refused when their step came, with the reason.
    stopped_at : float or None
        A run stopped early: the simulated time its last integrated step ended.
    stopped_by : str or None
        Why it stopped early (a signal, the timeout, a failure).
    ticks_in_time : int or None
        Real time: steps whose state went out less than one period after its deadline, so
        that its command could still be applied before the next tick (the tick floor of the
        on-time share: :attr:`tick_floor`).
    stalls : Stalls or None
        Real time: the stalls of the loop (None: lockstep, or an older statistics file).
    """

    node: str
    clock_mode: str
    steps: int
    samples_published: int
    simulated_seconds: float
    wall_seconds: float
    active_controller: str
    layout: str = "separate"
    first_step_wall_time: float | None = None
    mux: MuxStatistics = field(default_factory=MuxStatistics)
    command_latency: TimingSummary | None = None
    publish_lateness: TimingSummary | None = None
    cpu_seconds: float | None = None
    scheduling: str = ""
    clock_published: int = 0
    changes: list[dict[str, Any]] = field(default_factory=list)
    changes_refused: list[str] = field(default_factory=list)
    stopped_at: float | None = None
    stopped_by: str | None = None
    ticks_in_time: int | None = None
    stalls: Stalls | None = None

    @property
    def real_time_factor(self) -> float | None:
        """Simulated seconds per wall second of the stepping loop."""
        return self.simulated_seconds / self.wall_seconds if self.wall_seconds > 0 else None

    @property
    def on_time_share(self) -> float | None:
        """Share of steps whose command was applied over its own step (0..1)."""
        return self.mux.commands_on_time / self.steps if self.steps else None

    @property
    def tick_floor(self) -> float | None:
        """Real time: the share of steps (0..1) whose tick came in time for an on-time command,
        the best on-time share the run's own ticks allowed (None in lockstep)."""
        if self.ticks_in_time is None or not self.steps:
            return None
        return self.ticks_in_time / self.steps

    def to_json(self) -> dict[str, Any]:
        """Flat JSON (the multiplexer's counts at top level, as the file always had them)."""
        return {
            "node": self.node,
            "clock_mode": self.clock_mode,
            "layout": self.layout,
            "steps": self.steps,
            "samples_published": self.samples_published,
            "simulated_seconds": self.simulated_seconds,
            "wall_seconds": self.wall_seconds,
            "first_step_wall_time": self.first_step_wall_time,
            "real_time_factor": self.real_time_factor,
            **self.mux.to_json(),
            "command_latency_s": self.command_latency and self.command_latency.to_json(),
            "publish_lateness_s": self.publish_lateness and self.publish_lateness.to_json(),
            "active_controller": self.active_controller,
            "cpu_seconds": self.cpu_seconds,
            "scheduling": self.scheduling,
            "clock_published": self.clock_published,
            "changes": list(self.changes),
            "changes_refused": list(self.changes_refused),
            "stopped_at": self.stopped_at,
            "stopped_by": self.stopped_by,
            "ticks_in_time": self.ticks_in_time,
            "stalls": self.stalls and self.stalls.to_json(),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunStatistics:
        """The record of a statistics file."""
        return cls(
            node=str(data.get("node", "")),
            clock_mode=str(data["clock_mode"]),
            layout=str(data.get("layout", "separate")),
            steps=int(data["steps"]),
            samples_published=int(data.get("samples_published", data["steps"])),
            simulated_seconds=float(data["simulated_seconds"]),
            wall_seconds=float(data["wall_seconds"]),
            first_step_wall_time=data.get("first_step_wall_time"),
            active_controller=str(data.get("active_controller", "")),
            mux=MuxStatistics.from_json(data),
            command_latency=TimingSummary.from_json(data.get("command_latency_s")),
            publish_lateness=TimingSummary.from_json(data.get("publish_lateness_s")),
            cpu_seconds=data.get("cpu_seconds"),
            scheduling=str(data.get("scheduling") or ""),
            clock_published=int(data.get("clock_published") or 0),
            changes=list(data.get("changes") or []),
            changes_refused=[str(r) for r in data.get("changes_refused") or []],
            stopped_at=data.get("stopped_at"),
            stopped_by=data.get("stopped_by"),
            ticks_in_time=data.get("ticks_in_time"),
            stalls=Stalls.from_json(data.get("stalls")),
        )
