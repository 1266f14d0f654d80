"""Elementwise helpers that take Python floats (fast path) or numpy arrays (vectorised sweeps)."""

from __future__ import annotations

import math
from typing import Any, TypeAlias

import numpy as np

Value: TypeAlias = Any  # float or numpy.ndarray, elementwise


def sign(value: Value) -> Value:
    """Signum with ``sign(0) = 0`` (Eq. (7) allows any value in [-1, 1] at 0)."""
    if isinstance(value, float):
        return float((value > 0.0) - (value < 0.0))
    return np.sign(value)


def exp(value: Value) -> Value:
    """Exponential of a float or of an array."""
    return math.exp(value) if isinstance(value, float) else np.exp(value)


#: exp_negative(x) stops decreasing at exp(-700) = 1e-304, just above the subnormal doubles.
EXPONENT_FLOOR = 700.0


def exp_negative(value: Value) -> Value:
    """``exp(-min(value, 700))``: ``exp(-value)`` for ``value >= 0``, held at 1e-304 beyond 700.

    The held amount changes no sum of the model (every term it meets is > 1e-20), but numpy's
    exp near and past underflow takes a slow path: 10 to 25 times slower on the sweep's arrays,
    where most plants are far from zero velocity and ``(v / x_s')^2`` reaches 1e4.
    """
    if isinstance(value, float):
        return math.exp(-min(value, EXPONENT_FLOOR))
    return np.exp(-np.minimum(value, EXPONENT_FLOOR))


def select(condition: Value, if_true: Value, if_false: Value) -> Value:
    """``if_true`` where ``condition`` holds, else ``if_false`` (``numpy.where`` for arrays)."""
    if isinstance(condition, (bool, np.bool_)):
        return if_true if condition else if_false
    return np.where(condition, if_true, if_false)
