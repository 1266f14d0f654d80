"""Discrete-time SMC (``servo_control/discrete.py``) and the ASMC's sample-aware band option."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from servo_control.adaptive import AdaptiveSlidingModeController
from servo_control.discrete import DiscreteSlidingModeController, DsmcParameters, project_unit
from servo_control.registry import CONTROLLERS, controller_parameter_values, make_controller
from servo_sim.metrics import load_claims, run_metrics
from servo_sim.parameters import ParameterError, build, load_parameters, load_plant, load_simulation
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample
from servo_sim.simulation import simulate

PERIOD = 1e-3

#: Issue 6: torque variation at least this many times below the classical SMC's at the same rate.
TORQUE_VARIATION_FACTOR = 100.0


def dsmc(overrides: dict[str, float] | None = None) -> DiscreteSlidingModeController:
    return make_controller("dsmc", PERIOD, overrides)  # type: ignore[return-value]


def double_integrator_run(
    law: DiscreteSlidingModeController,
    disturbance: float,
    acceleration: float,
    steps: int,
    inertia: float | None = None,
    applied_offset: float = 0.0,
    report_applied: bool = False,
) -> tuple[list[float], list[float], list[float]]:
    """Errors of ``J x'' = u + J d`` against a constant-acceleration reference, exact ZOH steps.

    ``applied_offset`` is added to each command before it acts (a torque the law does not know of
    unless ``report_applied``). Returns s[k], z[k] = s + lambda Ts e2 and the estimate per sample.
    """
    p = law.params
    inertia = p.nominal_inertia if inertia is None else inertia
    ts = law.control_period
    e1, e2 = 1e-3, -2e-3
    x_ref, v_ref = 0.0, 0.0
    sliding, free, estimates = [], [], []
    for _ in range(steps):
        out = law.compute(
            ServoState(x_ref + e1, v_ref + e2), ReferenceSample(x_ref, v_ref, acceleration)
        )
        sliding.append(e2 + p.surface_slope * e1)
        free.append(sliding[-1] + p.surface_slope * ts * e2)
        estimates.append(law.disturbance)
        torque = out.torque + applied_offset
        if report_applied:
            law.observe_applied_torque(torque)
        error_acceleration = torque / inertia + disturbance - acceleration
        e1 += ts * e2 + 0.5 * ts * ts * error_acceleration
        e2 += ts * error_acceleration
        x_ref += ts * v_ref + 0.5 * ts * ts * acceleration
        v_ref += ts * acceleration
    return sliding, free, estimates


def test_registry_entry_uses_nominal_inertia_of_table_1() -> None:
    kind = CONTROLLERS["dsmc"]
    assert kind.uses_nominal_inertia
    values = controller_parameter_values("dsmc")
    assert values["nominal_inertia"] == load_parameters("plant_nominal")["inertia"]
    assert dsmc().name == "dsmc"


def test_disturbance_estimate_is_exact_for_a_constant_disturbance() -> None:
    law = dsmc()
    _, _, estimates = double_integrator_run(law, disturbance=-37.0, acceleration=3.0, steps=6)
    assert estimates[0] == 0.0  # nothing measured at the first sample
    assert_allclose(estimates[1:], -37.0, rtol=1e-9)


def test_deadbeat_law_puts_s_on_zero_one_sample_after_the_estimate() -> None:
    law = dsmc()
    assert law.params.reaching_factor == 0.0, "this test is about the deadbeat setting"
    sliding, _, _ = double_integrator_run(law, disturbance=12.0, acceleration=-5.0, steps=8)
    assert abs(sliding[0]) > 1e-4
    assert_allclose(sliding[2:], 0.0, atol=1e-12)


def test_reaching_factor_contracts_the_predicted_sliding_variable() -> None:
    rho = 0.5
    law = dsmc({"reaching_factor": rho})
    sliding, free, _ = double_integrator_run(law, disturbance=4.0, acceleration=1.0, steps=10)
    # From the sample after the first estimate on, s[k+1] = rho z[k] exactly.
    assert_allclose(sliding[3:], rho * np.array(free[2:-1]), rtol=1e-9, atol=1e-15)


def test_estimator_gain_filters_the_measured_disturbance() -> None:
    gain = 0.25
    law = dsmc({"estimator_gain": gain})
    _, _, estimates = double_integrator_run(law, disturbance=8.0, acceleration=0.0, steps=5)
    # d_hat[k] = d_hat[k-1] + L (d - d_hat[k-1]) from d_hat[0] = 0.
    expected = [8.0 * (1.0 - (1.0 - gain) ** k) for k in range(5)]
    assert_allclose(estimates, expected, rtol=1e-9)


def test_unreported_torque_offset_biases_the_estimate_and_a_report_removes_it() -> None:
    offset, inertia = 3.0, load_parameters("plant_nominal")["inertia"]
    _, _, blind = double_integrator_run(dsmc(), 5.0, 0.0, 5, applied_offset=offset)
    _, _, told = double_integrator_run(
        dsmc(), 5.0, 0.0, 5, applied_offset=offset, report_applied=True
    )
    assert_allclose(blind[1:], 5.0 + offset / inertia, rtol=1e-9)
    assert_allclose(told[1:], 5.0, rtol=1e-9)


def test_projection_caps_the_correction_at_the_switching_gain() -> None:
    law = dsmc()
    p = law.params
    ref = ReferenceSample(0.0, 0.0, 2.0)
    out = law.compute(ServoState(0.0, 50.0), ref)  # s far beyond b K: saturated switching
    assert out.eta == 1.0 and out.in_band == 0.0
    assert_allclose(out.torque, p.nominal_inertia * (2.0 - p.switching_gain))
    assert_allclose(out.equivalent_control, p.nominal_inertia * 2.0)
    assert_allclose(project_unit(np.array([-3.0, -0.5, 0.0, 0.7, 9.0])), [-1, -0.5, 0, 0.7, 1])


def test_array_controller_equals_scalar_controllers() -> None:
    rng = np.random.default_rng(3)
    width, steps = 5, 12
    vector = dsmc({"reaching_factor": 0.2, "estimator_gain": 0.7})
    scalars = [dsmc({"reaching_factor": 0.2, "estimator_gain": 0.7}) for _ in range(width)]
    for k in range(steps):
        position, velocity = rng.normal(0, 1e-2, width), rng.normal(0, 2.0, width)
        ref = ReferenceSample(0.01 * k, 0.3, -4.0 + k)
        applied = rng.normal(0.0, 20.0, width)
        out = vector.compute(ServoState(position, velocity), ref)
        vector.observe_applied_torque(applied)
        for i, law in enumerate(scalars):
            single = law.compute(ServoState(float(position[i]), float(velocity[i])), ref)
            law.observe_applied_torque(float(applied[i]))
            for name, value in single._asdict().items():
                assert_allclose(getattr(out, name)[i], value, rtol=1e-12, atol=1e-12)


def test_reset_forgets_the_estimate() -> None:
    law = dsmc()
    double_integrator_run(law, 9.0, 0.0, 4)
    law.reset()
    assert law.disturbance == 0.0 and law.previous is None and law.last_torque == 0.0


def test_reaching_factor_of_one_is_refused() -> None:
    values = controller_parameter_values("dsmc", {"reaching_factor": 1.0})
    with pytest.raises(ParameterError, match="reaching_factor"):
        build(DsmcParameters, values)


@pytest.fixture(scope="module")
def sampled_metrics() -> dict[tuple[str, str], dict]:
    """Metrics of every controller on both parameter sets at the config's Ts and h (1 kHz)."""
    settings = load_simulation()
    return {
        (name, case): run_metrics(
            simulate(make_controller(name, settings.control_period), load_plant(case), settings)
        )
        for name in ("smc", "asmc", "dsmc")
        for case in ("nominal", "perturbed")
    }


@pytest.mark.parametrize("case", ["nominal", "perturbed"])
def test_offline_targets_at_the_graph_rate(sampled_metrics: dict, case: str) -> None:
    """Issue 6 targets, all met by the default law at Ts = h = 1 ms (see the docs for margins)."""
    law = sampled_metrics[("dsmc", case)]
    assert law["max_abs_position_error"] <= load_claims().position_error_bound
    smc_variation = sampled_metrics[("smc", case)]["torque_variation"]
    assert law["torque_variation"] * TORQUE_VARIATION_FACTOR <= smc_variation
    assert law["rms_torque"] < sampled_metrics[("asmc", case)]["rms_torque"]


# -- sample-aware band of the ASMC (option in servo_control/adaptive.py) --------------------------


def asmc(factor: float) -> AdaptiveSlidingModeController:
    return make_controller("asmc", PERIOD, {"sample_aware_band": factor})  # type: ignore[return-value]


def test_sample_aware_band_is_off_in_the_paper_configuration() -> None:
    law = make_controller("asmc", PERIOD)
    eps = law.params.band_width  # type: ignore[attr-defined]
    assert law.params.sample_aware_band == 0.0  # type: ignore[attr-defined]
    assert_allclose(law.band_width_at(np.array([1.0, 1e3, 1e6])), eps)  # type: ignore[attr-defined]


def test_sample_aware_band_widens_to_c_k_ts_over_j0() -> None:
    law = asmc(2.0)
    p = law.params
    gains = np.array([1.0, 10.0, 40.0])
    expected = np.maximum(p.band_width, 2.0 * gains * PERIOD / p.nominal_inertia)
    assert_allclose(law.band_width_at(gains), expected)
    assert_allclose(law.band_width_at(40.0), expected[2])
    assert expected[0] == p.band_width and expected[2] > p.band_width  # both branches are used


def test_sample_aware_band_decides_the_regime() -> None:
    law = asmc(1.0)
    p = law.params
    wide = p.initial_gain * PERIOD / p.nominal_inertia
    assert wide > p.band_width, "the test needs K(0) Ts / J0 above eps"
    s = 0.5 * (p.band_width + wide)  # outside the paper's band, inside the sample-aware one
    out = law.compute(ServoState(0.0, s), ReferenceSample(0.0, 0.0, 0.0))
    assert out.in_band == 1.0
    paper = asmc(0.0)
    assert paper.compute(ServoState(0.0, s), ReferenceSample(0.0, 0.0, 0.0)).in_band == 0.0


def test_a_gap_skips_one_estimate_update_and_keeps_the_estimate() -> None:
    """After skipped samples the difference over several periods must not be used as if one."""
    from servo_control.registry import make_controller
    from servo_sim.plant import ServoState
    from servo_sim.reference import reference

    law = make_controller("dsmc", 1e-3)
    law.compute(ServoState(0.001, 0.0), reference(0.0))
    law.observe_applied_torque(5.0)
    law.compute(ServoState(0.001, 0.02), reference(1e-3))
    estimate = law.disturbance
    assert estimate != 0.0
    law.note_gap(3)
    law.compute(ServoState(0.0012, 0.5), reference(5e-3))
    assert law.disturbance == estimate
    law.observe_applied_torque(1.0)
    law.compute(ServoState(0.0013, 0.51), reference(6e-3))
    assert law.disturbance != estimate
