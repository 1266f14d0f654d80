"""ASMC band state machine, Eqs. (8)-(10), and the discretisation of the eta filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_control.adaptive import AdaptiveSlidingModeController, AsmcParameters
from servo_control.registry import make_controller
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample

PERIOD = 1e-3
AT_REST = ReferenceSample(0.0, 0.0, 0.0)


#: The paper's law: the band is eps itself (no sample-aware widening).
PAPER_BAND = {"sample_aware_band": 0.0}


@pytest.fixture
def asmc() -> AdaptiveSlidingModeController:
    return make_controller("asmc", PERIOD, PAPER_BAND)  # type: ignore[return-value]


def feed(controller: AdaptiveSlidingModeController, s: float):
    """One sample whose sliding variable is exactly ``s`` (e1 = 0, e2 = s)."""
    return controller.compute(ServoState(0.0, s), AT_REST)


class Expected:
    """A plain transcription of Eqs. (8)-(10) as discretised in docs/model.md, to compare with."""

    def __init__(self, p: AsmcParameters, period: float) -> None:
        self.p, self.period = p, period
        self.a = math.exp(-period / p.filter_time_constant)
        self.gain, self.beta, self.eta, self.inside = p.initial_gain, p.initial_gain, 0.0, False

    def step(self, s: float) -> float:
        inside = abs(s) <= self.p.band_width
        if inside and not self.inside:
            self.beta = self.gain
        gain = self.beta * abs(self.eta) + self.p.gain_floor if inside else self.gain
        sign = (s > 0) - (s < 0)
        self.eta = self.a * self.eta + (1.0 - self.a) * sign
        self.gain = gain if inside else gain + self.period * self.p.gain_rate * abs(s)
        self.inside = inside
        return gain


def test_starts_in_the_reaching_regime_with_k0(asmc: AdaptiveSlidingModeController) -> None:
    p = asmc.params
    out = feed(asmc, 2.0 * p.band_width)
    assert out.gain == p.initial_gain
    assert out.in_band == 0.0
    np.testing.assert_allclose(out.torque, -p.initial_gain)


def test_outside_the_band_k_integrates_alpha_abs_s(asmc: AdaptiveSlidingModeController) -> None:
    p = asmc.params
    outside = [0.5, -0.2, 0.04]
    gains = [feed(asmc, s).gain for s in outside]
    expected = p.initial_gain + PERIOD * p.gain_rate * np.cumsum([0.0, 0.5, 0.2])
    np.testing.assert_allclose(gains, expected)


def test_entering_the_band_latches_beta(asmc: AdaptiveSlidingModeController) -> None:
    p = asmc.params
    for s in (0.5, 0.3):
        feed(asmc, s)
    gain_at_entry = p.initial_gain + PERIOD * p.gain_rate * 0.8
    eta_at_entry = asmc.eta
    out = feed(asmc, 0.01)
    np.testing.assert_allclose(asmc.beta, gain_at_entry)
    np.testing.assert_allclose(out.gain, gain_at_entry * abs(eta_at_entry) + p.gain_floor)
    assert out.in_band == 1.0
    np.testing.assert_allclose(out.torque, -out.gain)


def test_beta_stays_latched_inside_the_band(asmc: AdaptiveSlidingModeController) -> None:
    p = asmc.params
    feed(asmc, 0.5)
    feed(asmc, 0.01)
    beta = asmc.beta
    for s in (-0.02, 0.03, -p.band_width, 0.0, 0.005):  # |s| == eps counts as inside
        eta = asmc.eta
        out = feed(asmc, s)
        assert asmc.beta == beta
        assert out.in_band == 1.0
        np.testing.assert_allclose(out.gain, beta * abs(eta) + p.gain_floor)


def test_leaving_the_band_integrates_from_the_exit_value(
    asmc: AdaptiveSlidingModeController,
) -> None:
    p = asmc.params
    for s in (0.5, 0.01, 0.02, -0.01):
        last_inside = feed(asmc, s).gain
    leaving = feed(asmc, 0.4)
    np.testing.assert_allclose(leaving.gain, last_inside)
    assert leaving.in_band == 0.0
    np.testing.assert_allclose(feed(asmc, 0.1).gain, last_inside + PERIOD * p.gain_rate * 0.4)
    # the next entry latches the new gain, not the old beta
    gain_now = last_inside + PERIOD * p.gain_rate * 0.5
    feed(asmc, 0.0)
    np.testing.assert_allclose(asmc.beta, gain_now)


def test_first_sample_inside_is_an_entry_with_beta_k0(asmc: AdaptiveSlidingModeController) -> None:
    """The paper assumes |s(0)| > eps; with |s(0)| <= eps the start is a band entry."""
    p = asmc.params
    out = feed(asmc, p.band_width / 2.0)
    assert asmc.beta == p.initial_gain
    np.testing.assert_allclose(out.gain, p.gain_floor)  # eta(0) = 0


def test_eta_is_the_exact_zoh_step_response(asmc: AdaptiveSlidingModeController) -> None:
    """tau eta' + eta = sign(s) with a held sign: eta(k Ts) = 1 - exp(-k Ts / tau)."""
    tau = asmc.params.filter_time_constant
    etas = [feed(asmc, 0.01).eta for _ in range(6)]
    k = np.arange(6)
    np.testing.assert_allclose(etas, 1.0 - np.exp(-k * PERIOD / tau), rtol=1e-14, atol=1e-16)


def test_eta_decays_at_sign_zero(asmc: AdaptiveSlidingModeController) -> None:
    tau = asmc.params.filter_time_constant
    for _ in range(3):
        feed(asmc, -0.01)
    eta = asmc.eta
    out = feed(asmc, 0.0)
    assert out.torque == 0.0  # sign(0) = 0
    np.testing.assert_allclose(asmc.eta, eta * math.exp(-PERIOD / tau))


def test_forward_euler_would_degenerate_at_ts_equal_tau(
    asmc: AdaptiveSlidingModeController,
) -> None:
    """At Ts = tau forward Euler gives eta <- sign(s) (no filtering); the ZOH keeps a lag."""
    assert asmc.params.filter_time_constant == PERIOD  # the node rate: Ts = tau = 1e-3 s
    feed(asmc, 0.01)
    np.testing.assert_allclose(asmc.eta, 1.0 - math.exp(-1.0))
    assert asmc.eta < 1.0


def test_matches_a_transcription_of_the_law(asmc: AdaptiveSlidingModeController) -> None:
    rng = np.random.default_rng(3)
    sequence = rng.choice([-1.0, 1.0], 400) * rng.uniform(0.0, 3.0 * asmc.params.band_width, 400)
    expected = Expected(asmc.params, PERIOD)
    for s in sequence:
        np.testing.assert_allclose(feed(asmc, float(s)).gain, expected.step(float(s)), rtol=1e-14)


def test_reset_restores_the_initial_state(asmc: AdaptiveSlidingModeController) -> None:
    for s in (0.5, 0.01, 0.2):
        feed(asmc, s)
    asmc.reset()
    p = asmc.params
    assert (asmc.gain, asmc.beta, asmc.eta, asmc.in_band) == (
        p.initial_gain,
        p.initial_gain,
        0.0,
        False,
    )


def test_array_path_agrees_elementwise() -> None:
    """One controller on arrays (a sweep of plants) equals one scalar controller per element."""
    rng = np.random.default_rng(11)
    width, steps = 8, 300
    eps = make_controller("asmc", PERIOD, PAPER_BAND).params.band_width  # type: ignore[attr-defined]
    s = rng.choice([-1.0, 1.0], (steps, width)) * rng.uniform(0.0, 3.0 * eps, (steps, width))
    vector = make_controller("asmc", PERIOD, PAPER_BAND)
    scalars = [make_controller("asmc", PERIOD, PAPER_BAND) for _ in range(width)]
    for k in range(steps):
        out = vector.compute(ServoState(np.zeros(width), s[k]), AT_REST)
        for i, law in enumerate(scalars):
            single = law.compute(ServoState(0.0, float(s[k, i])), AT_REST)
            for name in ("torque", "gain", "eta", "in_band", "equivalent_control"):
                # eta(0) = 0 is a scalar until the first update: broadcast it
                value = np.broadcast_to(getattr(out, name), (width,))[i]
                np.testing.assert_allclose(value, getattr(single, name), rtol=1e-14)
