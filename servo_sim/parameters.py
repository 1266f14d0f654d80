"""Parameter sets of the model, loaded from the ROS 2 parameter files in ``config/``.

Each parameter set is a frozen dataclass whose field names are the ROS parameter names and whose
field metadata (:func:`spec`) carries the description, unit and admissible range. The offline runner
and the nodes both build their parameters from these classes, so a value is validated by the same
rule wherever it is used.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from servo_sim import ros_yaml

CONFIG_DIR_ENV = "SERVO_SIL_CONFIG_DIR"
PACKAGE_NAME = "servo_sil"

T = TypeVar("T")


class ParameterError(ValueError):
    """A parameter value or parameter file a user has to fix; the message says what and where."""


@dataclass(frozen=True)
class ParameterSpec:
    """Description and admissible range of one scalar parameter.

    Parameters
    ----------
    name : str
        ROS parameter name.
    description : str
        What the parameter is, for ``ParameterDescriptor.description``.
    unit : str
        SI unit, shown in messages.
    minimum, maximum : float
        Closed bounds, or open where ``exclusive_minimum`` is set.
    exclusive_minimum : bool
        The value must be strictly greater than ``minimum``.
    read_only_reason : str
        Empty when the value may change while the graph runs (from the next sample, the law's
        state kept); otherwise why changing it mid-run would be unsafe or meaningless.
    integer : bool
        The value is a whole number (a ROS ``INTEGER``: counts, sizes), else a double.
    sweep_slot : int or None
        A plant parameter the robustness sweep varies: its place in the order of the seeded draw
        (a new parameter takes the next free slot, so that a seed draws the same values of the
        older ones wherever the new field is declared). None: not varied.
    sweep_scale : float
        The magnitude the sweep's spread applies to when the nominal value is 0 (a nominal 0
        would otherwise give a box of width 0): the box is then ``+-spread * sweep_scale``.
    """

    name: str
    description: str
    unit: str
    minimum: float = -math.inf
    maximum: float = math.inf
    exclusive_minimum: bool = False
    read_only_reason: str = ""
    integer: bool = False
    sweep_slot: int | None = None
    sweep_scale: float = 0.0

    @property
    def read_only(self) -> bool:
        """The value is fixed for the whole run (see ``read_only_reason``)."""
        return bool(self.read_only_reason)

    @property
    def kind(self) -> type:
        """The Python type of the value: ``int`` for an integer spec, else ``float``."""
        return int if self.integer else float

    def problem(self, value: Any) -> str | None:
        """Return why ``value`` is not admissible, or ``None`` when it is."""
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, int):
                return f"{self.name} must be a whole number ({self.unit}), got {value!r}"
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{self.name} must be a number ({self.unit}), got {value!r}"
        number = float(value)
        if not math.isfinite(number):
            return f"{self.name} must be finite, got {number}"
        if self.exclusive_minimum and number <= self.minimum:
            return f"{self.name} must be > {self.minimum:g} {self.unit}, got {number:g}"
        if math.isinf(self.maximum) and number < self.minimum:
            return f"{self.name} must be >= {self.minimum:g} {self.unit}, got {number:g}"
        if number < self.minimum or number > self.maximum:
            return (
                f"{self.name} must lie in [{self.minimum:g}, {self.maximum:g}] {self.unit},"
                f" got {number:g}"
            )
        return None


def spec(
    description: str,
    unit: str,
    *,
    minimum: float = -math.inf,
    maximum: float = math.inf,
    positive: bool = False,
    read_only: str = "",
    integer: bool = False,
    sweep_slot: int | None = None,
    sweep_scale: float = 0.0,
) -> dict[str, Any]:
    """Field metadata describing a parameter; ``positive`` means strictly greater than zero.

    ``read_only`` is empty for a value that may change while the graph runs, else the reason it
    may not (shown in the ROS parameter descriptor and in the refusal). ``integer``: a whole
    number (the field is an ``int``), else a double. ``sweep_slot`` and ``sweep_scale``: how the
    robustness sweep varies a plant parameter (:class:`ParameterSpec`).
    """
    return {
        "parameter": {
            "description": description,
            "unit": unit,
            "minimum": 0.0 if positive else minimum,
            "maximum": maximum,
            "exclusive_minimum": positive,
            "read_only_reason": read_only,
            "integer": integer,
            "sweep_slot": sweep_slot,
            "sweep_scale": sweep_scale,
        }
    }


def specs_of(parameter_class: type) -> tuple[ParameterSpec, ...]:
    """The :class:`ParameterSpec` of every field of a parameter dataclass."""
    return tuple(
        ParameterSpec(name=f.name, **f.metadata["parameter"])
        for f in dataclasses.fields(parameter_class)
        if "parameter" in f.metadata
    )


def field_defaults(parameter_class: type) -> dict[str, Any]:
    """The defaults the dataclass gives its fields (a parameter that config/ need not list)."""
    return {
        f.name: f.default
        for f in dataclasses.fields(parameter_class)
        if f.default is not dataclasses.MISSING
    }


def build(parameter_class: type[T], values: Mapping[str, Any], source: str = "parameters") -> T:
    """Validate ``values`` against the specs of ``parameter_class`` and build an instance; a
    field the values leave out takes the dataclass's default, if it has one.

    Raises
    ------
    ParameterError
        A value is missing, unknown to the class, or outside its range; the message names the
        parameter and ``source``.
    """
    specs = {s.name: s for s in specs_of(parameter_class)}
    values = {**field_defaults(parameter_class), **values}
    missing = sorted(set(specs) - set(values))
    if missing:
        raise ParameterError(f"{source}: missing parameter(s) {', '.join(missing)}")
    problems = [p for name, s in specs.items() if (p := s.problem(values[name])) is not None]
    if problems:
        raise ParameterError(f"{source}: " + "; ".join(problems))
    instance = parameter_class(**{name: s.kind(values[name]) for name, s in specs.items()})
    check = getattr(instance, "consistency_problem", None)
    if check is not None and (reason := check()) is not None:
        raise ParameterError(f"{source}: {reason}")
    return instance


def replaced(params: T, changes: Mapping[str, Any], source: str = "parameters") -> T:
    """``params`` with ``changes`` applied, validated by :func:`build` as at start-up.

    Raises
    ------
    ParameterError
        A name is not a field of the set, or the new set breaks a range or a consistency rule.
    """
    instance: Any = params  # a parameter set: a dataclass
    fields = {f.name for f in dataclasses.fields(instance)}
    unknown = sorted(set(changes) - fields)
    if unknown:
        raise ParameterError(f"{source}: unknown parameter(s) {', '.join(unknown)}")
    return build(type(params), {**dataclasses.asdict(instance), **changes}, source)


def whole_number_problem(instance: Any, names: tuple[str, ...]) -> str | None:
    """Why one of the fields ``names`` of ``instance`` is not a whole number (counts, seeds)."""
    for name in names:
        value = getattr(instance, name)
        if value != round(value):
            return f"{name} must be a whole number, got {value:g}"
    return None


def config_dir() -> Path:
    """Folder of the parameter files.

    In order: ``$SERVO_SIL_CONFIG_DIR``; the source tree (editable installs, ``./sil``); the
    ``share/servo_sil/config`` of the prefix this module is installed in (colcon, pip); the same
    under each ``$AMENT_PREFIX_PATH`` entry.
    """
    override = os.environ.get(CONFIG_DIR_ENV)
    if override:
        return Path(override)
    here = Path(__file__).resolve()
    candidates = [here.parents[1] / "config"]
    # <prefix>/lib/pythonX.Y/site-packages/servo_sim/parameters.py -> <prefix>
    if len(here.parents) > 4:
        candidates.append(here.parents[4] / "share" / PACKAGE_NAME / "config")
    candidates.append(Path(sys.prefix) / "share" / PACKAGE_NAME / "config")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        candidates.append(Path(prefix) / "share" / PACKAGE_NAME / "config")
    for candidate in candidates:
        if (candidate / "simulation.yaml").is_file():
            return candidate
    return candidates[0]


def parameter_file(name: str) -> Path:
    """Path of ``config/<name>`` (``name`` with or without ``.yaml``)."""
    file_name = name if name.endswith(".yaml") else f"{name}.yaml"
    return config_dir() / file_name


def read_yaml_document(path: Path, where: str = "") -> Any:
    """The YAML document of parameter file ``path``; a :class:`ParameterError` if it is missing
    (``where``: a hint appended to that message) or is not YAML."""
    if not path.is_file():
        raise ParameterError(f"parameter file {path} not found{where}")
    try:
        return ros_yaml.load(path.read_text())
    except (ros_yaml.YAMLError, UnicodeDecodeError) as error:
        raise ParameterError(f"{path} is not valid YAML: {ros_yaml.one_line(error)}") from None


def load_parameter_file(path: str | Path) -> dict[str, Any]:
    """Read the ``/**: ros__parameters:`` mapping of a ROS 2 parameter file.

    Raises
    ------
    ParameterError
        The file is missing or is not a ROS 2 parameter file.
    """
    path = Path(path)
    document = read_yaml_document(path, f" (config folder: {config_dir()})")
    if not isinstance(document, dict) or len(document) != 1:
        raise ParameterError(f"{path}: expected one node section such as '/**: ros__parameters:'")
    (section,) = document.values()
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ParameterError(f"{path}: the node section has no 'ros__parameters' mapping")
    return dict(section["ros__parameters"])


def load_parameters(*names: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Merge several parameter files of ``config/`` (later ones win), then ``overrides``."""
    merged: dict[str, Any] = {}
    for name in names:
        merged.update(load_parameter_file(parameter_file(name)))
    merged.update(overrides or {})
    return merged


@dataclass(frozen=True)
class PlantParameters:
    """Servo actuator with friction, Eqs. (1)-(2); Tables 1 and 2.

    A field is everything a plant parameter needs (docs/architecture.md, "Adding a plant
    parameter"): its spec (description, unit, range, whether it may change while the graph runs)
    and how the robustness sweep varies it (``sweep_slot``, the next free one; ``sweep_scale``
    when its nominal value is 0). A new field goes last with a default, so that the parameter
    files of ``config/`` need not list it.
    """

    inertia: float = field(
        metadata=spec("J, moment of inertia", "kg m^2", positive=True, sweep_slot=0)
    )
    stiction_torque: float = field(
        metadata=spec("Fs, stiction friction torque", "N m", minimum=0.0, sweep_slot=1)
    )
    coulomb_torque: float = field(
        metadata=spec("Fc, Coulomb friction torque", "N m", minimum=0.0, sweep_slot=2)
    )
    stribeck_velocity: float = field(
        metadata=spec("x_s', Stribeck velocity", "rad/s", positive=True, sweep_slot=3)
    )
    viscous_friction: float = field(
        metadata=spec("sigma, viscous friction coefficient", "N m s/rad", minimum=0.0, sweep_slot=4)
    )
    load_torque: float = field(metadata=spec("T_L, load torque", "N m", sweep_slot=5))


@dataclass(frozen=True)
class SimulationSettings:
    """Sampling, integration, initial condition and actuator limits (``config/simulation.yaml``)."""

    control_period: float = field(
        metadata=spec(
            "Ts, controller sample period",
            "s",
            positive=True,
            maximum=1.0,
            read_only="the sample grid of every node (stamps, reference, lockstep) and the laws'"
            " discretisation (filter pole, estimator) are built for it at start-up",
        )
    )
    substep: float = field(
        metadata=spec(
            "h, fixed RK4 step of the plant (Ts/h integer)",
            "s",
            positive=True,
            read_only="the integrator's fixed step, a whole fraction of Ts, is set at start-up",
        )
    )
    paper_step: float = field(
        metadata=spec(
            "fine step of the paper comparison",
            "s",
            positive=True,
            maximum=1.0,
            read_only="used only by the offline paper comparison",
        )
    )
    duration: float = field(
        metadata=spec(
            "simulated duration",
            "s",
            positive=True,
            maximum=1e6,  # 1e9 steps at 1 ms: the step count stays a whole number
            read_only="the run's length (steps, trace size, schedule) is fixed at start-up",
        )
    )
    initial_position_error: float = field(
        metadata=spec("e1(0)", "rad", read_only="an initial condition, used only at t = 0")
    )
    initial_velocity_error: float = field(
        metadata=spec("e2(0)", "rad/s", read_only="an initial condition, used only at t = 0")
    )
    max_torque: float = field(
        metadata=spec("actuator torque limit; larger commands are clamped", "N m", positive=True)
    )
    command_timeout: float = field(
        metadata=spec("no fresh command for this long means zero torque", "s", positive=True)
    )

    def consistency_problem(self) -> str | None:
        """Why the settings contradict each other, or ``None``."""
        return substep_problem(self.control_period, self.substep)

    @property
    def substeps_per_sample(self) -> int:
        """Number of RK4 steps of the plant in one control period."""
        return round(self.control_period / self.substep)


#: Most RK4 sub-steps per control period: 100 times the paper's finest integration (h = 1e-5 s
#: at Ts = 1 ms is 100); beyond it one step takes seconds and a run never ends.
MAX_SUBSTEPS = 10_000


def substep_problem(control_period: float, substep: float) -> str | None:
    """Why ``substep`` does not divide ``control_period`` into whole steps (at most
    :data:`MAX_SUBSTEPS`), or ``None``."""
    if substep > control_period:
        return f"substep ({substep:g} s) must not exceed control_period ({control_period:g} s)"
    ratio = control_period / substep
    if ratio > MAX_SUBSTEPS:
        return (
            f"control_period / substep must be at most {MAX_SUBSTEPS}, got {control_period:g} /"
            f" {substep:g} = {ratio:.6g}"
        )
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        return (
            f"control_period / substep must be an integer, got {control_period:g} / {substep:g}"
            f" = {ratio:.6g}"
        )
    return None


CASES: dict[str, str] = {"nominal": "plant_nominal", "perturbed": "plant_perturbed"}


def load_plant(case: str, overrides: Mapping[str, Any] | None = None) -> PlantParameters:
    """Plant parameters of a named case: ``nominal`` (Table 1) or ``perturbed`` (Table 2)."""
    if case not in CASES:
        raise ParameterError(f"unknown case {case!r}; choose one of {', '.join(CASES)}")
    return build(
        PlantParameters, load_parameters(CASES[case], overrides=overrides), f"config/{CASES[case]}"
    )


def load_simulation(overrides: Mapping[str, Any] | None = None) -> SimulationSettings:
    """Simulation settings from ``config/simulation.yaml`` with optional overrides."""
    return build(
        SimulationSettings, load_parameters("simulation", overrides=overrides), "config/simulation"
    )
