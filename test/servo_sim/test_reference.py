"""Reference of Eq. (5): the three signals are exact derivatives of one another.

Finding: the printed acceleration ``10 pi cos(10 pi t) sin(2 pi t) - 2 pi sin(10 pi t) cos(2 pi t)``
is not the derivative of the printed velocity ``sin(10 pi t) sin(2 pi t)``: the product rule gives
``+ 2 pi sin(10 pi t) cos(2 pi t)``. The position and velocity agree with each other, so the model
uses the exact derivative (``servo_sim.reference.reference_acceleration``).
"""

from __future__ import annotations

import math

import numpy as np

from servo_sim.reference import (
    printed_reference_acceleration,
    reference,
    reference_acceleration,
    reference_position,
    reference_velocity,
)

TIMES = np.linspace(0.0, 2.0, 2001)
STEP = 1e-6  # central difference step, s: truncation ~ 1e-12 x (12 pi)^3, rounding ~ 1e-10


def central_difference(function, times: np.ndarray) -> np.ndarray:
    return np.array([(function(t + STEP) - function(t - STEP)) / (2.0 * STEP) for t in times])


def values(function, times: np.ndarray) -> np.ndarray:
    return np.array([function(float(t)) for t in times])


def test_velocity_is_the_derivative_of_position() -> None:
    np.testing.assert_allclose(
        central_difference(reference_position, TIMES), values(reference_velocity, TIMES), atol=1e-7
    )


def test_acceleration_is_the_derivative_of_velocity() -> None:
    np.testing.assert_allclose(
        central_difference(reference_velocity, TIMES),
        values(reference_acceleration, TIMES),
        atol=1e-6,
    )


def test_printed_acceleration_is_not_the_derivative() -> None:
    """The printed Eq. (5) differs from the true derivative by -4 pi sin(10 pi t) cos(2 pi t)."""
    numeric = central_difference(reference_velocity, TIMES)
    printed = values(printed_reference_acceleration, TIMES)
    assert np.max(np.abs(printed - numeric)) > 1.0  # rad/s^2, far above the 1e-6 tolerance
    np.testing.assert_allclose(
        printed - numeric,
        -4.0 * math.pi * np.sin(10.0 * math.pi * TIMES) * np.cos(2.0 * math.pi * TIMES),
        atol=1e-6,
    )


def test_reference_sample_bundles_the_three_signals() -> None:
    for t in (0.0, 0.123, 1.7):
        sample = reference(t)
        assert sample == (reference_position(t), reference_velocity(t), reference_acceleration(t))


def test_reference_starts_at_rest_at_zero() -> None:
    """x_d(0) = x_d'(0) = 0, so the initial state is e(0) itself."""
    np.testing.assert_allclose(reference(0.0)[:2], (0.0, 0.0), atol=1e-15)
