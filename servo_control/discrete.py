"""Discrete-time sliding mode control of the servo, designed for the sampled loop (``dsmc``).

The law (derivation in ``docs/discrete-time-control.md``) combines the one-step-delayed estimate of
the lumped disturbance of Su, Drakunov and Ozguner (2000) with the implicit (backward Euler)
discretisation of the switching term of Acary and Brogliato (2010). It uses the nominal inertia
J0 of Table 1 and nothing else of the plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from servo_control.base import ControlOutput, SampledLaw, SurfaceParameters
from servo_sim.numerics import Value, absolute, select
from servo_sim.parameters import spec
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample


@dataclass(frozen=True)
class DsmcParameters(SurfaceParameters):
    """Discrete-time SMC: lambda, J0, implicit switching gain K, reaching factor, estimator gain."""

    switching_gain: float = field(
        metadata=spec(
            "K, gain of the implicit switching term -K sgn(s[k+1])", "rad/s^2", positive=True
        )
    )
    reaching_factor: float = field(
        metadata=spec(
            "rho, reaching law s[k+1] = rho z[k] of the correction (0: deadbeat)",
            "1",
            minimum=0.0,
            maximum=1.0,
        )
    )
    estimator_gain: float = field(
        metadata=spec(
            "L, weight of the newest disturbance sample (1: one-step-delayed estimate)",
            "1",
            positive=True,
            maximum=1.0,
        )
    )

    def consistency_problem(self) -> str | None:
        """Why the parameters cannot be used (a reaching law that does not reach), or ``None``."""
        if self.reaching_factor >= 1.0:
            return f"reaching_factor must be below 1, got {self.reaching_factor:g}"
        return None


def project_unit(value: Value) -> Value:
    """Projection onto [-1, 1]: the set-valued sgn of the implicit scheme, solved."""
    return select(value > 1.0, 1.0, select(value < -1.0, -1.0, value))


class DiscreteSlidingModeController(SampledLaw[DsmcParameters, Value]):
    """``u[k] = J0 (x_d''[k] - d_hat[k]) - J0 K proj((1 - rho) z[k] / (b K))``, sampled at Ts.

    ``d_hat[k]`` is the lumped disturbance of the error dynamics measured over the last period,
    ``(e2[k] - e2[k-1]) / Ts - u[k-1] / J0 + x_d''[k-1]``, filtered with gain L (L = 1: the raw
    one-step-delayed estimate). ``z[k] = s[k] + lambda Ts e2[k]`` is s at the next sample if the
    error acceleration is zero over the period, and ``b = Ts (1 + lambda Ts / 2)`` the effect on s
    of a unit error acceleration held over it. Unsaturated, the law gives ``s[k+1] = rho z[k]`` on
    the nominal model (``rho = 0``: deadbeat); the projection is the exact solution of the implicit
    switching step ``s[k+1] = z - b K sgn(s[k+1])``, which caps the correction at ``J0 K``.

    Works on floats or elementwise on numpy arrays (one controller per plant of a sweep).
    """

    name = "dsmc"

    def update_parameters(self, params: DsmcParameters) -> None:
        """New constants from the next sample; the disturbance estimate, the previous sample and
        the last applied torque carry on unchanged."""
        self.params = params
        ts = self.control_period
        self.input_effect = ts * (1.0 + 0.5 * params.surface_slope * ts)

    def reset(self) -> None:
        """No previous sample, disturbance estimate 0, no torque applied yet."""
        self.disturbance: Value = 0.0
        self.previous: tuple[Value, float] | None = None  # e2[k-1], x_d''[k-1]
        self.last_torque: Value = 0.0  # the torque that acted over the last period

    def observe_applied_torque(self, torque: Value) -> None:
        """Record the torque that acted over the period ending at the next sample.

        Call it between two :meth:`compute` calls when the plant reports what it applied (the
        simulator's ``/joint_states`` effort): a late, clamped or standby command then does not
        corrupt the disturbance estimate, which otherwise assumes that its own command acted.
        """
        self.last_torque = torque

    def note_gap(self, missed: int) -> None:
        """The last sample is not one period back: skip one update of the disturbance estimate
        (a difference over several periods divided by Ts would be wrong), keep the estimate."""
        if missed > 0:
            self.previous = None

    def compute(self, measurement: ServoState[Value], ref: ReferenceSample) -> ControlOutput[Value]:
        """Torque for one sample, then the state update for the next one."""
        p = self.params
        ts = self.control_period
        _, e2, s = self.surface(measurement, ref)
        if self.previous is not None:
            previous_e2, previous_acceleration = self.previous
            measured = (
                (e2 - previous_e2) / ts
                - self.last_torque / p.nominal_inertia
                + previous_acceleration
            )
            self.disturbance = self.disturbance + p.estimator_gain * (measured - self.disturbance)
        equivalent = p.nominal_inertia * (ref.acceleration - self.disturbance) + 0.0 * s
        free = s + p.surface_slope * ts * e2
        multiplier = project_unit(
            (1.0 - p.reaching_factor) * free / (self.input_effect * p.switching_gain)
        )
        torque = equivalent - p.nominal_inertia * p.switching_gain * multiplier
        self.previous = (e2, ref.acceleration)
        self.last_torque = torque
        return ControlOutput(
            torque,
            s,
            p.switching_gain + 0.0 * s,
            multiplier,
            1.0 * (absolute(multiplier) < 1.0),
            equivalent,
        )
