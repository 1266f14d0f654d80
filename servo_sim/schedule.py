"""Parameter changes while the loop runs: the schedule, the step rule and the values in force.

One definition of "exact", shared by the offline runner and the nodes: a change scheduled at
simulation time T takes effect at step ``k = effect_step(T, Ts)``, the first control sample with
``k Ts >= T`` (a T on the grid is its own step). At step k

- a controller's change acts on the command it computes for the sample taken at ``k Ts``;
- a plant change acts on the interval ``[k Ts, (k + 1) Ts)`` that the simulator integrates next;
- ``active_controller`` selects whose command is applied over that interval.

So a plant change at T and a gain change at T meet at the same sample: the new gain answers the
first state measured at or after T, and the new plant moves from that state on. A live change
(``set_parameters`` while the graph runs) follows the same rule from the next step or sample
that the node processes.

Changes are addressed by node and parameter name, as in ``ros2 param set``:
``servo_simulator`` holds the plant, the actuator limit, the watchdog timeout and the
multiplexer's ``active_controller``; ``<law>_controller`` holds the constants of one law.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from servo_sim.parameters import (
    ParameterError,
    ParameterSpec,
    PlantParameters,
    SimulationSettings,
    replaced,
    specs_of,
)

#: The simulator node: plant, clock and command multiplexer.
SIMULATOR_NODE = "servo_simulator"
#: The simulator's parameter naming the controller whose commands are applied.
ACTIVE_CONTROLLER = "active_controller"
#: How a change came about, as recorded.
SCHEDULED = "scheduled"
LIVE = "set_parameters"

#: A parameter value a change can carry.
Scalar = float | int | bool | str

#: Relative tolerance of a change time on the sample grid (T = 1.0 at Ts = 1e-3 is step 1000).
GRID_TOLERANCE = 1e-9


def controller_node_name(controller: str) -> str:
    """Node name of a controller, e.g. ``smc_controller``."""
    return f"{controller}_controller"


def controller_of_node(node: str) -> str | None:
    """The law a controller node runs (``asmc_controller`` -> ``asmc``), None for other nodes."""
    suffix = controller_node_name("")
    return (node[: -len(suffix)] or None) if node.endswith(suffix) else None


def effect_step(time: float, control_period: float) -> int:
    """The step at which a change scheduled at ``time`` takes effect: first ``k`` with
    ``k Ts >= time`` (times within ``GRID_TOLERANCE`` of a sample are that sample)."""
    ratio = time / control_period
    nearest = round(ratio)
    if abs(ratio - nearest) <= GRID_TOLERANCE * max(1.0, abs(ratio)):
        return int(nearest)
    return math.ceil(ratio)


def parse_value(text: str) -> Any:
    """A value as typed on a command line (``--set-at``, ``--set``, ``param set``): YAML as ROS
    reads it (``5`` int, ``5.0``/``1e-3``/``5e3`` float, ``true`` bool, ``[a, b]`` list),
    anything else text."""
    from servo_sim import ros_yaml

    try:
        value = ros_yaml.load(text)
    except ros_yaml.YAMLError:
        return text
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, int, float, list)):
        return value
    return text


@dataclass(frozen=True)
class ParameterChange:
    """Set ``node``'s parameter ``name`` to ``value`` at simulation time ``time`` (s)."""

    time: float
    node: str
    name: str
    value: Scalar

    def step(self, control_period: float) -> int:
        """The step it takes effect at (:func:`effect_step`)."""
        return effect_step(self.time, control_period)

    @property
    def text(self) -> str:
        """The ``--set-at`` spelling: ``1 servo_simulator:load_torque=4``."""
        return f"{self.time:g} {self.node}:{self.name}={self.value}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ParameterChange:
        """Inverse of :meth:`to_dict`."""
        return cls(float(data["time"]), str(data["node"]), str(data["name"]), data["value"])


def parse_change(time_text: str, assignment: str) -> ParameterChange:
    """``--set-at T NODE:NAME=VALUE`` as a change; a :class:`ParameterError` says what is wrong."""
    where = f"--set-at {time_text} {assignment}"
    try:
        time = float(time_text)
    except ValueError:
        raise ParameterError(f"{where}: T must be a time in s, got {time_text!r}") from None
    if not math.isfinite(time):
        raise ParameterError(f"{where}: T must be finite, got {time_text!r}")
    target, sep, text = assignment.partition("=")
    node, colon, name = target.partition(":")
    if not sep or not colon or not node.strip() or not name.strip() or not text.strip():
        raise ParameterError(
            f"{where}: expected NODE:NAME=VALUE, e.g. servo_simulator:load_torque=4.0"
        )
    return ParameterChange(time, node.strip().lstrip("/"), name.strip(), parse_value(text.strip()))


@dataclass(frozen=True)
class Schedule:
    """Changes ordered by time (ties keep the order given)."""

    changes: tuple[ParameterChange, ...] = ()

    def __post_init__(self) -> None:
        ordered = tuple(sorted(self.changes, key=lambda c: c.time))
        object.__setattr__(self, "changes", ordered)

    def __iter__(self) -> Iterator[ParameterChange]:
        return iter(self.changes)

    def __len__(self) -> int:
        return len(self.changes)

    def __bool__(self) -> bool:
        return bool(self.changes)

    def switch_targets(self) -> list[str]:
        """Controllers that ``active_controller`` changes switch to (they must run)."""
        return [
            str(c.value)
            for c in self.changes
            if c.node == SIMULATOR_NODE and c.name == ACTIVE_CONTROLLER
        ]

    def for_node(self, node: str) -> Schedule:
        """The changes addressed to ``node``."""
        return Schedule(tuple(c for c in self.changes if c.node == node))

    def to_json(self) -> str:
        """Compact JSON (a node parameter, ``settings.json``)."""
        return json.dumps([c.to_dict() for c in self.changes])

    @classmethod
    def from_json(cls, text: str) -> Schedule:
        """Inverse of :meth:`to_json`; a :class:`ParameterError` for malformed text."""
        try:
            items = json.loads(text or "[]")
            return cls(tuple(ParameterChange.from_dict(item) for item in items))
        except (ValueError, TypeError, KeyError) as error:
            raise ParameterError(f"schedule is not a JSON list of changes: {error}") from None


class ScheduleCursor:
    """Hands out, once and in order, the changes due at each step (those of earlier steps too,
    for a node that skipped samples)."""

    def __init__(self, schedule: Schedule, control_period: float) -> None:
        self._queue = [(c.step(control_period), c) for c in schedule]
        self._next = 0
        #: Step of the next change (a cheap per-step test), None when none is left.
        self.next_step: int | None = self._queue[0][0] if self._queue else None

    def due(self, step: int) -> list[ParameterChange]:
        """Changes whose step is ``<= step`` and that were not handed out yet."""
        if self.next_step is None or step < self.next_step:
            return []
        start = self._next
        while self._next < len(self._queue) and self._queue[self._next][0] <= step:
            self._next += 1
        self.next_step = self._queue[self._next][0] if self._next < len(self._queue) else None
        return [c for _, c in self._queue[start : self._next]]


@dataclass(frozen=True)
class AppliedChange:
    """A change as it took effect: at ``step`` (time ``t``), ``old`` -> ``new``, and how."""

    step: int
    t: float
    node: str
    name: str
    old: Scalar
    new: Scalar
    source: str = SCHEDULED

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the recorded change message)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AppliedChange:
        """Inverse of :meth:`to_dict`."""
        return cls(
            int(data["step"]),
            float(data["t"]),
            str(data["node"]),
            str(data["name"]),
            data["old"],
            data["new"],
            str(data.get("source", SCHEDULED)),
        )

    @property
    def label(self) -> str:
        """``load_torque 2 -> 4``."""
        return f"{self.name} {_short(self.old)} -> {_short(self.new)}"


def active_at_end(controller: str, changes: Sequence[AppliedChange]) -> str:
    """The law active after ``changes`` (in the order they took effect) in a run that started
    with ``controller``."""
    for change in reversed(changes):
        if change.node == SIMULATOR_NODE and change.name == ACTIVE_CONTROLLER:
            return str(change.new)
    return controller


def _short(value: Scalar) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def coerce(value: Scalar) -> Scalar:
    """A whole number given for a floating-point parameter, as a float (``5000`` -> 5000.0)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def writable_specs(parameter_class: type) -> dict[str, ParameterSpec]:
    """Specs of the fields of ``parameter_class`` that may change while the graph runs."""
    return {s.name: s for s in specs_of(parameter_class) if not s.read_only}


@dataclass
class LoopParameters:
    """The parameter values in force in one closed loop, changed one :class:`ParameterChange` at
    a time with the same validation as at start-up.

    Used by the offline runner to apply a schedule, and to check a schedule before a graph run
    starts (every change of ``servo-sil run --set-at`` is tried in order on a copy).
    """

    plant: PlantParameters
    settings: SimulationSettings
    active: str
    laws: dict[str, Any] = field(default_factory=dict)

    @property
    def nodes(self) -> list[str]:
        """Nodes of the loop: the simulator and one per law."""
        return [SIMULATOR_NODE, *(controller_node_name(name) for name in self.laws)]

    def copy(self) -> LoopParameters:
        """An independent copy (parameter sets are immutable)."""
        return dataclasses.replace(self, laws=dict(self.laws))

    def current(self, node: str, name: str) -> Scalar:
        """The value in force of ``node``'s parameter ``name``."""
        owner, _ = self._owner(node, name)
        if owner is None:
            return self.active
        value: Scalar = getattr(owner, name)
        return value

    def _owner(self, node: str, name: str) -> tuple[Any, ParameterSpec | None]:
        """The parameter set holding ``node:name`` (None for active_controller) and its spec;
        a :class:`ParameterError` for an unknown node, an unknown name or a read-only one."""
        if node == SIMULATOR_NODE:
            if name == ACTIVE_CONTROLLER:
                return None, None
            groups: list[Any] = [self.plant, self.settings]
        elif (law := controller_of_node(node)) in self.laws:
            groups = [self.laws[law]]
        else:
            raise ParameterError(f"unknown node {node!r}; this run has {', '.join(self.nodes)}")
        for group in groups:
            specs = {s.name: s for s in specs_of(type(group))}
            if name in specs:
                if specs[name].read_only:
                    raise ParameterError(
                        f"{node}:{name} is read-only: {specs[name].read_only_reason}"
                    )
                return group, specs[name]
        settable = [n for group in groups for n in writable_specs(type(group))]
        if node == SIMULATOR_NODE:
            settable.append(ACTIVE_CONTROLLER)
        raise ParameterError(
            f"{node} has no parameter {name!r} that can change while it runs;"
            f" settable: {', '.join(settable)}"
        )

    def apply(self, change: ParameterChange, step: int, t: float, source: str) -> AppliedChange:
        """Put ``change`` in force (validated as at start-up) and say what changed."""
        owner, spec = self._owner(change.node, change.name)
        if owner is None:
            if change.value not in self.laws:
                raise ParameterError(
                    f"{ACTIVE_CONTROLLER} must be one of {', '.join(self.laws)},"
                    f" got {change.value!r}"
                )
            old: Scalar = self.active
            self.active = str(change.value)
            return AppliedChange(step, t, change.node, change.name, old, self.active, source)
        assert spec is not None
        value = coerce(change.value)
        problem = spec.problem(value)
        if problem is not None:
            raise ParameterError(f"{change.node}: {problem}")
        updated = replaced(owner, {change.name: value}, change.node)
        old = getattr(owner, change.name)
        if owner is self.plant:
            self.plant = updated
        elif owner is self.settings:
            self.settings = updated
        else:
            self.laws[str(controller_of_node(change.node))] = updated
        return AppliedChange(
            step, t, change.node, change.name, old, getattr(updated, change.name), source
        )


def check_schedule(
    schedule: Schedule, loop: LoopParameters, steps: int, control_period: float
) -> list[AppliedChange]:
    """Try every change in order on a copy of ``loop``; what each would do, or a
    :class:`ParameterError` naming the first change that cannot be applied (a node or name that
    does not exist, a read-only parameter, a wrong type, a value out of range, a time outside
    ``[0, steps Ts)``)."""
    trial = loop.copy()
    applied = []
    end = steps * control_period
    for change in schedule:
        where = f"--set-at {change.text}"
        step = change.step(control_period)
        if change.time < 0.0 or step >= steps:
            raise ParameterError(
                f"{where}: T = {change.time:g} s is outside the run (0 <= T <"
                f" {end:g} s, the last step is at {(steps - 1) * control_period:g} s)"
            )
        try:
            applied.append(trial.apply(change, step, step * control_period, SCHEDULED))
        except ParameterError as error:
            raise ParameterError(f"{where}: {error}") from None
    return applied


def schedule_from_specs(pairs: Sequence[Sequence[str]]) -> Schedule:
    """The schedule of repeated ``--set-at T NODE:NAME=VALUE`` options."""
    return Schedule(tuple(parse_change(time_text, assignment) for time_text, assignment in pairs))
