"""How fast a respawned controller took over again, read from the logs of the run (pure).

The launcher notes the wall time at which it restarted a controller (``servo-sil run
--respawn``). The restarted node's log then has its "ready" line (node constructed, readers
created) and its "first command" line (the step it answered, the newest state it had received
then, and how long after its first state it answered), and the simulator's log has the step at
which it applied that controller's commands again ("resumed"). :func:`respawn_timing` puts them
together; the run's summary prints :meth:`RespawnTiming.describe`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: ``[INFO] [1797428775.535744390] [smc_controller]: ...`` (rcutils' default console format).
_STAMP = re.compile(r"^\[\w+\] \[(\d+(?:\.\d+)?)\] \[[^\]]*\]: (.*)$")
_FIRST = re.compile(
    r"first command: step (\d+), newest state received: step (\d+), first state received:"
    r" step (\d+); ([\d.]+) ms after the first state received"
)
_RESUMED = re.compile(r"commands from (\w+) resumed at step (\d+)")


def _stamped(lines: Sequence[str]) -> list[tuple[float, str]]:
    out = []
    for line in lines:
        if (match := _STAMP.match(line)) is not None:
            out.append((float(match.group(1)), match.group(2)))
    return out


@dataclass(frozen=True)
class RespawnTiming:
    """One restart of a controller: wall times (s since the epoch) and steps."""

    node: str
    #: When the launcher started the new process.
    restarted_at: float
    #: Node constructed, its readers created (its "ready" log line).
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
        constructed = "" if self.ready_at is None else (
            f", node constructed after {self.ready_at - self.restarted_at:.2f} s"
        )  # fmt: skip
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
    node: str, restarted_at: float, node_log: Sequence[str], simulator_log: Sequence[str]
) -> RespawnTiming:
    """The timing of the restart of ``node`` at ``restarted_at`` from the new process's log and
    the simulator's (the first "resumed" of ``node``'s law after the restart)."""
    ready_at = first_state_at = first_command_at = None
    first_state_step = first_command_step = newest = resumed = None
    for stamp, text in _stamped(node_log):
        if ready_at is None and " ready: " in text:
            ready_at = stamp
        if first_command_at is None and (match := _FIRST.search(text)) is not None:
            first_command_at = stamp
            first_command_step, newest, first_state_step = (int(g) for g in match.groups()[:3])
            first_state_at = stamp - 1e-3 * float(match.group(4))
    law = node.removesuffix("_controller")
    for stamp, text in _stamped(simulator_log):
        match = _RESUMED.search(text)
        if match is not None and match.group(1) == law and stamp >= restarted_at:
            resumed = int(match.group(2))
            break
    return RespawnTiming(node, restarted_at, ready_at, first_state_at, first_state_step,
                         first_command_at, first_command_step, newest, resumed)  # fmt: skip
