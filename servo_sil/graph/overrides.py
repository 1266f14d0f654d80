"""``--set NAME=VALUE``: parameter overrides checked against what the nodes declare, before a run.

A name no node of the graph declares is an error that lists the nearest known names; a value of
the wrong type is an error naming the parameter and the type it wants; a value outside the range
of a core parameter or a graph setting is refused with its spec's message. What passes is
exactly what the nodes apply (``run_settings`` records it), so a run never records one value and
uses another.

The catalogue is built from the same sources the nodes declare their parameters from: the core's
dataclass specs (every double, with its range) and the graph settings' specs
(``servo_sil/ros/graph_settings.py``: integers and doubles, with their ranges). Parameters the
launcher sets from its own options are refused with the option to use instead
(``test/servo_sil/graph/test_overrides.py`` checks the catalogue against live nodes).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from servo_sil.errors import SilError
from servo_sil.ros.graph_settings import graph_specs
from servo_sim.parameters import ParameterSpec, PlantParameters, SimulationSettings, specs_of
from servo_sim.schedule import parse_value

#: Node parameters set by ``servo-sil run`` itself -> what to use instead of ``--set``.
LAUNCHER_MANAGED: dict[str, str] = {
    "clock_mode": "--clock",
    "active_controller": "--controller (or `servo-sil param set` at runtime)",
    "controllers": "--standby",
    "switch_at": "--switch-at",
    "switch_to": "--to",
    "publish_rate": "--control-period",
    "expected_graph": "nothing: servo-sil run derives it from the graph it starts",
    "stats_file": "nothing: it is runs/<name>/simulator_stats.json",
    "trace_file": "nothing: it is runs/<name>/trace.npz",
    "ready_file": "nothing: it is runs/<name>/simulator.ready",
    "use_sim_time": "nothing: servo-sil run sets it per node",
    "schedule": "--set-at T NODE:NAME=VALUE",
}

TYPE_WORDS = {
    float: "a number (double)",
    int: "a whole number (integer)",
    bool: "true or false",
    str: "a string",
}


@dataclass(frozen=True)
class Settable:
    """One parameter ``--set`` may override: its type and, for core parameters, its spec."""

    name: str
    kind: type
    spec: ParameterSpec | None = None


def settable_parameters() -> dict[str, Settable]:
    """Every parameter of the graph's nodes that ``--set`` may override, by name."""
    from servo_control.registry import CONTROLLERS

    classes = [
        PlantParameters,
        SimulationSettings,
        *(k.parameter_class for k in CONTROLLERS.values()),
    ]
    found: dict[str, Settable] = {}
    for cls in classes:
        for spec in specs_of(cls):
            found[spec.name] = Settable(spec.name, float, spec)
    for spec in graph_specs().values():
        found.setdefault(spec.name, Settable(spec.name, spec.kind, spec))
    return found


def nearest_names(name: str, known: Iterable[str], count: int = 4) -> list[str]:
    """Known names closest to ``name`` (edit similarity, then shared words)."""
    known = sorted(known)
    close = difflib.get_close_matches(name, known, n=count, cutoff=0.5)
    if close:
        return close
    words = set(name.lower().split("_"))
    return [k for k in known if words & set(k.split("_"))][:count]


def checked_value(entry: Settable, value: Any, text: str) -> Any:
    """``value`` as the parameter's type, or SilError naming the parameter and the type."""
    wanted = TYPE_WORDS.get(entry.kind, entry.kind.__name__)
    problem = f"--set {entry.name}={text}: {entry.name} wants {wanted}, got {text!r}"
    if entry.kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SilError(problem)
        value = float(value)
    elif entry.kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SilError(problem)
    elif entry.kind is bool:
        if not isinstance(value, bool):
            raise SilError(problem)
    elif entry.kind is str:
        value = text
    if entry.spec is not None and (reason := entry.spec.problem(value)) is not None:
        raise SilError(f"--set {entry.name}={text}: {reason}")
    return value


def check_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Overrides given as values (``GraphRun(overrides=...)``), checked as ``--set`` checks text."""
    return _checked((name, value, str(value)) for name, value in overrides.items())


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``PARAM=VALUE`` items, checked: known name, right type, inside the core's range."""
    parsed = []
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise SilError(f"--set {item!r}: expected PARAM=VALUE, e.g. --set inertia=0.25")
        parsed.append((name, parse_value(text), text))
    return _checked(parsed)


def _checked(items: Iterable[tuple[str, Any, str]]) -> dict[str, Any]:
    known = settable_parameters()
    values: dict[str, Any] = {}
    for name, value, text in items:
        if name in LAUNCHER_MANAGED:
            raise SilError(
                f"--set {name}: set by servo-sil run itself; use {LAUNCHER_MANAGED[name]}"
            )
        entry = known.get(name)
        if entry is None:
            near = nearest_names(name, known)
            hint = f"nearest: {', '.join(near)}" if near else f"known: {', '.join(sorted(known))}"
            raise SilError(f"--set {name}: no node of the graph has a parameter {name!r}; {hint}")
        values[name] = checked_value(entry, value, text)
    return values


def applied(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``defaults`` with the overrides of the names they have (what a node applies)."""
    return {name: overrides.get(name, value) for name, value in defaults.items()}
