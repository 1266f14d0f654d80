"""Robustness sweep (``servo_sim/sweep.py``) and its command (``servo-sil sweep``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from servo_control.registry import make_controller
from servo_sil.cli import main
from servo_sim.metrics import compute_metrics, run_metrics
from servo_sim.parameters import PlantParameters, load_plant, load_simulation
from servo_sim.plant import advance
from servo_sim.reference import reference
from servo_sim.simulation import initial_state, sample_time, saturate, simulate
from servo_sim.sweep import (
    SWEEP_METRICS,
    batch_metrics,
    draw_plants,
    load_sweep_settings,
    parameter_box,
    plant_at,
    run_sweep,
    simulate_batch,
    summarize,
)

FIELDS = [f.name for f in dataclasses.fields(PlantParameters)]


def test_box_is_nominal_plus_minus_spread_and_the_draw_stays_inside() -> None:
    nominal = load_plant("nominal")
    spread = load_sweep_settings().spread
    box = parameter_box(nominal, spread)
    assert list(box) == FIELDS
    plants = draw_plants(nominal, 4000, spread, 11)
    for name in FIELDS:
        value = getattr(nominal, name)
        low, high = box[name]
        assert_allclose((low, high), (value * (1 - spread), value * (1 + spread)))
        drawn = getattr(plants, name)
        assert drawn.shape == (4000,)
        assert drawn.min() >= low and drawn.max() <= high
        # Uniform over the whole box: the extremes come within 1 % of its width of each bound.
        assert drawn.min() - low < 0.01 * (high - low) and high - drawn.max() < 0.01 * (high - low)


def test_draw_is_reproducible_for_a_seed() -> None:
    nominal = load_plant("nominal")
    first, again, other = (draw_plants(nominal, 50, 0.25, seed) for seed in (5, 5, 6))
    for name in FIELDS:
        assert_array_equal(getattr(first, name), getattr(again, name))
        assert not np.array_equal(getattr(first, name), getattr(other, name))


@pytest.mark.parametrize("controller", ["smc", "asmc", "dsmc"])
def test_vectorised_run_equals_scalar_simulate_runs(controller: str) -> None:
    settings = load_simulation()
    plants = draw_plants(load_plant("nominal"), 3, 0.25, 2)
    batch = simulate_batch(make_controller(controller, settings.control_period), plants, settings,
                           duration=0.4)  # fmt: skip
    metrics = batch_metrics(batch)
    for i in range(3):
        log = simulate(
            make_controller(controller, settings.control_period), plant_at(plants, i), settings, 0.4
        )
        assert_allclose(batch.t, log["t"])
        assert_allclose(batch.torque[:, i], log["u"], rtol=1e-9, atol=1e-9)
        assert_allclose(batch.e1[:, i], log["e1"], rtol=1e-9, atol=1e-15)
        assert_allclose(batch.sliding[:, i], log["s"], rtol=1e-9, atol=1e-12)
        assert_allclose(batch.gain[:, i], log["K"], rtol=1e-9)
        scalar = run_metrics(log)
        for name in SWEEP_METRICS:
            if scalar[name] is None:
                assert metrics[i][name] is None
            else:
                assert_allclose(metrics[i][name], scalar[name], rtol=1e-7, atol=1e-12)


def test_every_tick_late_is_a_one_period_delay_of_the_commands() -> None:
    settings = load_simulation()
    plant = load_plant("perturbed")
    plants = PlantParameters(**{name: np.array([getattr(plant, name)]) for name in FIELDS})
    batch = simulate_batch(make_controller("smc", settings.control_period), plants, settings,
                           duration=0.05, late_fraction=1.0)  # fmt: skip
    # The same loop by hand: the plant always applies the previous command (0 before the first).
    law = make_controller("smc", settings.control_period)
    state, previous, applied = initial_state(settings), 0.0, []
    for k in range(len(batch.t)):
        t = sample_time(k, settings.control_period)
        command, _ = saturate(law.compute(state, reference(t)).torque, settings.max_torque)
        applied.append(previous)
        state = advance(t, state, previous, settings.substep, settings.substeps_per_sample, plant)
        previous = command
    assert_allclose(batch.torque[:, 0], applied, rtol=1e-12, atol=1e-12)


def test_summary_percentiles_and_undefined_counts() -> None:
    values = np.arange(1.0, 102.0)  # 1 .. 101
    template = compute_metrics(
        np.arange(3) * 1e-3, np.zeros(3), np.zeros(3), np.ones(3), np.ones(3), 1e-3
    )
    metrics = [dict(template, rms_torque=v, settling_time=None if v > 91 else v) for v in values]
    summary = summarize(metrics)
    assert_allclose(
        [summary["rms_torque"][k] for k in ("p50", "p95", "max", "min")], [51, 96, 101, 1]
    )
    assert summary["rms_torque"]["undefined"] == 0
    assert summary["settling_time"]["undefined"] == 10
    assert_allclose(summary["settling_time"]["max"], 91.0)


def test_run_sweep_reports_every_controller_and_is_json_ready() -> None:
    result = run_sweep(["dsmc", "smc"], samples=4, seed=3, duration=0.2)
    assert list(result.runs) == ["dsmc", "smc"]
    data = json.loads(json.dumps(result.to_json()))
    assert data["samples"] == 4 and data["seed"] == 3
    assert set(data["controllers"]) == {"dsmc", "smc"}
    for run in data["controllers"].values():
        assert len(run["per_plant"]["max_abs_position_error"]) == 4
        assert run["summary"]["rms_torque"]["max"] == max(run["per_plant"]["rms_torque"])
    again = run_sweep(["dsmc"], samples=4, seed=3, duration=0.2)
    assert again.runs["dsmc"].metrics == result.runs["dsmc"].metrics


def test_sweep_command_writes_table_json_and_plot(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    status = main(
        ["sweep", "--controller", "dsmc", "--controller", "asmc", "--samples", "3",
         "--duration", "0.2", "--seed", "1", "--out", str(out)]
    )  # fmt: skip
    assert status == 0
    printed = capsys.readouterr().out
    assert "dsmc p95" in printed and "asmc max" in printed
    assert (out / "sweep.md").read_text().startswith("# Robustness sweep")
    assert json.loads((out / "sweep.json").read_text())["samples"] == 3
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
