"""How fast a respawned controller took over again, read from the events of the run (pure).

The launcher notes the wall time at which it restarted a controller (``servo-sil run
--respawn``). The restarted process then reports that its node is ready (constructed, readers
created) and its first command (the step it answered, the newest state it had received then,
and how long after its first state it answered); the simulator reports the step at which it
applied that controller's commands again (:class:`~servo_sil.events.CommandsResumed`).
:func:`respawn_timing` puts them together; the run's summary prints
:meth:`RespawnTiming.describe`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from servo_sil.events import CommandsResumed, Event, FirstCommand, NodeReady


@dataclass(frozen=True)
class RespawnTiming:
    """One restart of a controller: wall times (s since the epoch) and steps."""

    node: str
    #: When the launcher started the new process.
    restarted_at: float
    #: Node constructed, its readers created.
    ready_at: float | None = None
    #: Its first state sample received: subscriptions matched, data flowing.
    first_state_at: float | None = None
    first_state_step: int | None = None
    #: Its first command, the step it answered, and the newest state it had received by then.
    first_command_at: float | None = None
    first_command_step: int | None = None
    newest_state_step: int | None = None
    #: The step from which the simulator applied its commands again.
    resumed_step: int | None = None

    def describe(self) -> str:
        """One line for the run's summary."""
        if self.first_state_at is None or self.first_command_at is None:
            return f"respawned {self.node}: no command from it after the restart"
        constructed = ""
        if self.ready_at is not None:
            constructed = f", node constructed after {self.ready_at - self.restarted_at:.2f} s"
        text = (
            f"respawned {self.node}: ready (first state received)"
            f" {self.first_state_at - self.restarted_at:.2f} s after the restart{constructed};"
            f" first command"
            f" {1e3 * (self.first_command_at - self.first_state_at):.1f} ms after ready, for step"
            f" {self.first_command_step} (newest state received then: step"
            f" {self.newest_state_step})"
        )
        if self.resumed_step is not None:
            text += f"; the simulator applied its commands again from step {self.resumed_step}"
        return text

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def respawn_timing(
    node: str,
    restarted_at: float,
    node_events: Sequence[Event],
    simulator_events: Sequence[Event],
) -> RespawnTiming:
    """The timing of the restart of ``node`` at ``restarted_at`` from the new process's events
    and the simulator's (the first "resumed" of ``node``'s law after the restart)."""
    ready = next((e for e in node_events if isinstance(e, NodeReady)), None)
    first = next((e for e in node_events if isinstance(e, FirstCommand)), None)
    law = node.removesuffix("_controller")
    resumed = next(
        (
            e
            for e in simulator_events
            if isinstance(e, CommandsResumed)
            and e.controller == law
            and e.wall_time >= restarted_at
        ),
        None,
    )
    return RespawnTiming(
        node,
        restarted_at,
        ready_at=None if ready is None else ready.wall_time,
        first_state_at=None if first is None else first.wall_time - first.after_first_state,
        first_state_step=None if first is None else first.first_state_step,
        first_command_at=None if first is None else first.wall_time,
        first_command_step=None if first is None else first.step,
        newest_state_step=None if first is None else first.newest_state_step,
        resumed_step=None if resumed is None else resumed.step,
    )
