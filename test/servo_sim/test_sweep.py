"""Robustness sweep (``servo_sim/sweep.py``) and its command (``servo-sil sweep``)."""

from __future__ import annotations

import dataclasses
import itertools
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
    BatchLog,
    batch_metrics,
    draw_plants,
    load_sweep_settings,
    parameter_box,
    plant_at,
    run_sweep,
    simulate_batch,
    summarize,
    sweep_figures,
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
    batch = simulate_batch(
        make_controller(controller, settings.control_period), plants, settings, duration=0.4
    )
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
                assert np.isnan(metrics[name][i])
            else:
                assert_allclose(metrics[name][i], scalar[name], rtol=1e-7, atol=1e-12)


def test_every_tick_late_is_a_one_period_delay_of_the_commands() -> None:
    settings = load_simulation()
    plant = load_plant("perturbed")
    plants = PlantParameters(**{name: np.array([getattr(plant, name)]) for name in FIELDS})
    batch = simulate_batch(
        make_controller("smc", settings.control_period),
        plants,
        settings,
        duration=0.05,
        late_fraction=1.0,
    )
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
    metrics = {name: np.ones(len(values)) for name in SWEEP_METRICS}
    metrics |= {"rms_torque": values, "settling_time": np.where(values > 91, np.nan, values)}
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
    for name in SWEEP_METRICS:
        assert_array_equal(again.runs["dsmc"].metrics[name], result.runs["dsmc"].metrics[name])


def test_sweep_command_writes_table_json_and_plot(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    status = main(
        [
            "sweep",
            "--controller",
            "dsmc",
            "--controller",
            "asmc",
            "--samples",
            "3",
            "--duration",
            "0.2",
            "--seed",
            "1",
            "--out",
            str(out),
        ]
    )
    assert status == 0
    printed = capsys.readouterr().out
    assert "dsmc p95" in printed and "asmc max" in printed
    assert (out / "sweep.md").read_text().startswith("# Robustness sweep")
    assert json.loads((out / "sweep.json").read_text())["samples"] == 3
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_streamed_figures_equal_compute_metrics_on_made_up_traces() -> None:
    rng = np.random.default_rng(4)
    steps, n, period = 900, 5, 1e-3
    t = np.arange(steps) * period
    e1 = rng.normal(0.0, 3e-4, (steps, n)) * np.exp(-t)[:, None]
    s = rng.normal(0.0, 0.05, (steps, n))
    s[-1, 1] = 0.5  # plant 1 leaves the band at the last sample: time_to_band undefined
    s[:, 2] = 0.0  # plant 2 never leaves it: time_to_band = 0
    u, gain = rng.normal(0.0, 30.0, (steps, n)), rng.uniform(1.0, 2.0, (steps, n))
    u[400, 3] = np.inf  # plant 3 diverges
    log = BatchLog(t, e1, s, u, gain, period, 0.0)
    figures = batch_metrics(log)
    for i in range(n):
        if i == 3:
            assert figures["diverged"][i] and all(np.isnan(figures[m][i]) for m in SWEEP_METRICS)
            continue
        expected = compute_metrics(t, e1[:, i], s[:, i], u[:, i], gain[:, i], period)
        assert not figures["diverged"][i]
        for name in SWEEP_METRICS:
            if expected[name] is None:
                assert np.isnan(figures[name][i]), name
            else:
                assert_allclose(figures[name][i], expected[name], rtol=1e-12, err_msg=name)
    assert np.isnan(figures["time_to_band"][1]) and figures["time_to_band"][2] == 0.0


@pytest.mark.parametrize("late_fraction", [0.0, 0.3])
def test_chunked_sweep_equals_the_unchunked_run(late_fraction: float) -> None:
    settings = load_simulation()
    plants = draw_plants(load_plant("nominal"), 7, 0.25, 9)

    def make(_start: int, _stop: int):
        return make_controller("dsmc", settings.control_period)

    whole = sweep_figures(
        make, plants, settings, 0.6, chunk=7, late_fraction=late_fraction, seed=(3, 1)
    )
    chunked = sweep_figures(
        make, plants, settings, 0.6, chunk=3, late_fraction=late_fraction, seed=(3, 1)
    )
    for name in (*SWEEP_METRICS, "diverged"):
        assert_array_equal(chunked[name], whole[name], err_msg=name)
    # And both equal the run that keeps every trace (same lateness draws, per plant).
    log = simulate_batch(
        make(0, 7), plants, settings, 0.6, late_fraction=late_fraction, seed=(3, 1)
    )
    traced = batch_metrics(log)
    for name in SWEEP_METRICS:
        assert_allclose(whole[name], traced[name], rtol=1e-12, err_msg=name)
    if late_fraction:
        undelayed = sweep_figures(make, plants, settings, 0.6, chunk=7)
        assert not np.array_equal(undelayed["torque_variation"], whole["torque_variation"])


def test_sweep_progress_reaches_one_and_grows(capsys) -> None:
    fractions: list[float] = []
    settings = load_simulation()
    plants = draw_plants(load_plant("nominal"), 5, 0.25, 1)
    sweep_figures(
        lambda a, b: make_controller("smc", settings.control_period),
        plants,
        settings,
        0.1,
        chunk=2,
        progress=fractions.append,
    )
    assert fractions[-1] == 1.0 and len(fractions) >= 10
    assert all(b > a for a, b in itertools.pairwise(fractions))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--duration", "0"], "--duration"),
        (["--duration", "-1"], "--duration"),
        (["--samples", "0"], "--samples"),
        (["--samples", "1e3"], "--samples"),
        (["--spread", "2"], "spread"),
        (["--late-fraction", "1.5"], "--late-fraction"),
        (["--samples", "1000000000000"], "memory"),
    ],
)
def test_sweep_refuses_bad_options_without_traceback(
    options: list[str], message: str, capsys
) -> None:
    try:
        status = main(["sweep", "--controller", "dsmc", *options])
    except SystemExit as exit_:  # argparse refuses it
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_every_plant_parameter_says_how_the_sweep_varies_it() -> None:
    """A slot each, 0 to n - 1 (the order of the seeded draw), and a scale where the nominal is
    0 in a case (the box would have no width)."""
    from servo_sim.parameters import PlantParameters, load_plant, specs_of
    from servo_sim.sweep import parameter_box

    slots = sorted(s.sweep_slot for s in specs_of(PlantParameters) if s.sweep_slot is not None)
    assert slots == list(range(len(specs_of(PlantParameters))))
    for case in ("nominal", "perturbed"):
        box = parameter_box(load_plant(case), 0.25)
        assert all(high > low for low, high in box.values()), case
