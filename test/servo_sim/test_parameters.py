"""Loading the ROS 2 parameter files of ``config/`` and the messages of bad values."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from servo_sim.parameters import (
    CONFIG_DIR_ENV,
    ParameterError,
    PlantParameters,
    build,
    config_dir,
    field_defaults,
    load_parameter_file,
    load_plant,
    load_simulation,
    specs_of,
)

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"


def ros_parameters(name: str) -> dict:
    document = yaml.safe_load((REPO_CONFIG / f"{name}.yaml").read_text())
    return document["/**"]["ros__parameters"]


@pytest.fixture
def config_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A writable copy of config/ that the loaders use for this test."""
    folder = tmp_path / "config"
    shutil.copytree(REPO_CONFIG, folder)
    monkeypatch.setenv(CONFIG_DIR_ENV, str(folder))
    return folder


def set_parameter(folder: Path, name: str, parameter: str, text: str) -> None:
    path = folder / f"{name}.yaml"
    lines = path.read_text().splitlines()
    replaced = [
        f"    {parameter}: {text}" if line.strip().startswith(f"{parameter}:") else line
        for line in lines
    ]
    assert replaced != lines
    path.write_text("\n".join(replaced) + "\n")


def test_every_config_file_is_a_ros2_parameter_file() -> None:
    files = sorted(REPO_CONFIG.glob("*.yaml"))
    assert files
    for path in files:
        document = yaml.safe_load(path.read_text())
        assert list(document) == ["/**"], path
        assert isinstance(document["/**"]["ros__parameters"], dict), path


@pytest.mark.parametrize("case", ["nominal", "perturbed"])
def test_plant_loads_the_file_values(case: str) -> None:
    params = load_plant(case)
    file_values = ros_parameters(f"plant_{case}")
    names = {s.name for s in specs_of(PlantParameters)}
    assert set(file_values) <= names  # and a field the file leaves out has a default:
    assert names - set(file_values) <= set(field_defaults(PlantParameters))
    for name, value in file_values.items():
        assert getattr(params, name) == value


def test_table_2_is_table_1_raised_by_15_percent_with_the_larger_load() -> None:
    """Sec. 5.2: every parameter x 1.15; the load torque is given separately (2.5 N m)."""
    nominal, perturbed = load_plant("nominal"), load_plant("perturbed")
    scaled = (
        "inertia",
        "stiction_torque",
        "coulomb_torque",
        "stribeck_velocity",
        "viscous_friction",
    )
    for name in scaled:
        np.testing.assert_allclose(getattr(perturbed, name), 1.15 * getattr(nominal, name))
    assert perturbed.load_torque > nominal.load_torque


def test_initial_condition_is_pi_over_3600() -> None:
    settings = load_simulation()
    np.testing.assert_allclose(settings.initial_position_error, math.pi / 3600.0, rtol=1e-15)
    assert settings.initial_velocity_error == 0.0


def test_simulation_overrides_and_substeps() -> None:
    settings = load_simulation({"control_period": 1e-3, "substep": 1e-4})
    assert settings.substeps_per_sample == 10
    assert settings.duration == ros_parameters("simulation")["duration"]


def test_config_dir_follows_the_environment(config_copy: Path) -> None:
    assert config_dir() == config_copy


def test_negative_inertia_names_parameter_and_file(config_copy: Path) -> None:
    set_parameter(config_copy, "plant_nominal", "inertia", "-0.2")
    with pytest.raises(ParameterError, match=r"plant_nominal.*inertia must be > 0"):
        load_plant("nominal")


def test_nan_names_parameter_and_file(config_copy: Path) -> None:
    set_parameter(config_copy, "plant_perturbed", "coulomb_torque", ".nan")
    with pytest.raises(ParameterError, match=r"plant_perturbed.*coulomb_torque must be finite"):
        load_plant("perturbed")


def test_text_value_names_parameter(config_copy: Path) -> None:
    set_parameter(config_copy, "plant_nominal", "viscous_friction", "fast")
    with pytest.raises(ParameterError, match=r"viscous_friction must be a number"):
        load_plant("nominal")


def test_missing_parameter_is_named(config_copy: Path) -> None:
    path = config_copy / "plant_nominal.yaml"
    path.write_text("\n".join(x for x in path.read_text().splitlines() if "load_torque" not in x))
    with pytest.raises(ParameterError, match=r"plant_nominal: missing parameter\(s\) load_torque"):
        load_plant("nominal")


def test_missing_file_names_the_path(config_copy: Path) -> None:
    (config_copy / "simulation.yaml").unlink()
    with pytest.raises(ParameterError, match=r"simulation\.yaml not found"):
        load_simulation()


def test_file_without_ros_parameters_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "plain.yaml"
    path.write_text("inertia: 0.2\n")
    with pytest.raises(ParameterError, match=r"plain\.yaml"):
        load_parameter_file(path)


def test_invalid_yaml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("/**:\n  ros__parameters: [unclosed\n")
    with pytest.raises(ParameterError, match=r"broken\.yaml is not valid YAML"):
        load_parameter_file(path)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"control_period": 1e-3, "substep": 3e-4}, r"control_period / substep must be an integer"),
        ({"control_period": 1e-3, "substep": 2e-3}, r"substep .* must not exceed control_period"),
        # A whole number of sub-steps, but so many that a run would never end.
        ({"control_period": 1e-3, "substep": 1e-300}, r"control_period / substep must be at most"),
        (
            {"control_period": 1e-3, "substep": 1e-8},
            r"control_period / substep must be at most 10000, got .* = 100000",
        ),
    ],
)
def test_non_integer_substeps_are_rejected(overrides: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=rf"config/simulation: {message}"):
        load_simulation(overrides)


def test_non_integer_ratio_in_the_file_names_the_file(config_copy: Path) -> None:
    set_parameter(config_copy, "simulation", "substep", "0.0003")
    with pytest.raises(ParameterError, match=r"simulation.*must be an integer"):
        load_simulation()


def test_unknown_case_lists_the_known_ones() -> None:
    with pytest.raises(ParameterError, match=r"nominal, perturbed"):
        load_plant("heavy")


def test_build_rejects_booleans_and_reports_every_problem() -> None:
    values = dict(ros_parameters("plant_nominal"), inertia=True, stribeck_velocity=0.0)
    with pytest.raises(ParameterError) as raised:
        build(PlantParameters, values, "test source")
    message = str(raised.value)
    assert message.startswith("test source: ")
    assert "inertia must be a number" in message
    assert "stribeck_velocity must be > 0" in message


def test_what_may_change_while_running() -> None:
    """Every gain and every plant parameter is settable; what is fixed says why."""
    from servo_control.registry import CONTROLLERS
    from servo_sim.parameters import PlantParameters, SimulationSettings, replaced, specs_of

    classes = [
        PlantParameters,
        SimulationSettings,
        *(k.parameter_class for k in CONTROLLERS.values()),
    ]
    fixed = {s.name for cls in classes for s in specs_of(cls) if s.read_only}
    assert fixed == {
        "control_period",
        "substep",
        "paper_step",
        "duration",
        "initial_position_error",
        "initial_velocity_error",
        "initial_gain",
    }
    for cls in classes:
        for s in specs_of(cls):
            assert not s.read_only or len(s.read_only_reason) > 20, s
    plant = load_plant("nominal")
    assert replaced(plant, {"load_torque": 4.0}).load_torque == 4.0
    with pytest.raises(ParameterError, match="unknown parameter"):
        replaced(plant, {"gain_rate": 1.0})
    with pytest.raises(ParameterError, match="stribeck_velocity must be > 0"):
        replaced(plant, {"stribeck_velocity": 0.0})


def test_descriptors_say_when_a_value_takes_effect_or_why_it_cannot_change() -> None:
    from servo_sil.ros.node_support import descriptor_for
    from servo_sim.parameters import SimulationSettings, specs_of

    by_name = {s.name: s for s in specs_of(SimulationSettings)}
    period = descriptor_for(by_name["control_period"])
    assert period.read_only and "read-only: the sample grid" in period.additional_constraints
    assert "read-only" in period.description
    timeout = descriptor_for(by_name["command_timeout"])
    assert not timeout.read_only
    assert "takes effect from the next sample" in timeout.additional_constraints


def test_an_integer_spec_wants_a_whole_number_and_build_keeps_the_int() -> None:
    from dataclasses import dataclass, field

    from servo_sim.parameters import spec

    @dataclass(frozen=True)
    class Counts:
        depth: int = field(metadata=spec("queue depth", "messages", minimum=1, integer=True))
        rate: float = field(metadata=spec("rate", "Hz", positive=True))

    (depth, rate) = specs_of(Counts)
    assert depth.integer and depth.kind is int and rate.kind is float
    assert depth.problem(3) is None
    assert depth.problem(3.0) == "depth must be a whole number (messages), got 3.0"
    assert depth.problem(True) == "depth must be a whole number (messages), got True"
    assert depth.problem(0) == "depth must be >= 1 messages, got 0"
    assert rate.problem(2) is None  # a double takes an integer value
    built = build(Counts, {"depth": 4, "rate": 2})
    assert built == Counts(4, 2.0) and type(built.depth) is int and type(built.rate) is float
    with pytest.raises(ParameterError, match=r"depth must be a whole number"):
        build(Counts, {"depth": 4.5, "rate": 2})
