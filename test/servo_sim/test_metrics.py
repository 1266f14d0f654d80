"""Metric definitions of ``simulate --json`` on small hand-made arrays."""

from __future__ import annotations

import numpy as np
import pytest

from servo_control.registry import ACCELERATION_GAIN, CONTROLLERS, TORQUE_GAIN
from servo_sim.metrics import (
    GAIN_METRICS,
    METRIC_UNITS,
    PaperClaims,
    compute_metrics,
    gain_unit,
    load_band_width,
    load_claims,
    metric_units,
    run_metrics,
    time_after_which,
)
from servo_sim.parameters import load_parameters
from servo_sim.simulation import RunLog

CLAIMS = PaperClaims(
    metrics_start=0.5,
    settling_time=0.5,
    position_error_bound=0.1,
    band_entry_time=0.007,
    effort_reduction_nominal=0.35,
    effort_reduction_perturbed=0.32,
)

T = np.array([0.0, 0.25, 0.5, 0.75])
E1 = np.array([0.3, -0.2, 0.05, -0.08])
S = np.array([2.0, 0.5, -0.4, 0.1])
U = np.array([3.0, -1.0, 1.0, 1.0])
K = np.array([9.0, 8.0, 7.0, 6.0])


@pytest.fixture
def metrics() -> dict:
    return compute_metrics(T, E1, S, U, K, 0.25, band_width=0.45, claims=CLAIMS)


def test_steady_state_window_starts_at_metrics_start(metrics: dict) -> None:
    np.testing.assert_allclose(metrics["max_abs_position_error"], 0.08)
    np.testing.assert_allclose(metrics["max_abs_sliding"], 0.4)
    np.testing.assert_allclose(metrics["fraction_within_band"], 1.0)


def test_band_and_settling_times(metrics: dict) -> None:
    np.testing.assert_allclose(metrics["time_to_band"], 0.5)  # |s| <= 0.45 from sample 2 on
    np.testing.assert_allclose(metrics["settling_time"], 0.5)  # |e1| <= 0.1 from sample 2 on


def test_torque_figures(metrics: dict) -> None:
    np.testing.assert_allclose(metrics["rms_torque"], np.sqrt((9.0 + 1.0 + 1.0 + 1.0) / 4.0))
    np.testing.assert_allclose(metrics["mean_abs_torque"], 1.5)
    np.testing.assert_allclose(metrics["max_abs_torque"], 3.0)
    # |(-1) - 3| + |1 - (-1)| + 0 = 6 over 4 samples x 0.25 s
    np.testing.assert_allclose(metrics["torque_variation"], 6.0)
    np.testing.assert_allclose(metrics["final_gain"], 6.0)
    assert metrics["samples"] == 4
    np.testing.assert_allclose(metrics["duration"], 1.0)


def test_every_metric_has_a_unit(metrics: dict) -> None:
    assert set(metrics) == set(METRIC_UNITS)


def test_the_gain_is_in_the_unit_of_its_law() -> None:
    # The SMC and DSMC publish K as an acceleration (the law applies J0 K sgn s), the ASMC as
    # a torque: final_gain of one law cannot share a unit column with another's.
    assert (gain_unit("smc"), gain_unit("asmc"), gain_unit("dsmc")) == (
        ACCELERATION_GAIN,
        TORQUE_GAIN,
        ACCELERATION_GAIN,
    )
    assert ACCELERATION_GAIN != TORQUE_GAIN
    for name, kind in CONTROLLERS.items():
        units = metric_units(name)
        assert set(units) == set(METRIC_UNITS)
        assert {units[m] for m in GAIN_METRICS} == {kind.gain_unit}
        assert {k: v for k, v in units.items() if k not in GAIN_METRICS} == {
            k: v for k, v in METRIC_UNITS.items() if k not in GAIN_METRICS
        }
    assert gain_unit("pid") == gain_unit(None) == "?"


def test_time_to_band_is_none_when_the_run_ends_outside() -> None:
    s = np.array([0.0, 0.0, 0.0, 0.9])
    result = compute_metrics(T, E1, s, U, K, 0.25, band_width=0.45, claims=CLAIMS)
    assert result["time_to_band"] is None
    np.testing.assert_allclose(result["fraction_within_band"], 0.5)


def test_time_after_which() -> None:
    assert time_after_which(T, np.array([True, True, True, True])) == 0.0
    assert time_after_which(T, np.array([True, False, True, True])) == 0.5
    assert time_after_which(T, np.array([True, True, True, False])) is None
    assert time_after_which(np.array([]), np.array([], dtype=bool)) is None


def test_steady_figures_are_none_without_steady_samples() -> None:
    early = T[:2]
    result = compute_metrics(early, E1[:2], S[:2], U[:2], K[:2], 0.25, 0.45, CLAIMS)
    assert result["max_abs_position_error"] is None
    assert result["max_abs_sliding"] is None
    assert result["fraction_within_band"] is None


def test_claims_and_band_come_from_config() -> None:
    claims = load_claims()
    for name, value in load_parameters("paper_claims").items():
        assert getattr(claims, name) == value
    assert load_band_width() == load_parameters("asmc")["band_width"]


def test_run_metrics_reads_a_run_log() -> None:
    log = RunLog({"t": T, "e1": E1, "s": S, "u": U, "K": K}, 0.25)
    direct = compute_metrics(T, E1, S, U, K, 0.25, band_width=0.45)
    assert run_metrics(log, band_width=0.45) == direct


def test_change_metrics_split_before_and_after_each_change() -> None:
    from servo_sim.metrics import change_metrics

    t = np.arange(0, 2.0, 1e-3)
    e1 = np.full_like(t, 1e-4)
    e1[(t >= 1.0) & (t < 1.2)] = 5e-3  # the first change knocks e1 out of the bound for 0.2 s
    e1[t >= 1.5] = 3e-3  # the second one for good
    first, second = change_metrics(t, e1, [1.5, 1.0])
    assert first["t"] == 1.0 and second["t"] == 1.5
    assert first["max_abs_position_error_before"] == pytest.approx(1e-4)
    assert first["max_abs_position_error_after"] == pytest.approx(5e-3)
    assert first["recovery_time"] == pytest.approx(0.2)
    assert second["max_abs_position_error_before"] == pytest.approx(5e-3)  # from 1.0 s
    assert second["recovery_time"] is None
    (quiet,) = change_metrics(t, np.full_like(t, 1e-4), [0.3])
    assert quiet["recovery_time"] == 0.0 and quiet["max_abs_position_error_before"] is None
