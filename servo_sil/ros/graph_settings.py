"""Specs of the node graph's traffic settings, whose values are in ``config/graph.yaml``.

The settings that are not physical constants (how often ``/clock`` is published, the chunk sizes
of the streams, queue depths, the simulator's waits) get a ``ParameterSpec`` each
(``servo_sim.parameters``), as the model's parameters do: integer or double, unit, range,
read-only or not. The table is :class:`GraphSettings`; :func:`graph_defaults` reads
``config/graph.yaml`` and checks it against the table (a setting without a value, a value
without a setting, a value out of range are errors). Every node declares the settings it uses
through :func:`servo_sil.ros.node_support.declare_graph_settings`, so the simulator, the
reference and the controllers refuse a bad value by one rule and one message, the rule ``--set``
applies before a run (``servo_sil.graph.overrides``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from servo_sil.ros.messages import HISTORY_DEPTH
from servo_sim.parameters import (
    ParameterError,
    ParameterSpec,
    build,
    load_parameters,
    spec,
    specs_of,
)

#: ``config/graph.yaml``, the values of the table.
GRAPH_FILE = "graph"

#: The reference's history keeps ``HISTORY_DEPTH`` messages: at most half of them ahead of /clock.
MAX_LOOKAHEAD = HISTORY_DEPTH // 2

#: SCHED_FIFO priorities are 1 to 99 on Linux; 0 asks for none.
MAX_REALTIME_PRIORITY = 99


def _count(
    description: str, unit: str, read_only: str, maximum: float = math.inf
) -> dict[str, Any]:
    """The spec of a whole number of at least 1 (``maximum`` at the most) that start-up fixes
    (why: ``read_only``)."""
    return spec(description, unit, minimum=1, maximum=maximum, integer=True, read_only=read_only)


def _share_limit(description: str) -> dict[str, Any]:
    """The spec of a share of the run's steps, 0 to 100 %, that the launcher judges the run by
    at its end."""
    return spec(
        description,
        "%",
        minimum=0.0,
        maximum=100.0,
        read_only="the launcher judges the run at its end",
    )


@dataclass(frozen=True)
class GraphSettings:
    """The graph's traffic settings (``config/graph.yaml``); the effect of each: docs/graph.md."""

    clock_divider: int = field(
        metadata=_count(
            "publish /clock every N control periods (1: every period)",
            "periods",
            "the /clock grid of the run is set at start-up",
        )
    )
    chunk: int = field(
        metadata=_count(
            "reference samples per /servo/reference message",
            "samples",
            "the reference's messages and the controllers' reference queue are sized"
            " for it at start-up",
        )
    )
    stream_chunk: int = field(
        metadata=_count(
            "samples per message of /servo/applied_effort and of the controllers' internals",
            "samples",
            "the chunked streams are built at start-up",
        )
    )
    lookahead: int = field(
        metadata=_count(
            "reference samples published ahead of /clock",
            "samples",
            "the reference's lead and the controllers' reference queue are sized for it at"
            " start-up",
            maximum=MAX_LOOKAHEAD,
        )
    )
    state_queue_depth: int = field(
        metadata=_count(
            "states a controller queues (1: the newest only)",
            "states",
            "the depth of the controller's /joint_states subscription, made at start-up",
        )
    )
    first_command_timeout: float = field(
        metadata=spec(
            "wall-time wait for the command of step 0 (start-up, both clock modes)",
            "s",
            minimum=0.0,
        )
    )
    lockstep_timeout: float = field(
        metadata=spec("lockstep: wall-time wait for each later command", "s", minimum=0.0)
    )
    startup_timeout: float = field(
        metadata=spec(
            "wait for the expected graph before t = 0",
            "s",
            minimum=0.0,
            read_only="used once, before t = 0",
        )
    )
    tick_spin: float = field(
        metadata=spec(
            "real time: the last part of each wait for a tick is spent polling, not asleep (a"
            " vCPU woken from sleep can be late; 0: sleep to the tick)",
            "s",
            minimum=0.0,
            maximum=1e-3,
            read_only="the loop's schedule is set at start-up",
        )
    )
    realtime_priority: int = field(
        metadata=spec(
            "real time: SCHED_FIFO priority the launcher gives the graph's processes when the OS"
            " grants it (0: normal priority)",
            "1",
            minimum=0,
            maximum=MAX_REALTIME_PRIORITY,
            integer=True,
            read_only="the launcher sets it when it starts the processes",
        )
    )

    stall_threshold: float = field(
        metadata=spec(
            "real time: a step whose tick came more than this late is a stall of the loop (the"
            " run's headline counts the stalls and names the longest)",
            "s",
            minimum=0.0,
            read_only="the simulator counts the stalls at the end of the run",
        )
    )
    stall_limit: float = field(
        metadata=_share_limit(
            "real time: a run with more stalled steps (stall_threshold) than this share fails"
            " (exit status 3)",
        )
    )
    open_loop_limit: float = field(
        metadata=_share_limit(
            "real time: a run with more zero-torque (watchdog) steps than this share fails (exit"
            " status 3); a lockstep run fails at any",
        )
    )
    missing_limit: float = field(
        metadata=_share_limit(
            "real time: a run with more commands missing than this share of its steps fails"
            " (exit status 3); a lockstep run fails at any",
        )
    )

    def consistency_problem(self) -> str | None:
        """Why the settings contradict each other, or ``None``."""
        return cross_problem(dataclasses.asdict(self))


#: The graph settings each kind of node declares (``declare_graph_settings``), so the launcher
#: gives each node the settings it uses and no others.
NODE_SETTINGS: dict[str, tuple[str, ...]] = {
    "simulator": (
        "first_command_timeout", "clock_divider", "stream_chunk", "lockstep_timeout",
        "startup_timeout", "realtime_priority", "tick_spin", "stall_threshold",
        "stall_limit", "open_loop_limit", "missing_limit",
    ),
    "reference": ("lookahead", "chunk"),
    "controller": ("state_queue_depth", "stream_chunk", "lookahead", "chunk"),
}  # fmt: skip


def cross_problem(values: Mapping[str, Any]) -> str | None:
    """Why the settings among ``values`` contradict each other (a reference message longer than
    the lead), or ``None``; rules whose settings are not all in ``values`` are skipped."""
    if "chunk" in values and "lookahead" in values:
        chunk, lookahead = values["chunk"], values["lookahead"]
        if not 1 <= chunk <= lookahead:
            return f"chunk must lie in [1, lookahead = {lookahead}], got {chunk}"
    return None


def graph_specs() -> dict[str, ParameterSpec]:
    """The spec of every graph setting, by name, in the table's order."""
    return {s.name: s for s in specs_of(GraphSettings)}


def table_problems(values: Mapping[str, Any], source: str = "config/graph.yaml") -> list[str]:
    """Where ``values`` (a graph.yaml) and the table disagree: a setting without a value, a value
    without a setting."""
    specs = graph_specs()
    problems = []
    missing = [name for name in specs if name not in values]
    if missing:
        problems.append(f"{source}: no value for the graph setting(s) {', '.join(missing)}")
    unknown = [name for name in values if name not in specs]
    if unknown:
        problems.append(
            f"{source}: {', '.join(unknown)} has no spec in servo_sil/ros/graph_settings.py"
            " (GraphSettings)"
        )
    return problems


def checked_graph_values(
    values: Mapping[str, Any], source: str = "config/graph.yaml"
) -> dict[str, Any]:
    """``values`` checked against the table, in its order, each of its spec's type.

    Raises
    ------
    ParameterError
        A setting has no value, a value has no setting, or a value breaks its spec or a cross
        rule.
    """
    problems = table_problems(values, source)
    if problems:
        raise ParameterError("; ".join(problems))
    settings = build(GraphSettings, values, source)
    return dataclasses.asdict(settings)


def graph_defaults(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The values of ``config/graph.yaml``, checked against the table; ``overrides`` of the
    names it has replace them (a run's ``--set``, which holds other parameters too).

    Raises
    ------
    ParameterError
        See :func:`checked_graph_values`.
    """
    values = load_parameters(GRAPH_FILE)
    values.update({name: value for name, value in (overrides or {}).items() if name in values})
    return checked_graph_values(values)
