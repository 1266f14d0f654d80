"""The controllers the project knows, their parameter files and how to build them."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from servo_control.adaptive import AdaptiveSlidingModeController, AsmcParameters
from servo_control.base import Controller
from servo_control.discrete import DiscreteSlidingModeController, DsmcParameters
from servo_control.sliding_mode import SlidingModeController, SmcParameters
from servo_sim.parameters import (
    ParameterError,
    build,
    load_parameters,
)

#: Units of the switching gain ``K`` a law publishes: an acceleration (the law applies
#: ``J0 K sgn(s)``) or a torque.
ACCELERATION_GAIN = "rad/s^2"
TORQUE_GAIN = "N m"


@dataclass(frozen=True)
class ControllerKind:
    """One controller law: parameter class, the config files that fill it, and its factory.

    ``gain_unit`` is the unit of its published switching gain ``K`` (:data:`ACCELERATION_GAIN`
    or :data:`TORQUE_GAIN`); ``color`` its line colour in every figure.
    """

    name: str
    title: str
    parameter_class: type
    parameter_files: tuple[str, ...]
    factory: Callable[[Any, float], Controller[Any]]
    gain_unit: str
    color: str
    uses_nominal_inertia: bool = False


#: Every law: name, title, unit of its gain, colour; parameter class and factory.
_LAWS: tuple[tuple[str, str, str, str, type, Callable[[Any, float], Controller[Any]]], ...] = (
    ("smc", "classical SMC", ACCELERATION_GAIN, "tab:red",
     SmcParameters, SlidingModeController),
    ("asmc", "adaptive SMC", TORQUE_GAIN, "tab:blue",
     AsmcParameters, AdaptiveSlidingModeController),
    ("dsmc", "discrete-time SMC", ACCELERATION_GAIN, "tab:green",
     DsmcParameters, DiscreteSlidingModeController),
)  # fmt: skip

#: The registered laws by name; each reads config/sliding_surface.yaml and its own file, and the
#: nominal inertia J0 of Table 1.
CONTROLLERS: dict[str, ControllerKind] = {
    name: ControllerKind(
        name,
        title,
        parameter_class,
        ("sliding_surface", name),
        factory,
        gain_unit=gain_unit,
        color=color,
        uses_nominal_inertia=True,
    )
    for name, title, gain_unit, color, parameter_class, factory in _LAWS
}


def controller_kind(name: str) -> ControllerKind:
    """The registered controller ``name``; a :class:`ParameterError` lists the known ones."""
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


def controller_parameter_values(
    name: str, overrides: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Parameter values of controller ``name`` from ``config/`` (J0 from Table 1 where needed)."""
    kind = controller_kind(name)
    values = load_parameters(*kind.parameter_files)
    if kind.uses_nominal_inertia:
        values["nominal_inertia"] = load_parameters("plant_nominal")["inertia"]
    values.update(overrides or {})
    return values


def make_controller(
    name: str, control_period: float, overrides: Mapping[str, Any] | None = None
) -> Controller[Any]:
    """Build controller ``name`` from its config files, validated, for sample period Ts.

    The law works on floats or elementwise on arrays: the caller's type says which
    (``Controller[float]``, ``Controller[Samples]``)."""
    kind = controller_kind(name)
    values = controller_parameter_values(name, overrides)
    params: Any = build(
        kind.parameter_class, values, f"{name} parameters ({', '.join(kind.parameter_files)})"
    )
    return kind.factory(params, control_period)


def make_controllers(
    names: Sequence[str], control_period: float, overrides: Mapping[str, Any] | None = None
) -> list[Controller[Any]]:
    """One controller per name (duplicates dropped, order kept), as :func:`make_controller`."""
    return [make_controller(name, control_period, overrides) for name in dict.fromkeys(names)]
