"""Elementwise helpers that take Python floats (fast path) or numpy arrays (vectorised sweeps).

Types: a quantity of the model is a :data:`Value`, a type variable that is either ``float`` (the
hot loop, the nodes, the offline runner: every quantity a Python float) or :data:`Samples`
(``float | FloatArray``, the vectorised sweep: one element per plant, where quantities that do
not depend on the plant, such as the reference or a law's state before its first sample, stay
floats and broadcast). A function of the model written with ``Value`` is checked by mypy for both,
and returns a ``float`` where it is given floats. Types cost nothing at run time: no cast, no
check is added to a step.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

import numpy as np
from numpy.typing import NDArray

#: One float per plant of a vectorised sweep (float64; numpy types ``1.0 * bools`` as floating).
FloatArray: TypeAlias = NDArray[np.floating[Any]]
#: One truth value per plant of a vectorised sweep.
BoolArray: TypeAlias = NDArray[np.bool_]
#: A quantity of a vectorised run: per plant, or one float for every plant (it broadcasts).
Samples: TypeAlias = float | FloatArray
#: A quantity of the model: ``float`` in the scalar paths, :data:`Samples` in the vectorised one.
Value = TypeVar("Value", float, Samples)
#: A comparison of values: a bool for floats, elementwise bools for arrays.
Condition: TypeAlias = bool | np.bool_ | BoolArray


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


def select(condition: Condition, if_true: Value, if_false: Value) -> Value:
    """``if_true`` where ``condition`` holds, else ``if_false`` (``numpy.where`` for arrays).

    The condition compares values of the same kind: a bool where they are floats.
    """
    if isinstance(condition, (bool, np.bool_)):
        return if_true if condition else if_false
    chosen: Value = np.where(condition, if_true, if_false)  # type: ignore[assignment]
    return chosen


if TYPE_CHECKING:

    def absolute(value: Value, /) -> Value:
        """``abs``, elementwise for arrays, typed for both kinds of :data:`Value`."""
        ...

else:
    #: The builtin itself (no call added to a step); typed above for both kinds of Value.
    absolute = abs
