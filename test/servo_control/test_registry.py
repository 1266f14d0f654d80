"""The controller registry (servo_control.registry): every law, its files, facts and factory."""

from __future__ import annotations

import pytest

from servo_control.base import Controller
from servo_control.registry import (
    ACCELERATION_GAIN,
    CONTROLLERS,
    TORQUE_GAIN,
    controller_kind,
    controller_parameter_values,
    make_controller,
)
from servo_sim.parameters import ParameterError, load_parameters


def test_every_law_is_complete() -> None:
    assert set(CONTROLLERS) == {"smc", "asmc", "dsmc"}
    colours = [kind.color for kind in CONTROLLERS.values()]
    assert len(set(colours)) == len(colours)
    for name, kind in CONTROLLERS.items():
        assert kind.name == name and kind.title
        assert kind.gain_unit in (ACCELERATION_GAIN, TORQUE_GAIN)
        controller: Controller = make_controller(name, 1e-3)
        assert callable(controller.compute)


def test_gain_units() -> None:
    """The SMC-like laws publish K as an acceleration (u = J0 (.. - K sgn s)); the ASMC a torque."""
    assert CONTROLLERS["asmc"].gain_unit == TORQUE_GAIN
    assert CONTROLLERS["smc"].gain_unit == CONTROLLERS["dsmc"].gain_unit == ACCELERATION_GAIN


def test_unknown_law_lists_the_known_ones() -> None:
    with pytest.raises(ParameterError, match="smc, asmc, dsmc"):
        controller_kind("pid")


def test_parameter_values_from_the_files_and_overrides() -> None:
    values = controller_parameter_values("asmc")
    assert values["nominal_inertia"] == load_parameters("plant_nominal")["inertia"]
    assert values["surface_slope"] == load_parameters("sliding_surface")["surface_slope"]
    assert controller_parameter_values("asmc", {"gain_rate": 1.0})["gain_rate"] == 1.0
    with pytest.raises(ParameterError):
        make_controller("asmc", 1e-3, {"gain_rate": -1.0})
