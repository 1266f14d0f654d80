"""The health of a run's loop, from the simulator's statistics and events (pure).

A healthy loop applies the active controller's answer at every step. What the run's headline
reports when it did not: the zero-torque (watchdog) steps, each outage by its steps
(:class:`Outage`, from the simulator's ``commands_missing`` / ``commands_resumed`` events), the
stalls of the loop in real time (steps whose tick came more than ``stall_threshold`` late:
:class:`~servo_sim.run_statistics.Stalls`) and the commands missing. Beyond the run's limits
(``stall_limit``, ``open_loop_limit`` and ``missing_limit`` of ``config/graph.yaml`` in real time;
in lockstep, which waits for every command, any zero-torque step or missing command) the run
fails with :data:`servo_sil.exit_status.LOOP_HEALTH`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from servo_sil.events import CommandsMissing, CommandsResumed, Event
from servo_sim.run_statistics import RunStatistics

#: Outages named one by one in the headline; more are counted.
OUTAGES_SHOWN = 3


@dataclass(frozen=True)
class Outage:
    """Zero torque from step ``start`` to ``end`` (excluded; None: to the end of the run) while
    the active controller ``controller`` sent no fresh command."""

    controller: str
    start: int
    end: int | None

    def steps(self, run_steps: int) -> int:
        return (run_steps if self.end is None else self.end) - self.start

    def covers(self, step: int) -> bool:
        """Whether ``step`` is one of the outage's."""
        return self.start <= step and (self.end is None or step < self.end)

    def describe(self, run_steps: int, period: float) -> str:
        """``steps 3951-7392 (t = 3.951-7.393 s)``, ``... to the end``."""
        last = (run_steps if self.end is None else self.end) - 1
        until = ", to the end" if self.end is None else ""
        return (
            f"steps {self.start}-{last} (t = {self.start * period:.3f}-{(last + 1) * period:.3f}"
            f" s{until})"
        )


def outages(simulator_events: Iterable[Event]) -> list[Outage]:
    """Every watchdog outage of a run, in order, from the simulator's events."""
    found: list[Outage] = []
    open_since: CommandsMissing | None = None
    for event in simulator_events:
        if isinstance(event, CommandsMissing) and open_since is None:
            open_since = event
        elif isinstance(event, CommandsResumed) and open_since is not None:
            found.append(Outage(open_since.controller, open_since.step, event.step))
            open_since = None
    if open_since is not None:
        found.append(Outage(open_since.controller, open_since.step, None))
    return found


@dataclass(frozen=True)
class LoopHealth:
    """What a run's loop did that a healthy one does not, and whether it is beyond the limits
    (percent of the run's steps; ``lockstep``: any zero-torque step or missing command)."""

    stats: RunStatistics
    period: float
    open_loop_limit: float
    missing_limit: float
    stall_limit: float = 100.0
    outages: Sequence[Outage] = field(default_factory=tuple)

    @property
    def lockstep(self) -> bool:
        return self.stats.clock_mode == "lockstep"

    def share(self, count: int) -> float:
        """``count`` as a percentage of the run's steps."""
        return 100.0 * count / self.stats.steps if self.stats.steps else 0.0

    @property
    def stalled(self) -> bool:
        stalls = self.stats.stalls
        return stalls is not None and stalls.count > 0

    @property
    def healthy(self) -> bool:
        """Nothing to report: every step had a fresh command, no stall."""
        mux = self.stats.mux
        return mux.watchdog_steps == 0 and mux.commands_missing == 0 and not self.stalled

    def problems(self) -> list[str]:
        """Why the loop fails the run (empty: within its limits)."""
        mux = self.stats.mux
        found = []
        open_loop, missing = self.share(mux.watchdog_steps), self.share(mux.commands_missing)
        if self.lockstep:
            if mux.watchdog_steps:
                found.append(
                    f"{mux.watchdog_steps} zero-torque (watchdog) steps in lockstep, which waits"
                    " for every command"
                )
            if mux.commands_missing and not mux.watchdog_steps:
                found.append(f"{mux.commands_missing} commands missing in lockstep")
            return found
        if open_loop > self.open_loop_limit:
            found.append(
                f"{open_loop:.1f} % of the steps at zero torque (open_loop_limit"
                f" {self.open_loop_limit:g} %)"
            )
        if missing > self.missing_limit:
            found.append(
                f"{missing:.1f} % of the commands missing (missing_limit {self.missing_limit:g} %)"
            )
        stalls = self.stats.stalls
        if stalls is not None and self.share(stalls.steps) > self.stall_limit:
            found.append(
                f"{self.share(stalls.steps):.1f} % of the steps stalled (stall_limit"
                f" {self.stall_limit:g} %)"
            )
        return found

    def headline(self) -> list[str]:
        """The lines above the summary table (none for a healthy loop)."""
        if self.healthy:
            return []
        problems = self.problems()
        mux, steps = self.stats.mux, self.stats.steps
        verdict = (
            "FAILED (exit status 3), beyond its limits: " + "; ".join(problems)
            if problems
            else "within its limits (stall_limit, open_loop_limit, missing_limit)"
        )
        lines = [f"LOOP HEALTH: {verdict}"]
        if mux.watchdog_steps:
            shown = [o.describe(steps, self.period) for o in self.outages[:OUTAGES_SHOWN]]
            more = len(self.outages) - OUTAGES_SHOWN
            where = ", ".join(shown) + (f" and {more} more" if more > 0 else "")
            count = len(self.outages) or mux.watchdog_outages
            lines.append(
                f"  zero torque (watchdog): {mux.watchdog_steps} steps"
                f" ({self.share(mux.watchdog_steps):.1f} % of {steps}) in {count}"
                f" outage{'s' if count != 1 else ''}" + (f": {where}" if where else "")
            )
        stalls = self.stats.stalls
        if stalls is not None and stalls.count:
            lines.append(
                f"  stalls of the loop: {stalls.count} ({stalls.steps} steps whose tick came more"
                f" than {1e3 * stalls.threshold:g} ms late), the longest {stalls.longest:.3f} s at"
                f" step {stalls.longest_step} (t = {stalls.longest_step * self.period:.3f} s)"
            )
        if mux.commands_missing:
            lines.append(
                f"  commands missing: {mux.commands_missing}"
                f" ({self.share(mux.commands_missing):.1f} % of the steps)"
            )
        return lines
