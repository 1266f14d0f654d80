"""DC servo actuator with Stribeck, Coulomb and viscous friction, Eqs. (1)-(2), and its integrator.

Every function works on Python floats (fast, used by the offline runner and the simulator node) and
elementwise on numpy arrays (used by the vectorised robustness sweep), with one formula for both.
"""

from __future__ import annotations

import sys
from typing import Generic

from servo_sim.numerics import Value, absolute, exp_negative, sign
from servo_sim.parameters import PlantParameters

if sys.version_info >= (3, 11):
    from typing import NamedTuple
else:  # a generic NamedTuple needs Python 3.11; rosbags brings typing_extensions on 3.10
    from typing_extensions import NamedTuple


def friction_torque(velocity: Value, params: PlantParameters) -> Value:
    """Friction torque F of Eq. (2), N m.

    ``F = (Fs w + Fc (1 - w) + sigma |v|) sgn(v)`` with ``w = exp(-(v / x_s')^2)``. At zero
    velocity it is zero (``sgn(0) = 0``): the map is static, stiction acts only through its
    discontinuity at ``v = 0`` (see ``docs/model.md``).
    """
    ratio = velocity / params.stribeck_velocity
    weight = exp_negative(ratio * ratio)
    magnitude = (
        params.stiction_torque * weight
        + params.coulomb_torque * (1.0 - weight)
        + params.viscous_friction * absolute(velocity)
    )
    return magnitude * sign(velocity)


class ServoState(NamedTuple, Generic[Value]):
    """Actuator position (rad) and velocity (rad/s): floats, or arrays of them (a sweep)."""

    position: Value
    velocity: Value


def servo_dynamics(
    t: float, state: ServoState[Value], torque: Value, params: PlantParameters
) -> ServoState[Value]:
    """Right-hand side of Eq. (1): ``J x'' = u - F(x') - T_L``.

    Parameters
    ----------
    t : float
        Time, s (the plant is time invariant; kept for the ``f(t, x, u, params)`` form).
    state : ServoState
        Position and velocity.
    torque : float or ndarray
        Applied torque u, N m.
    params : PlantParameters
        Plant parameters.

    Returns
    -------
    ServoState
        Time derivative ``(x', x'')``.
    """
    acceleration = (
        torque - friction_torque(state.velocity, params) - params.load_torque
    ) / params.inertia
    return ServoState(state.velocity, acceleration)


def rk4_step(
    t: float, state: ServoState[Value], torque: Value, step: float, params: PlantParameters
) -> ServoState[Value]:
    """One classical fourth-order Runge-Kutta step of length ``step`` with constant torque."""
    half = 0.5 * step
    k1 = servo_dynamics(t, state, torque, params)
    k2 = servo_dynamics(
        t + half,
        ServoState(state.position + half * k1.position, state.velocity + half * k1.velocity),
        torque,
        params,
    )
    k3 = servo_dynamics(
        t + half,
        ServoState(state.position + half * k2.position, state.velocity + half * k2.velocity),
        torque,
        params,
    )
    k4 = servo_dynamics(
        t + step,
        ServoState(state.position + step * k3.position, state.velocity + step * k3.velocity),
        torque,
        params,
    )
    sixth = step / 6.0
    return ServoState(
        state.position
        + sixth * (k1.position + 2.0 * k2.position + 2.0 * k3.position + k4.position),
        state.velocity
        + sixth * (k1.velocity + 2.0 * k2.velocity + 2.0 * k3.velocity + k4.velocity),
    )


def advance(
    t: float,
    state: ServoState[Value],
    torque: Value,
    substep: float,
    substeps: int,
    params: PlantParameters,
) -> ServoState[Value]:
    """Integrate ``substeps`` RK4 steps of length ``substep`` under a zero-order-held torque.

    This is one control period of the plant, the same call in the offline runner and the node.
    """
    for i in range(substeps):
        state = rk4_step(t + i * substep, state, torque, substep, params)
    return state
