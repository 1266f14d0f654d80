"""The simulator's command multiplexer: which torque acts over each control period, and why.

Pure Python (no rclpy): the simulator node feeds it the commands it receives and asks it, once per
step, for the torque to hold over [t_k, t_k+1). The rules, in one place:

- a command answers the state sample whose stamp it carries (step k);
- a non-finite command is **refused** (counted); it still answers its step, and the previous valid
  command stays in force while it is younger than ``command_timeout``;
- a command beyond ``max_torque`` is **clamped** to +-``max_torque`` (counted);
- the **active** controller's command answering step k is applied over step k (on time); without
  it, in real time the latest valid command is held while younger than ``command_timeout`` (the
  step counts as awaiting: **late** if its answer arrives afterwards, **missing** if never, or
  more than ``AWAIT_HORIZON`` steps later); in lockstep the node has already waited, so the
  **watchdog** applies zero torque;
- the active controller changes by :meth:`CommandMultiplexer.switch` at the start of a step
  (the simulator calls it for a live ``set_parameters`` change or a scheduled one, which
  :mod:`servo_sim.schedule` puts on its step exactly), before that step's command is selected;
- commands of standby controllers are kept (a switch can use a standby's answer to the current
  step) and counted, never applied while they are standby.

Everything the multiplexer counts is in one typed record, :class:`MuxStatistics`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any, NamedTuple

from servo_sim.simulation import sample_time, saturate

#: ``source`` of the torque when no controller's command is applied.
WATCHDOG_SOURCE = "watchdog"
#: Steps an answer may come after its step and still count late: older steps still awaiting one
#: are settled as missing (4 s at 1 kHz), so a long outage keeps at most twice as many.
AWAIT_HORIZON = 4096


# -- statistics ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SwitchRecord:
    """One change of the active controller: at step ``step`` (time ``t``) to ``to``."""

    step: int
    t: float
    to: str
    reason: str


@dataclass
class MuxStatistics:
    """What the multiplexer counted over a run.

    Attributes
    ----------
    commands_received : int
        Valid (finite) commands of the active controller.
    commands_on_time : int
        Steps whose own answer from the active controller was there when the step was taken.
    commands_late : int
        Answers that arrived after their step was taken (real time).
    commands_missing : int
        Steps whose answer never arrived (or arrived only for a later step).
    commands_refused : int
        Non-finite commands of the active controller (refused; the previous command held).
    commands_clamped : int
        Commands of the active controller beyond ``max_torque`` (clamped).
    commands_standby : int
        Valid commands of standby controllers (kept warm, not applied).
    watchdog_steps : int
        Steps with zero torque because no fresh command was there.
    watchdog_outages : int
        Times the watchdog took over (each outage counted once).
    switches : list of SwitchRecord
        Every change of the active controller, in order.
    """

    commands_received: int = 0
    commands_on_time: int = 0
    commands_late: int = 0
    commands_missing: int = 0
    commands_refused: int = 0
    commands_clamped: int = 0
    commands_standby: int = 0
    watchdog_steps: int = 0
    watchdog_outages: int = 0
    switches: list[SwitchRecord] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Flat JSON-ready dict (the keys of the simulator's statistics file)."""
        data = asdict(self)
        data["switches"] = [asdict(s) for s in self.switches]
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MuxStatistics:
        """The record of :meth:`to_json` output (unknown keys ignored, missing ones 0)."""
        names = {f.name for f in fields(cls)} - {"switches"}
        values = {name: int(data[name]) for name in names if data.get(name) is not None}
        switches = [SwitchRecord(**s) for s in data.get("switches") or []]
        return cls(**values, switches=switches)


class Offer(NamedTuple):
    """What happened to one offered command."""

    step: int
    accepted: bool  #: finite (kept; applied if its controller is active)
    active: bool  #: from the active controller
    clamped: bool
    late: bool  #: answered a step that was already taken without it


class Decision(NamedTuple):
    """Torque over [t_k, t_k+1), who it came from, and what changed for the log."""

    torque: float
    source: str
    on_time: bool
    watchdog_started: bool  #: the watchdog took over at this step
    resumed: bool  #: commands resumed after a watchdog outage at this step


# -- multiplexer --------------------------------------------------------------------------
class CommandMultiplexer:
    """The command rules of the simulator (see the module docstring).

    Parameters
    ----------
    controllers : sequence of str
        Controllers whose commands are multiplexed.
    active : str
        The controller applied at the start.
    max_torque : float
        Clamp limit, N m.
    command_timeout : float
        Age (s) beyond which a held command is no longer applied.
    control_period : float
        Ts, s.
    hold_late : bool
        Real time: without the step's own answer, hold the latest valid command (while young
        enough). Lockstep: apply zero torque (the node has already waited for the answer).
    """

    def __init__(
        self,
        controllers: Sequence[str],
        active: str,
        max_torque: float,
        command_timeout: float,
        control_period: float,
        hold_late: bool,
    ) -> None:
        if not controllers:
            raise ValueError("the multiplexer needs at least one controller")
        self.controllers: tuple[str, ...] = tuple(controllers)
        self._check(active)
        self.active = active
        self.max_torque = max_torque
        self.command_timeout = command_timeout
        self.control_period = control_period
        self.hold_late = hold_late
        self.stats = MuxStatistics()
        #: Latest valid command per controller: (step it answers, torque after clamping).
        self.latest: dict[str, tuple[int, float]] = {}
        self._awaiting: set[int] = set()
        self._expired = 0  # awaiting steps settled as missing (AWAIT_HORIZON)
        self._refused: set[int] = set()
        self._watchdog = False
        self._taken = -1  # last step handed out by select()

    def _check(self, controller: str) -> None:
        if controller not in self.controllers:
            raise ValueError(
                f"unknown controller {controller!r}; multiplexed: {', '.join(self.controllers)}"
            )

    # -- switching ----------------------------------------------------------------------------
    def switch(self, step: int, controller: str, reason: str) -> SwitchRecord | None:
        """Apply ``controller`` from step ``step`` on (before that step's :meth:`select`); the
        record of the switch, or None if it was already active."""
        self._check(controller)
        if controller == self.active:
            return None
        self.active = controller
        record = SwitchRecord(step, sample_time(step, self.control_period), controller, reason)
        self.stats.switches.append(record)
        return record

    # -- commands -----------------------------------------------------------------------------
    def offer(self, controller: str, step: int, torque: float) -> Offer:
        """A command of ``controller`` answering ``step`` (its torque as sent)."""
        active = controller == self.active
        if not math.isfinite(torque):
            if active:
                self.stats.commands_refused += 1
                self._refused.add(step)
            return Offer(step, False, active, False, False)
        torque, clamped = saturate(torque, self.max_torque)
        previous = self.latest.get(controller)
        if previous is None or step >= previous[0]:
            self.latest[controller] = (step, torque)
        if not active:
            self.stats.commands_standby += 1
            return Offer(step, True, False, clamped, False)
        self.stats.commands_received += 1
        self.stats.commands_clamped += clamped
        late = step in self._awaiting
        if late:
            self._awaiting.discard(step)
            self.stats.commands_late += 1
        return Offer(step, True, True, clamped, late)

    def has_command(self, step: int) -> bool:
        """The active controller answered ``step`` (a refused answer counts: no more waiting)."""
        latest = self.latest.get(self.active)
        return (latest is not None and latest[0] >= step) or step in self._refused

    def select(self, step: int) -> Decision:
        """The torque over step ``step`` under the rules; called once per step, in order."""
        self._taken = step
        latest = self.latest.get(self.active)
        refused = step in self._refused
        if latest is not None and latest[0] == step:
            self.stats.commands_on_time += 1
            on_time = fresh = True
        else:
            on_time = False
            if not refused:
                self._awaiting.add(step)  # late or missing: settled when (if) it arrives
                if len(self._awaiting) > 2 * AWAIT_HORIZON:
                    self._settle(step - AWAIT_HORIZON)
            age = math.inf if latest is None else (step - latest[0]) * self.control_period
            fresh = (self.hold_late or refused) and age <= self.command_timeout
            self._refused.discard(step)
        if fresh:
            assert latest is not None
            resumed, self._watchdog = self._watchdog, False
            return Decision(latest[1], self.active, on_time, False, resumed)
        self.stats.watchdog_steps += 1
        started = not self._watchdog
        if started:
            self._watchdog = True
            self.stats.watchdog_outages += 1
        return Decision(0.0, WATCHDOG_SOURCE, False, started, False)

    def _settle(self, before: int) -> None:
        """Count the steps before ``before`` still awaiting an answer as missing."""
        expired = [k for k in self._awaiting if k < before]
        self._awaiting.difference_update(expired)
        self._expired += len(expired)

    @property
    def outstanding(self) -> int:
        """Steps taken whose answer has not come (yet): the missing ones so far."""
        return len(self._awaiting)

    @property
    def watchdog_active(self) -> bool:
        """The watchdog applied zero torque at the last step."""
        return self._watchdog

    def finish(self) -> MuxStatistics:
        """Close the accounting (awaiting answers are missing) and return the statistics."""
        self.stats.commands_missing = len(self._awaiting) + self._expired
        return self.stats
