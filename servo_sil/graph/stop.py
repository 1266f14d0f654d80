"""The end of a run: its processes stopped in order, the recorder last (the bag finalised)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

from servo_sil import interfaces
from servo_sil.graph.processes import ForcedStopError, ManagedProcess, ProcessGroup
from servo_sil.graph.spec import RunSpec
from servo_sil.graph.supervise import SIGNAL, TIMEOUT, Supervision

#: Exit status of a run whose stop was forced (SIGKILL to every node), as a shell reports it.
FORCED_STATUS = 137
#: Grace of a node without a recorder to wait for, s.
GRACE = 5.0
#: Grace after SIGINT before SIGTERM when no recorder is alive: a node waiting for the
#: acknowledgements of a dead recorder (its readers stay matched until their lease expires) stops
#: waiting on the second signal (``servo_sil.ros.stopping``), s.
NO_RECORDER_GRACE = 2.0


@dataclass(frozen=True)
class StopReport:
    """How the run stopped: why (the supervision's ``ended_by``, the signal), what ended it in
    words (``cause``: ``SIGTERM``, ``--timeout 12 s``, ``bag_recorder was killed by SIGKILL``;
    None: it ran to its end), whether it had to be forced and whom that killed, who was killed
    after their grace (``escalated``), and the exit status this gives the run so far."""

    reason: str
    signal_name: str | None
    forced: bool
    killed: tuple[str, ...]
    status: int
    cause: str | None = None
    escalated: tuple[str, ...] = ()


def stop_order(group: ProcessGroup) -> list[ManagedProcess]:
    """Simulator first, then controllers and reference, the recorder last."""

    def rank(name: str) -> int:
        if name.startswith((interfaces.SIMULATOR_NODE, interfaces.COMPOSED_PROCESS)):
            return 0
        return 2 if name.startswith(interfaces.RECORDER_NODE) else 1

    return sorted(group.processes, key=lambda proc: rank(proc.name))


def stop_in_order(group: ProcessGroup) -> list[str]:
    """Stop every process in :func:`stop_order`, each given its grace; the names of those that
    had to be killed (SIGKILL) after it."""
    order = stop_order(group)
    recorders = [p for p in group.processes if p.name.startswith(interfaces.RECORDER_NODE)]
    recording = any(p.alive() for p in recorders)
    # With a recorder, each node waits for its acknowledgements before it exits
    # (node_support.wait_for_acknowledgements), and the recorder drains its queues
    # (recorder_node.drain): both bounded by RECORDER_DRAIN_LIMIT.
    grace = interfaces.RECORDER_DRAIN_LIMIT + GRACE if recording else NO_RECORDER_GRACE
    escalated = []
    for proc in order:
        if proc in recorders and proc.alive():
            time.sleep(0.3)  # let the last messages of the graph reach the recorder
        alive = proc.alive()
        code = group.stop(proc, grace=grace, term_grace=grace if recording else GRACE)
        if alive and code == -signal.SIGKILL:
            escalated.append(proc.name)
    return escalated


def stop_cause(spec: RunSpec, supervision: Supervision) -> str | None:
    """What ended the run before its end, in words (None: it ran to its end)."""
    if supervision.ended_by == SIGNAL:
        return supervision.signal_name
    if supervision.ended_by == TIMEOUT:
        return f"--timeout {spec.timeout:g} s"
    if supervision.ending is not None:
        ending = supervision.ending
        return f"{ending.node} {ending.how()}"
    return None


def stop_graph(
    spec: RunSpec, group: ProcessGroup, supervision: Supervision, say: Callable[[str], None]
) -> StopReport:
    """Stop the graph in order; a third stop signal meanwhile kills what is left."""
    forced = False
    killed: list[str] = []
    escalated: list[str] = []
    try:
        escalated = stop_in_order(group)
    except ForcedStopError:
        forced = True
        killed = group.kill_all()
        say(f"forced stop: killed {', '.join(killed) or 'nothing'}")
        if spec.bag_dir is not None:
            say(f"the bag was not finalised: run `servo-sil bag repair {spec.bag_dir}`")
    finally:
        group.close()
    status = 0
    if supervision.ended_by == SIGNAL and supervision.signal_name is not None:
        status = 128 + signal.Signals[supervision.signal_name].value
    if forced:
        status = status or FORCED_STATUS
    reason = supervision.ended_by or "unknown"
    cause = stop_cause(spec, supervision)
    return StopReport(
        reason, supervision.signal_name, forced, tuple(killed), status, cause, tuple(escalated)
    )
