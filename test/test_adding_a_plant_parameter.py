"""Adding a plant parameter is one field of ``PlantParameters`` (docs/architecture.md, "Adding a
plant parameter"): its spec (default, unit, range) and how the sweep varies it. This test adds
one, ``disturbance_torque`` with a nominal 0, to an extended copy of the class that it puts in
place of the real one in every loaded module of the project, then checks each stop: the
parameter files, ``--set`` in ``run`` and ``simulate``, each node's part of the run's spec, the
bag's spec, the plots, the sweep and the tuner. Nothing else was edited.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

import servo_sim.parameters as parameters
from servo_sim.parameters import PlantParameters, field_defaults, spec

NAME = "disturbance_torque"
PACKAGES = ("servo_sim", "servo_control", "servo_sil")


def extended_plant() -> type:
    """``PlantParameters`` plus one field, declared as a newcomer would: last, with a default,
    its unit and range, the next sweep slot and a scale for its nominal 0."""
    slot = 1 + max(int(s.sweep_slot or 0) for s in parameters.specs_of(PlantParameters))
    metadata = spec(
        "T_d, constant disturbance torque",
        "N m",
        minimum=-50.0,
        maximum=50.0,
        sweep_slot=slot,
        sweep_scale=2.0,
    )
    return dataclasses.make_dataclass(
        "PlantParameters",
        [(NAME, float, dataclasses.field(default=0.0, metadata=metadata))],
        bases=(PlantParameters,),
        frozen=True,
    )


@pytest.fixture
def plant_class(monkeypatch: pytest.MonkeyPatch) -> Iterator[type]:
    """The extended class, in place of ``PlantParameters`` wherever a project module holds it."""
    import servo_sim.sweep
    import servo_sim.tuning  # noqa: F401 - loaded, so that it is patched too

    extended = extended_plant()
    for module in list(sys.modules.values()):
        ours = getattr(module, "__name__", "").split(".")[0] in PACKAGES
        if ours and getattr(module, "PlantParameters", None) is PlantParameters:
            monkeypatch.setattr(module, "PlantParameters", extended)
    yield extended


def test_the_parameter_files_need_not_list_it(plant_class: type) -> None:
    for case in ("nominal", "perturbed"):
        plant = parameters.load_plant(case)
        assert isinstance(plant, plant_class) and getattr(plant, NAME) == 0.0
    assert field_defaults(plant_class) == {NAME: 0.0}


def test_set_takes_it_and_checks_its_range(plant_class: type) -> None:
    from servo_sil.errors import SilError
    from servo_sil.graph.overrides import parse_overrides

    assert parse_overrides([f"{NAME}=1.5"]) == {NAME: 1.5}
    with pytest.raises(SilError, match=rf"{NAME} must lie in \[-50, 50\] N m, got 60"):
        parse_overrides([f"{NAME}=60"])


def test_simulate_takes_it(plant_class: type, capsys: pytest.CaptureFixture[str]) -> None:
    from servo_sil.cli import main

    assert main(["simulate", "--duration", "0.1", "--set", f"{NAME}=1.5"]) == 0
    assert f"differs from config/: {NAME} 0 -> 1.5 N m" in capsys.readouterr().out


def test_run_gives_it_to_the_simulator_and_records_it(plant_class: type, tmp_path: Path) -> None:
    from servo_sil.analysis.plot_data import FigureContext, PlotRun, difference_lines
    from servo_sil.analysis.runs import LoadedRun
    from servo_sil.graph.prepare import run_settings, write_launch_parameters
    from servo_sil.graph.spec import GraphRun, resolve, spec_from_json

    run = GraphRun(overrides={NAME: 1.5}, runs_root=tmp_path, bags_root=tmp_path, name="new")
    spec = resolve(run)
    settings = run_settings(spec, 7)
    path = write_launch_parameters(spec, settings, tmp_path / "launch_params.yaml")
    sections = yaml.safe_load(path.read_text())
    assert sections["/servo_simulator"]["ros__parameters"][NAME] == 1.5  # the node's part
    assert NAME not in sections["/asmc_controller"]["ros__parameters"]  # and no one else's
    recorded = json.loads(json.dumps(settings))  # the bag's custom data holds this
    assert recorded["spec"]["loop"]["plant"][NAME] == 1.5
    again = spec_from_json(recorded["spec"], name="again", runs_root=tmp_path, bags_root=tmp_path)
    assert getattr(again.loop.plant, NAME) == 1.5
    loaded = LoadedRun(
        log=None,  # type: ignore[arg-type]  # the differences need no samples
        label="ASMC nominal",
        controller="asmc",
        controllers=("asmc",),
        case="nominal",
        source=tmp_path,
        kind="bag",
        active=np.array([]),
        metadata=recorded,
    )
    assert [d.label for d in loaded.differences] == [f"{NAME} 0 -> 1.5 N m"]
    ctx = FigureContext((PlotRun(loaded, "ASMC", "tab:blue", "-"),), 0.03, 10.0, 0.5, 2.5e-4, 1.0)
    assert difference_lines(ctx) == [f"ASMC: {NAME} 0 -> 1.5 N m"]  # the figure's title line


def test_the_sweep_varies_it_and_old_seeds_draw_the_same_plants(plant_class: type) -> None:
    from servo_sim import sweep

    nominal = parameters.load_plant("nominal")
    plants = sweep.draw_plants(nominal, 500, 0.25, 6)
    values = np.asarray(getattr(plants, NAME))
    assert -0.5 <= values.min() < -0.4 and 0.4 < values.max() <= 0.5  # +-25 % of its scale 2
    assert isinstance(plants, plant_class)
    for field in dataclasses.fields(PlantParameters):
        before = old_draw(nominal, field.name)
        np.testing.assert_array_equal(getattr(plants, field.name), before, err_msg=field.name)
    result = sweep.run_sweep(["dsmc"], samples=3, seed=1, duration=0.1)
    assert NAME in result.box and NAME in result.to_json()["plants"]


def old_draw(nominal: object, name: str) -> np.ndarray:
    """The draw of the six original fields, as it was before the new one existed."""
    rng = np.random.default_rng(6)
    for field in dataclasses.fields(PlantParameters):
        value = float(getattr(nominal, field.name))
        low, high = sorted((value * 0.75, value * 1.25))
        drawn = rng.uniform(low, high, 500)
        if field.name == name:
            return drawn
    raise KeyError(name)


def test_the_tuner_draws_it(plant_class: type) -> None:
    from servo_sim.tuning import tune

    small = {"samples": 4, "check_samples": 4, "iterations": 1, "population": 2}
    result = tune("dsmc", overrides=small, duration=0.1)
    assert set(result.after) == set(result.before) and result.before


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_the_simulator_node_declares_it_and_takes_the_run_value(
    plant_class: type, tmp_path: Path
) -> None:
    import rclpy

    from servo_sil.graph.prepare import run_settings, write_launch_parameters
    from servo_sil.graph.spec import GraphRun, resolve
    from servo_sim.nodes.simulator import ServoSimulatorNode

    spec = resolve(GraphRun(overrides={NAME: 1.5}, runs_root=tmp_path, bags_root=tmp_path))
    path = write_launch_parameters(spec, run_settings(spec, 7), tmp_path / "launch_params.yaml")
    rclpy.init(args=["--ros-args", "--params-file", str(path)])
    try:
        node = ServoSimulatorNode()
        try:
            assert getattr(node.plant, NAME) == 1.5
            assert node.get_parameter(NAME).value == 1.5
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
