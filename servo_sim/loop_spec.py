"""The closed loop a run starts with, resolved once: plant, settings, laws and schedule.

:func:`resolve_loop` reads the case's plant, the simulation settings and each law's parameters
from ``config/``, puts a ``--params-file``'s gains and the values given by name (``--set``,
``--duration``, ...) over them, checks the schedule against the result and notes every value
that differs from the case as configured. The result, :class:`LoopSpec`, is immutable; the
offline runner, the sweep, the tuner and the graph's nodes all start from one, and a run records
it (``spec.json``, the bag), so a tool that wants to know what a run used reads it there instead
of ``config/``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from servo_control.base import Controller
from servo_control.registry import controller_kind, controller_parameter_values
from servo_sim.parameters import (
    CASES,
    ParameterError,
    PlantParameters,
    SimulationSettings,
    build,
    load_plant,
    load_simulation,
    specs_of,
)
from servo_sim.schedule import (
    AppliedChange,
    LoopParameters,
    ParameterChange,
    Scalar,
    Schedule,
    check_schedule,
)
from servo_sim.simulation import sample_count

#: The group of the simulation settings in :class:`Difference` and the JSON form.
SIMULATION = "simulation"
#: The group of the plant.
PLANT = "plant"


def _short(value: Scalar) -> str:
    return (
        f"{value:g}"
        if isinstance(value, (int, float)) and not isinstance(value, bool)
        else str(value)
    )


@dataclass(frozen=True)
class Difference:
    """A value of the run that is not the one its case has in ``config/``."""

    group: str  # PLANT, SIMULATION or a law's name
    name: str
    case_value: Scalar
    value: Scalar
    unit: str

    @property
    def label(self) -> str:
        """``inertia 0.2 -> 0.25 kg m^2``; a law's with the law: ``gain_rate 9300 -> 5000 N m/rad
        (asmc)``."""
        text = f"{self.name} {_short(self.case_value)} -> {_short(self.value)} {self.unit}".rstrip()
        return text if self.group in (PLANT, SIMULATION) else f"{text} ({self.group})"

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Difference:
        return cls(
            str(data["group"]),
            str(data["name"]),
            data["case_value"],
            data["value"],
            str(data.get("unit", "")),
        )


@dataclass(frozen=True)
class LoopSpec:
    """The parameter values a closed loop starts with and the changes scheduled for it.

    ``controllers`` lists every law that runs, the active one first; ``laws`` holds each one's
    parameter set (its registry class, :mod:`servo_control.registry`).
    """

    case: str
    controllers: tuple[str, ...]
    plant: PlantParameters
    settings: SimulationSettings
    laws: Mapping[str, Any]
    schedule: Schedule = field(default_factory=Schedule)
    differences: tuple[Difference, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "laws", MappingProxyType(dict(self.laws)))

    @property
    def active(self) -> str:
        """The law whose commands are applied from t = 0."""
        return self.controllers[0]

    @property
    def steps(self) -> int:
        """Control samples of the run."""
        return sample_count(self.settings.duration, self.settings.control_period)

    def loop_parameters(self) -> LoopParameters:
        """A fresh, mutable copy of the values in force (what a schedule changes as it runs)."""
        return LoopParameters(self.plant, self.settings, self.active, dict(self.laws))

    def controller(self, name: str) -> Controller[Any]:
        """Law ``name`` built from its parameter set for the run's sample period."""
        return controller_kind(name).factory(self.laws[name], self.settings.control_period)

    def make_controllers(self) -> list[Controller[Any]]:
        """Every law of the run, the active one first."""
        return [self.controller(name) for name in self.controllers]

    def to_json(self) -> dict[str, Any]:
        """Plain data (``spec.json``, the bag): every value, by group and name."""
        return {
            "case": self.case,
            "controllers": list(self.controllers),
            PLANT: dataclasses.asdict(self.plant),
            SIMULATION: dataclasses.asdict(self.settings),
            "laws": {name: dataclasses.asdict(params) for name, params in self.laws.items()},
            "schedule": [change.to_dict() for change in self.schedule],
            "differences": [difference.to_json() for difference in self.differences],
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LoopSpec:
        """Inverse of :meth:`to_json`, every value checked against its spec as at start-up (a
        :class:`ParameterError` names the first that is not admissible)."""
        try:
            controllers = tuple(str(name) for name in data["controllers"])
            laws: dict[str, Any] = {
                name: build(
                    controller_kind(name).parameter_class, data["laws"][name], f"laws.{name}"
                )
                for name in controllers
            }
            spec = cls(
                str(data["case"]),
                controllers,
                build(PlantParameters, data[PLANT], PLANT),
                build(SimulationSettings, data[SIMULATION], SIMULATION),
                laws,
                Schedule(tuple(ParameterChange.from_dict(c) for c in data.get("schedule", []))),
                tuple(Difference.from_json(d) for d in data.get("differences", [])),
            )
        except (KeyError, TypeError) as error:
            raise ParameterError(f"not a loop spec: missing or malformed {error}") from None
        spec.checked_schedule()
        return spec

    def checked_schedule(self) -> list[AppliedChange]:
        """Every scheduled change tried in order on the starting values (what each will do); a
        :class:`ParameterError` names the first one that cannot be applied."""
        period = self.settings.control_period
        return check_schedule(self.schedule, self.loop_parameters(), self.steps, period)


def _owned(parameter_class: type, values: Mapping[str, Scalar]) -> dict[str, Scalar]:
    names = {s.name for s in specs_of(parameter_class)}
    return {name: value for name, value in values.items() if name in names}


def _differences(group: str, baseline: Any, resolved: Any) -> list[Difference]:
    return [
        Difference(group, s.name, getattr(baseline, s.name), getattr(resolved, s.name), s.unit)
        for s in specs_of(type(resolved))
        if getattr(baseline, s.name) != getattr(resolved, s.name)
    ]


def resolve_loop(
    case: str,
    controllers: Sequence[str],
    values: Mapping[str, Scalar] | None = None,
    gains: Mapping[str, Mapping[str, float]] | None = None,
    schedule: Schedule | None = None,
) -> LoopSpec:
    """The loop of a run, from ``config/``, a parameter file's ``gains`` (per law) and ``values``.

    Parameters
    ----------
    case : str
        The plant's case (``nominal``, ``perturbed``).
    controllers : sequence of str
        The laws that run, the active one first; the targets of scheduled switches join them.
    values : mapping, optional
        Values by parameter name (``--set``, ``--duration``, ...); each reaches every parameter
        set that has the name (``surface_slope`` every law), and names of none are left to the
        caller (graph settings).
    gains : mapping, optional
        Per law, the values of a ``--params-file`` (under ``values``).
    schedule : Schedule, optional
        Changes at simulation times; checked here against the run (a :class:`ParameterError`
        names the first that cannot be applied).

    Raises
    ------
    ParameterError
        An unknown case or law, a value outside its range (naming the parameter, the value and
        the range), a change that cannot be applied.
    """
    values = dict(values or {})
    gains = gains or {}
    schedule = schedule or Schedule()
    if case not in CASES:
        raise ParameterError(f"unknown case {case!r}; choose one of {', '.join(CASES)}")
    names = tuple(dict.fromkeys([*controllers, *schedule.switch_targets()]))
    if not names:
        raise ParameterError("a loop needs at least one controller")
    baseline_plant, baseline_settings = load_plant(case), load_simulation()
    plant = load_plant(case, _owned(PlantParameters, values))
    settings = load_simulation(_owned(SimulationSettings, values))
    differences = [
        *_differences(PLANT, baseline_plant, plant),
        *_differences(SIMULATION, baseline_settings, settings),
    ]
    laws: dict[str, Any] = {}
    for name in names:
        kind = controller_kind(name)
        given = {**gains.get(name, {}), **_owned(kind.parameter_class, values)}
        source = f"{name} parameters ({', '.join(kind.parameter_files)})"
        laws[name] = build(kind.parameter_class, controller_parameter_values(name, given), source)
        baseline: Any = build(kind.parameter_class, controller_parameter_values(name), source)
        differences += _differences(name, baseline, laws[name])
    spec = LoopSpec(case, names, plant, settings, laws, schedule, tuple(differences))
    spec.checked_schedule()
    return spec
