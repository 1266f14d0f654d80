"""Robust tuning (``servo_sim/tuning.py``): box, scores, vectorised candidates, reproducibility."""

from __future__ import annotations

import hashlib
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from servo_control.registry import CONTROLLERS, controller_kind, make_controller
from servo_sim.parameters import (
    CONFIG_DIR_ENV,
    ParameterError,
    build,
    config_dir,
    load_plant,
    load_simulation,
)
from servo_sim.sweep import SWEEP_METRICS, draw_plants, sweep_figures
from servo_sim.tuning import (
    INFEASIBLE,
    Evaluator,
    Limits,
    load_tune_settings,
    scores,
    search_box,
    tune,
)

SMALL = {"samples": 6, "check_samples": 5, "iterations": 2, "population": 3}


def config_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted(config_dir().iterdir()):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_law_has_a_box_its_specification_accepts(controller: str) -> None:
    ranges = search_box(controller)
    assert ranges
    kind = controller_kind(controller)
    for r in ranges:
        assert r.low < r.high
        assert r.log == (r.low > 0 and r.high / r.low >= 10)
        assert_allclose(r.from_unit(np.array(r.bounds)), [r.low, r.high])
    base = make_controller(controller, 1e-3).params
    for corner in ("low", "high"):
        values = {f: getattr(base, f) for f in base.__dataclass_fields__}
        values |= {r.name: getattr(r, corner) for r in ranges}
        if controller == "dsmc":
            values["reaching_factor"] = min(values["reaching_factor"], 0.9)
        build(kind.parameter_class, values)


def test_box_problems_are_parameter_errors(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(ParameterError, match="not in the search box"):
        search_box("dsmc", ["nominal_inertia"])
    bad = tmp_path / "config"
    shutil.copytree(config_dir(), bad)
    text = (
        (bad / "tune.yaml")
        .read_text()
        .replace("switching_gain: [50.0, 3000.0]", "switching_gain: [-1.0, 3000.0]")
    )
    (bad / "tune.yaml").write_text(text)
    monkeypatch.setenv(CONFIG_DIR_ENV, str(bad))
    with pytest.raises(ParameterError, match="switching_gain must be > 0"):
        search_box("dsmc")


def test_feasible_candidates_always_score_below_infeasible_ones() -> None:
    limits = Limits(rms_torque=25.0, torque_variation=2000.0, max_torque=200.0)
    plants = 4
    # Three candidates: fine; accurate but one plant over the rms limit; one plant clamped.
    error = np.array([[2e-4, 1e-4, 1e-4, 1e-4], [1e-5] * 4, [1e-5] * 4]).ravel()
    rms = np.array([[20.0] * 4, [20.0, 20.0, 30.0, 20.0], [20.0] * 4]).ravel()
    peak = np.array([[50.0] * 4, [50.0] * 4, [50.0, 200.0, 50.0, 50.0]]).ravel()
    figures = {
        "max_abs_position_error": error,
        "rms_torque": rms,
        "torque_variation": np.full(3 * plants, 1000.0),
        "max_abs_torque": peak,
        "diverged": np.zeros(3 * plants, dtype=bool),
    }
    score, value = scores(figures, 3, "max", limits)
    assert_allclose(score[0], math.log10(2e-4))
    assert_allclose(score[1], INFEASIBLE + 30.0 / 25.0 - 1.0)
    assert_allclose(score[2], INFEASIBLE + 0.25)
    assert_allclose(value, [2e-4, 1e-5, 1e-5])
    p50, _ = scores(figures, 3, "p50", limits)
    assert_allclose(p50[0], math.log10(1e-4))
    figures["diverged"][5] = True
    figures["max_abs_position_error"][5] = np.nan
    score, value = scores(figures, 3, "max", limits)
    assert score[1] > INFEASIBLE and math.isinf(value[1])


def test_a_generation_in_one_array_equals_each_candidate_run_alone() -> None:
    simulation = load_simulation()
    plants = draw_plants(load_plant("nominal"), 3, 0.25, 2)
    base = make_controller("dsmc", simulation.control_period).params
    ranges = search_box("dsmc")
    limits = Limits(25.0, 2000.0, simulation.max_torque)
    evaluator = Evaluator("dsmc", ranges, base, plants, simulation, "max", limits, 0.6, chunk=4)
    gains = {
        "surface_slope": np.array([10.0, 150.0]),
        "switching_gain": np.array([300.0, 900.0]),
        "reaching_factor": np.array([0.0, 0.3]),
        "estimator_gain": np.array([1.0, 0.8]),
    }
    together = evaluator.figures(gains)
    for c in range(2):
        values = {k: float(v[c]) for k, v in gains.items()}
        alone = sweep_figures(
            lambda a, b, values=values: make_controller("dsmc", simulation.control_period, values),
            plants,
            simulation,
            0.6,
        )
        for name in SWEEP_METRICS:
            assert_array_equal(together[name][3 * c : 3 * c + 3], alone[name], err_msg=name)
    coordinates = np.array([[r.to_unit(float(gains[r.name][c])) for c in range(2)] for r in ranges])
    assert_allclose(evaluator(coordinates), scores(together, 2, "max", limits)[0])


def test_candidates_outside_the_specification_are_refused() -> None:
    simulation = load_simulation()
    base = make_controller("dsmc", simulation.control_period).params
    evaluator = Evaluator(
        "dsmc",
        search_box("dsmc"),
        base,
        draw_plants(load_plant("nominal"), 2, 0.25, 1),
        simulation,
        "max",
        Limits(25.0, 2000.0, 200.0),
        0.1,
    )
    with pytest.raises(ParameterError, match="reaching_factor"):
        evaluator.figures({"reaching_factor": np.array([1.0])})


def test_tuning_is_seeded_improves_on_the_start_and_never_touches_config() -> None:
    before = config_digest()
    first = tune("dsmc", overrides=SMALL, duration=0.7)
    again = tune("dsmc", overrides=SMALL, duration=0.7)
    other = tune("dsmc", overrides=SMALL | {"optimiser_seed": 5}, duration=0.7)
    assert config_digest() == before
    assert first.after == again.after
    assert first.after != other.after
    for r in first.ranges:
        assert r.low <= first.after[r.name] <= r.high
    start = first.figures["before"]["tuning"]
    end = first.figures["after"]["tuning"]
    assert end["max_abs_position_error"]["max"] <= start["max_abs_position_error"]["max"]
    assert first.figures["after"]["fresh"]["plants"] == 5
    assert [h["generation"] for h in first.history] == [1, 2]
    assert first.evaluations == 3 * 4 * 3  # initial population, then 2 generations of 3 x 4 gains
    data = first.to_json()
    assert set(data["search_box"]) == {r.name for r in first.ranges}
    assert data["constraints"]["rms_torque_max"] == load_tune_settings().rms_torque_limit


def test_unknown_objective_is_refused() -> None:
    with pytest.raises(ParameterError, match="objective"):
        tune("dsmc", objective="mean", overrides=SMALL, duration=0.1)


def test_search_stops_after_patience_generations_without_improvement() -> None:
    result = tune(
        "dsmc", overrides=SMALL | {"iterations": 50, "patience": 2, "tolerance": 5.0}, duration=0.6
    )
    assert [h["generation"] for h in result.history] == [1, 2, 3]
    assert result.stalled and "no improvement over the last 2" in result.message
