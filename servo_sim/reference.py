"""Reference trajectory of Eq. (5) (Xie, 2007).

The paper prints the acceleration as
``10 pi cos(10 pi t) sin(2 pi t) - 2 pi sin(10 pi t) cos(2 pi t)``; the derivative of its velocity
``sin(10 pi t) sin(2 pi t)`` has a plus sign there. The functions below are exact derivatives of
one another (``test/servo_sim/test_reference.py`` checks it numerically).
"""

from __future__ import annotations

import math
from typing import NamedTuple


class ReferenceSample(NamedTuple):
    """Desired position (rad), velocity (rad/s) and acceleration (rad/s^2) at one instant."""

    position: float
    velocity: float
    acceleration: float


def reference_position(t: float) -> float:
    """x_d(t) = sin(8 pi t) / (16 pi) - sin(12 pi t) / (24 pi), rad."""
    return math.sin(8.0 * math.pi * t) / (16.0 * math.pi) - math.sin(12.0 * math.pi * t) / (
        24.0 * math.pi
    )


def reference_velocity(t: float) -> float:
    """x_d'(t) = sin(10 pi t) sin(2 pi t), rad/s (equal to the derivative of x_d)."""
    return math.sin(10.0 * math.pi * t) * math.sin(2.0 * math.pi * t)


def reference_acceleration(t: float) -> float:
    """x_d''(t) = 10 pi cos(10 pi t) sin(2 pi t) + 2 pi sin(10 pi t) cos(2 pi t), rad/s^2."""
    return 10.0 * math.pi * math.cos(10.0 * math.pi * t) * math.sin(
        2.0 * math.pi * t
    ) + 2.0 * math.pi * math.sin(10.0 * math.pi * t) * math.cos(2.0 * math.pi * t)


def printed_reference_acceleration(t: float) -> float:
    """The acceleration exactly as printed in Eq. (5), kept to document the misprint."""
    return 10.0 * math.pi * math.cos(10.0 * math.pi * t) * math.sin(
        2.0 * math.pi * t
    ) - 2.0 * math.pi * math.sin(10.0 * math.pi * t) * math.cos(2.0 * math.pi * t)


def reference(t: float) -> ReferenceSample:
    """The reference sample of Eq. (5) at time ``t``, s."""
    return ReferenceSample(reference_position(t), reference_velocity(t), reference_acceleration(t))
