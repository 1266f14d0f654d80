"""Controller parameter files given with ``--params-file`` (``servo-sil tune`` writes them).

The format is the ROS 2 parameter file of ``config/``, one section per controller node::

    /dsmc_controller:
      ros__parameters:
        surface_slope: 150.0
        switching_gain: 300.0

A section sets parameters of that controller only (so a tuned ``surface_slope`` does not reach the
other laws, which share ``config/sliding_surface.yaml``). Every name must be a parameter of the
law, and the law's parameters with the file applied must pass the same validation as the config
files; anything else is a :class:`~servo_sim.parameters.ParameterError` naming the file.
"""

from __future__ import annotations

import dataclasses
import difflib
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from servo_control.registry import CONTROLLERS, controller_kind, make_controller
from servo_sil import interfaces
from servo_sim.parameters import ParameterError, load_simulation, read_yaml_document

#: Controller name of each controller node name a section may carry.
NODE_CONTROLLERS: dict[str, str] = {
    interfaces.controller_node_name(name): name for name in CONTROLLERS
}


def section_controller(path: Path, section: str) -> str:
    """The controller a section heading (``/dsmc_controller`` or ``dsmc_controller``) names."""
    node = str(section).lstrip("/")
    if node not in NODE_CONTROLLERS:
        known = ", ".join(f"/{n}" for n in NODE_CONTROLLERS)
        raise ParameterError(
            f"{path}: section {section!r} names no controller node; use one of {known}"
            " (a '/**' section would reach every law)"
        )
    return NODE_CONTROLLERS[node]


def check_names(path: Path, controller: str, values: Mapping[str, Any]) -> None:
    """Every name is a parameter of the law; an unknown one lists the nearest known names."""
    known = [f.name for f in dataclasses.fields(controller_kind(controller).parameter_class)]
    for name in values:
        if name not in known:
            near = difflib.get_close_matches(str(name), known, n=3, cutoff=0.5) or known
            raise ParameterError(
                f"{path}: {name!r} is not a parameter of {controller}; did you mean"
                f" {', '.join(near)}?"
            )


def read_params_file(path: str | Path) -> dict[str, dict[str, float]]:
    """Controller -> parameter overrides of a ``--params-file``, validated as the config files are.

    Raises
    ------
    ParameterError
        Missing file, not YAML, not a parameter file, unknown node or name, a value that the
        law's specification refuses.
    """
    path = Path(path)
    document = read_yaml_document(path)
    if not isinstance(document, dict) or not document:
        raise ParameterError(
            f"{path}: expected sections such as '/dsmc_controller: ros__parameters: ...'"
        )
    gains: dict[str, dict[str, float]] = {}
    period = load_simulation().control_period
    for section, body in document.items():
        controller = section_controller(path, section)
        if body is None or body == {}:
            values: Any = {}  # a section that sets nothing: a warning, not an error
        else:
            values = body.get("ros__parameters", "") if isinstance(body, dict) else None
            values = {} if values is None else values
        if not isinstance(values, dict):
            raise ParameterError(f"{path}: section {section!r} has no 'ros__parameters' mapping")
        check_names(path, controller, values)
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{path}: {name} must be a number, got {value!r}")
        values = {name: float(value) for name, value in values.items()}
        try:
            make_controller(controller, period, values)
        except ParameterError as error:
            raise ParameterError(f"{path}: {error}") from None
        gains[controller] = values
    return gains


def params_file_document(gains: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
    """The YAML document of :func:`read_params_file`'s result (floats, one section per law)."""
    return {
        f"/{interfaces.controller_node_name(name)}": {
            "ros__parameters": {k: float(v) for k, v in values.items()}
        }
        for name, values in gains.items()
    }


def write_params_file(
    gains: Mapping[str, Mapping[str, float]], path: str | Path, header: str = ""
) -> Path:
    """Write ``gains`` as a parameter file that ``--params-file`` reads back (comment header)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    comment = "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines())
    path.write_text(comment + yaml.safe_dump(params_file_document(gains), sort_keys=False))
    return path


def idle_sections(
    path: str | Path, gains: Mapping[str, Mapping[str, float]], controllers: Iterable[str]
) -> list[str]:
    """One warning per section of a parameter file that changes nothing in a run of
    ``controllers``: it sets no parameter, or its node is not in the run."""
    running = list(dict.fromkeys(controllers))
    warnings = []
    for controller, values in gains.items():
        node = f"/{interfaces.controller_node_name(controller)}"
        if not values:
            warnings.append(f"{path}: section {node} sets nothing (no ros__parameters in it)")
        elif controller not in running:
            warnings.append(
                f"{path}: section {node} sets {', '.join(values)}, but {node} is not in this run"
                f" ({', '.join(running) or 'no controller'}); the section is ignored"
            )
    return warnings


def warn(line: str) -> None:
    """A warning on stderr (the run goes on)."""
    print(f"warning: {line}", file=sys.stderr, flush=True)


def gains_for(
    params_file: str | Path | None, controllers: Iterable[str] = ()
) -> dict[str, dict[str, float]]:
    """The overrides of an optional ``--params-file`` (empty without one), with a warning for
    each section that changes nothing in a run of ``controllers`` (:func:`idle_sections`)."""
    if params_file is None:
        return {}
    gains = read_params_file(params_file)
    for line in idle_sections(params_file, gains, controllers):
        warn(line)
    return gains
