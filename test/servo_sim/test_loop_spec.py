"""The closed loop of a run, resolved once (:mod:`servo_sim.loop_spec`)."""

from __future__ import annotations

import json

import pytest

from servo_control.registry import controller_parameter_values, make_controller
from servo_sim.loop_spec import LoopSpec, resolve_loop
from servo_sim.parameters import ParameterError, load_plant, load_simulation
from servo_sim.schedule import ParameterChange, Schedule
from servo_sim.simulation import simulate


def test_values_reach_every_set_that_has_the_name() -> None:
    loop = resolve_loop(
        "perturbed",
        ["dsmc", "smc"],
        {
            "inertia": 0.3,
            "surface_slope": 20.0,
            "duration": 0.5,
            "control_period": 2e-3,
            "substep": 1e-3,
        },
        gains={"smc": {"gain_margin": 5.0, "surface_slope": 12.0}},
    )
    assert loop.active == "dsmc" and loop.controllers == ("dsmc", "smc")
    assert loop.plant.inertia == 0.3 and loop.plant == load_plant("perturbed", {"inertia": 0.3})
    assert loop.settings.duration == 0.5 and loop.settings.substeps_per_sample == 2
    assert loop.laws["dsmc"].surface_slope == loop.laws["smc"].surface_slope == 20.0  # --set wins
    assert loop.laws["smc"].gain_margin == 5.0  # the parameter file's
    assert loop.steps == 250


def test_differences_from_the_case_are_noted() -> None:
    loop = resolve_loop("nominal", ["asmc"], {"inertia": 0.25, "gain_rate": 5000.0})
    labels = [d.label for d in loop.differences]
    assert labels == ["inertia 0.2 -> 0.25 kg m^2", "gain_rate 9300 -> 5000 N m/rad (asmc)"]
    assert resolve_loop("perturbed", ["asmc"]).differences == ()


def test_a_scheduled_switch_adds_its_target() -> None:
    switch = ParameterChange(0.1, "servo_simulator", "active_controller", "smc")
    loop = resolve_loop("nominal", ["asmc"], {"duration": 0.2}, schedule=Schedule((switch,)))
    assert loop.controllers == ("asmc", "smc")
    assert [c.new for c in loop.checked_schedule()] == ["smc"]


@pytest.mark.parametrize(
    ("values", "schedule", "message"),
    [
        ({"inertia": -1.0}, (), r"inertia must be > 0 kg m\^2, got -1"),
        ({"gain_rate": 0.0}, (), "gain_rate must be > 0"),
        ({"duration": 0.2}, (ParameterChange(0.5, "servo_simulator", "load_torque", 1.0),),
         "outside the run"),
        ({}, (ParameterChange(0.5, "servo_simulator", "control_period", 1.0),), "read-only"),
    ],
)  # fmt: skip
def test_bad_values_are_refused_naming_the_parameter(
    values: dict, schedule: tuple, message: str
) -> None:
    with pytest.raises(ParameterError, match=message):
        resolve_loop("nominal", ["asmc"], values, schedule=Schedule(schedule))


def test_unknown_case_and_law_are_refused() -> None:
    with pytest.raises(ParameterError, match="unknown case 'other'"):
        resolve_loop("other", ["asmc"])
    with pytest.raises(ParameterError, match="unknown controller 'pid'"):
        resolve_loop("nominal", ["pid"])


def test_the_json_form_round_trips_and_is_checked() -> None:
    switch = ParameterChange(0.1, "servo_simulator", "active_controller", "smc")
    loop = resolve_loop(
        "nominal", ["asmc"], {"inertia": 0.25, "duration": 0.2}, schedule=Schedule((switch,))
    )
    data = json.loads(json.dumps(loop.to_json()))
    assert LoopSpec.from_json(data) == loop
    data["laws"]["asmc"]["gain_rate"] = -1.0
    with pytest.raises(ParameterError, match="gain_rate must be > 0"):
        LoopSpec.from_json(data)
    with pytest.raises(ParameterError, match="not a loop spec"):
        LoopSpec.from_json({"case": "nominal"})


def test_the_laws_are_the_config_laws_and_run_as_the_offline_runner_does() -> None:
    loop = resolve_loop("nominal", ["smc"], {"duration": 0.2})
    assert vars(loop.laws["smc"]) == controller_parameter_values("smc")
    settings = load_simulation({"duration": 0.2})
    offline = simulate(make_controller("smc", 1e-3), load_plant("nominal"), settings)
    again = simulate(loop.controller("smc"), loop.plant, loop.settings)
    assert (offline["u"] == again["u"]).all()
