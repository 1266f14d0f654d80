"""Friction map Eq. (2), plant Eq. (1) and the RK4 integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_sim.parameters import PlantParameters, load_plant
from servo_sim.plant import ServoState, advance, friction_torque, rk4_step, servo_dynamics


@pytest.fixture(scope="module")
def nominal() -> PlantParameters:
    return load_plant("nominal")


# Table 1 of the paper, as printed: the oracle for the hand computations below.
FS0, FC0, XS0, SIGMA0 = 2.19, 16.69, 0.01, 0.65


@pytest.mark.parametrize(
    ("velocity", "expected"),
    [
        # v = x_s: w = exp(-1)
        (0.01, FS0 * math.exp(-1.0) + FC0 * (1.0 - math.exp(-1.0)) + SIGMA0 * 0.01),
        # v = 2 x_s: w = exp(-4), odd: a negative velocity gives a negative torque
        (-0.02, -(FS0 * math.exp(-4.0) + FC0 * (1.0 - math.exp(-4.0)) + SIGMA0 * 0.02)),
        # v = 100 x_s: w = exp(-1e4) = 0 in double precision, Coulomb plus viscous
        (1.0, FC0 + SIGMA0 * 1.0),
        # v << x_s: w -> 1, the stiction level (plus a negligible viscous part)
        (1e-9, FS0 + SIGMA0 * 1e-9),
    ],
)
def test_friction_matches_table1_by_hand(
    velocity: float, expected: float, nominal: PlantParameters
) -> None:
    np.testing.assert_allclose(friction_torque(velocity, nominal), expected, rtol=1e-6)


def test_friction_is_zero_at_rest(nominal: PlantParameters) -> None:
    assert friction_torque(0.0, nominal) == 0.0
    np.testing.assert_array_equal(friction_torque(np.zeros(3), nominal), np.zeros(3))


def test_friction_is_odd(nominal: PlantParameters) -> None:
    v = np.concatenate([np.geomspace(1e-6, 50.0, 200), [0.01, 0.0115, 3.0]])
    np.testing.assert_allclose(friction_torque(-v, nominal), -friction_torque(v, nominal))


def test_friction_rises_with_speed_because_stiction_is_below_coulomb(
    nominal: PlantParameters,
) -> None:
    """Table 1 has Fs < Fc, so |F| grows from Fs at 0+ to Fc + sigma |v|: taken as printed."""
    v = np.geomspace(1e-6, 10.0, 400)
    magnitude = friction_torque(v, nominal)
    assert np.all(np.diff(magnitude) > 0.0)
    np.testing.assert_allclose(magnitude[0], nominal.stiction_torque, rtol=1e-5)


@pytest.mark.parametrize("case", ["nominal", "perturbed"])
def test_friction_array_path_equals_scalar_path(case: str) -> None:
    params = load_plant(case)
    v = np.linspace(-0.1, 0.1, 201)
    scalar = np.array([friction_torque(float(x), params) for x in v])
    np.testing.assert_allclose(friction_torque(v, params), scalar, rtol=1e-15, atol=0.0)


def test_servo_dynamics_is_equation_1(nominal: PlantParameters) -> None:
    state = ServoState(0.3, -0.7)
    torque = 12.5
    derivative = servo_dynamics(0.0, state, torque, nominal)
    expected = (
        torque - friction_torque(state.velocity, nominal) - nominal.load_torque
    ) / nominal.inertia
    assert derivative.position == state.velocity
    np.testing.assert_allclose(derivative.velocity, expected)
    # time invariant: the t argument only keeps the f(t, x, u, p) form
    assert servo_dynamics(5.0, state, torque, nominal) == derivative


def test_advance_is_repeated_rk4_steps(nominal: PlantParameters) -> None:
    state = ServoState(0.0, 0.5)
    manual = state
    for i in range(7):
        manual = rk4_step(0.1 + i * 1e-4, manual, 20.0, 1e-4, nominal)
    assert advance(0.1, state, 20.0, 1e-4, 7, nominal) == manual


def test_array_state_matches_scalar_states(nominal: PlantParameters) -> None:
    velocities = np.array([-1.0, -0.01, 0.0, 0.003, 2.0])
    torques = np.array([5.0, -20.0, 0.0, 19.0, 30.0])
    vector = advance(0.0, ServoState(np.zeros(5), velocities), torques, 1e-4, 10, nominal)
    for i in range(5):
        scalar = advance(
            0.0, ServoState(0.0, float(velocities[i])), float(torques[i]), 1e-4, 10, nominal
        )
        np.testing.assert_allclose(vector.position[i], scalar.position, rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(vector.velocity[i], scalar.velocity, rtol=1e-14, atol=1e-300)


def _error(state: ServoState, reference: ServoState) -> float:
    return abs(state.position - reference.position) + abs(state.velocity - reference.velocity)


def _observed_ratios(errors: list[float]) -> np.ndarray:
    return np.array(errors[:-1]) / np.array(errors[1:])


def test_rk4_is_fourth_order_through_the_stribeck_region(nominal: PlantParameters) -> None:
    """From v = 2 x_s the velocity rises through the Stribeck curve, never crossing v = 0."""
    start, torque, horizon = ServoState(0.0, 0.02), 30.0, 0.004
    reference = advance(0.0, start, torque, horizon / 4096, 4096, nominal)
    assert reference.velocity > 10.0 * nominal.stribeck_velocity
    errors = [
        _error(advance(0.0, start, torque, horizon / n, n, nominal), reference)
        for n in (32, 64, 128)
    ]
    np.testing.assert_allclose(_observed_ratios(errors), 16.0, rtol=0.1)


def test_rk4_is_fourth_order_against_the_exact_solution(nominal: PlantParameters) -> None:
    """For v >> x_s, Eq. (1) is linear: J v' = u - Fc - sigma v - T_L, solved in closed form."""
    start, torque, horizon = ServoState(0.0, 1.0), 30.0, 1.0
    rate = nominal.viscous_friction / nominal.inertia
    terminal = (torque - nominal.coulomb_torque - nominal.load_torque) / nominal.viscous_friction
    decay = math.exp(-rate * horizon)
    exact = ServoState(
        terminal * horizon + (start.velocity - terminal) * (1.0 - decay) / rate,
        terminal + (start.velocity - terminal) * decay,
    )
    errors = [
        _error(advance(0.0, start, torque, horizon / n, n, nominal), exact) for n in (32, 64, 128)
    ]
    np.testing.assert_allclose(_observed_ratios(errors), 16.0, rtol=0.1)
