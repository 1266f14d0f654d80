"""Classical SMC (A.10) with gain (A.16): the gain dominates |delta| over the Table A.1 box."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_control.base import ControlOutput
from servo_control.registry import controller_parameter_values, make_controller
from servo_control.sliding_mode import SlidingModeController, SmcParameters, smc_gain
from servo_sim.numerics import sign
from servo_sim.parameters import ParameterError, PlantParameters, build, load_plant
from servo_sim.plant import ServoState, friction_torque
from servo_sim.reference import ReferenceSample

PERIOD = 1e-3
SMC: SlidingModeController = make_controller("smc", PERIOD)  # type: ignore[assignment]
P: SmcParameters = SMC.params


def finite(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


@st.composite
def plants_in_the_box(draw: st.DrawFn) -> PlantParameters:
    """A plant of the Table A.1 box: J in [J_min, J_max], Fs, Fc, sigma <= max, |T_L| <= max."""
    return PlantParameters(
        inertia=draw(finite(P.inertia_min, P.inertia_max)),
        stiction_torque=draw(finite(0.0, P.stiction_torque_max)),
        coulomb_torque=draw(finite(0.0, P.coulomb_torque_max)),
        stribeck_velocity=draw(finite(1e-4, 1.0)),
        viscous_friction=draw(finite(0.0, P.viscous_friction_max)),
        load_torque=draw(finite(-P.load_torque_max, P.load_torque_max)),
    )


def perturbation(plant: PlantParameters, velocity: float, torque: float) -> float:
    """delta(e, u) = (1/J - 1/J0) u - (F + T_L) / J, its definition below Eq. (4)."""
    return (1.0 / plant.inertia - 1.0 / P.nominal_inertia) * torque - (
        friction_torque(velocity, plant) + plant.load_torque
    ) / plant.inertia


#: A plant, a state and a reference sample, and the SMC's output for them.
Sample = tuple[PlantParameters, ServoState[float], ReferenceSample, ControlOutput[float]]


@st.composite
def samples_in_the_box(draw: st.DrawFn) -> Sample:
    """A plant of the box, a state and a reference sample, and the SMC's output for them."""
    plant = draw(plants_in_the_box())
    ref = ReferenceSample(draw(finite(-1.0, 1.0)), draw(finite(-5.0, 5.0)), draw(finite(-100, 100)))
    state = ServoState(ref.position + draw(finite(-0.5, 0.5)), draw(finite(-50.0, 50.0)))
    return plant, state, ref, SMC.compute(state, ref)


def over_the_box(test: Callable[[Sample], None]) -> Callable[[], None]:
    """A property checked on 400 samples of the box."""
    return settings(max_examples=400, deadline=None)(given(samples_in_the_box())(test))


@over_the_box
def test_gain_dominates_the_perturbation_over_the_box(sample: Sample) -> None:
    """(A.12): K(e) > |delta(e, u)| with u the SMC torque, for every plant of the box."""
    plant, state, _, out = sample
    delta = perturbation(plant, state.velocity, out.torque)
    # |delta| <= rho (|x_d'' - lambda e2| + K) + D, so K - |delta| >= (1 - rho) k0 > 0
    margin = (1.0 - P.input_gain_ratio_bound) * P.gain_margin
    assert out.gain - abs(delta) >= margin * (1.0 - 1e-9)


@over_the_box
def test_the_sliding_condition_holds_in_the_plant(sample: Sample) -> None:
    """(A.11) in the plant of Eq. (1): sign(s) s' < 0 wherever s != 0."""
    plant, state, ref, out = sample
    e2 = state.velocity - ref.velocity
    acceleration = (
        out.torque - friction_torque(state.velocity, plant) - plant.load_torque
    ) / plant.inertia
    s_dot = acceleration - ref.acceleration + P.surface_slope * e2
    if out.sliding != 0.0:
        assert sign(out.sliding) * s_dot < 0.0


def test_input_gain_ratio_bound_is_j0_over_jmin_minus_one() -> None:
    """max |dg2/g20| = max |J0/J - 1| over [J_min, J_max]: J_min gives J0/J_min - 1 = 1/3."""
    np.testing.assert_allclose(P.input_gain_ratio_bound, P.nominal_inertia / P.inertia_min - 1.0)
    np.testing.assert_allclose(P.input_gain_ratio_bound, 1.0 / 3.0)
    assert P.nominal_inertia / P.inertia_max - 1.0 > -P.input_gain_ratio_bound


def test_gain_keeps_the_disturbance_bound() -> None:
    """At rest on the surface the gain is k0 + (Fc+Fs+T_L)_max / J_min / (1 - rho), not k0."""
    rho = P.input_gain_ratio_bound
    bound = (P.coulomb_torque_max + P.stiction_torque_max + P.load_torque_max) / P.inertia_min
    np.testing.assert_allclose(smc_gain(0.0, 0.0, 0.0, P), P.gain_margin + bound / (1.0 - rho))
    nominal = load_plant("nominal")
    # the switching torque J0 K exceeds the largest friction plus load it has to overcome
    assert P.nominal_inertia * smc_gain(0.0, 0.0, 0.0, P) > (
        nominal.coulomb_torque + nominal.load_torque
    )


def test_gain_grows_with_speed_and_drift_symmetrically() -> None:
    speeds = np.linspace(0.0, 10.0, 11)
    gains = smc_gain(speeds, 0.0, 0.0, P)
    assert np.all(np.diff(gains) > 0.0)
    np.testing.assert_allclose(smc_gain(-speeds, 0.0, 0.0, P), gains)
    np.testing.assert_allclose(smc_gain(0.0, 3.0, 0.0, P), smc_gain(0.0, -3.0, 0.0, P))
    np.testing.assert_allclose(smc_gain(0.0, 0.0, 1.0, P), smc_gain(0.0, -P.surface_slope, 0.0, P))


def test_torque_is_a10() -> None:
    ref = ReferenceSample(0.1, 0.2, 3.0)
    state = ServoState(0.105, 0.1)
    out = SMC.compute(state, ref)
    e1, e2 = 0.005, -0.1
    s = e2 + P.surface_slope * e1
    gain = smc_gain(state.velocity, ref.acceleration, e2, P)
    expected = P.nominal_inertia * (ref.acceleration - P.surface_slope * e2 - gain * np.sign(s))
    np.testing.assert_allclose(out.sliding, s)
    np.testing.assert_allclose(out.gain, gain)
    np.testing.assert_allclose(out.torque, expected)
    np.testing.assert_allclose(
        out.equivalent_control, P.nominal_inertia * (ref.acceleration - P.surface_slope * e2)
    )


def test_on_the_surface_only_the_equivalent_control_acts() -> None:
    """sign(0) = 0: with s = 0 exactly, u = J0 (x_d'' - lambda e2)."""
    ref = ReferenceSample(0.0, 0.0, 2.0)
    out = SMC.compute(ServoState(0.0, 0.0), ref)
    assert out.sliding == 0.0
    np.testing.assert_allclose(out.torque, P.nominal_inertia * ref.acceleration)


def test_array_path_equals_scalar_path() -> None:
    rng = np.random.default_rng(7)
    positions, velocities = rng.normal(0, 0.01, 50), rng.normal(0, 2.0, 50)
    ref = ReferenceSample(0.01, -0.3, 12.0)
    vector = SMC.compute(ServoState(positions, velocities), ref)
    for i in range(50):
        scalar = SMC.compute(ServoState(float(positions[i]), float(velocities[i])), ref)
        for name in ("torque", "sliding", "gain", "equivalent_control"):
            np.testing.assert_allclose(getattr(vector, name)[i], getattr(scalar, name), rtol=1e-14)


def test_nominal_inertia_comes_from_table_1() -> None:
    assert P.nominal_inertia == load_plant("nominal").inertia


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"inertia_min": 0.21}, r"nominal_inertia 0.2 must lie in"),
        ({"inertia_min": 0.1}, r"max\|dg2/g20\| = J0/J_min - 1 must stay below 1"),
    ],
)
def test_unusable_box_is_rejected(overrides: dict, message: str) -> None:
    values = controller_parameter_values("smc", overrides)
    with pytest.raises(ParameterError, match=message):
        build(SmcParameters, values, "smc")
