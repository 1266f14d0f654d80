"""Classical sliding mode control of the servo, Eqs. (A.4), (A.10) and gain (A.16)."""

from __future__ import annotations

from dataclasses import dataclass, field

from servo_control.base import ControlOutput, SampledLaw, SurfaceParameters
from servo_sim.numerics import Value, absolute, sign
from servo_sim.parameters import spec
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample


@dataclass(frozen=True)
class SmcParameters(SurfaceParameters):
    """Classical SMC: lambda, the nominal inertia J0, k0 and the Table A.1 uncertainty box."""

    gain_margin: float = field(
        metadata=spec("k0, margin added to the gain (A.16)", "rad/s^2", positive=True)
    )
    inertia_min: float = field(
        metadata=spec("J_min of the uncertainty box", "kg m^2", positive=True)
    )
    inertia_max: float = field(
        metadata=spec("J_max of the uncertainty box", "kg m^2", positive=True)
    )
    stiction_torque_max: float = field(metadata=spec("Fs_max of the box", "N m", minimum=0.0))
    coulomb_torque_max: float = field(metadata=spec("Fc_max of the box", "N m", minimum=0.0))
    viscous_friction_max: float = field(
        metadata=spec("sigma_max of the box", "N m s/rad", minimum=0.0)
    )
    load_torque_max: float = field(metadata=spec("|T_L| max of the box", "N m", minimum=0.0))

    def consistency_problem(self) -> str | None:
        """Why the box is unusable (J0 outside it, or the gain bound (A.16) undefined), or None."""
        if not self.inertia_min <= self.nominal_inertia <= self.inertia_max:
            return (
                f"nominal_inertia {self.nominal_inertia:g} must lie in"
                f" [inertia_min, inertia_max] = [{self.inertia_min:g}, {self.inertia_max:g}]"
            )
        if self.input_gain_ratio_bound >= 1.0:
            return "inertia_min is too small: max|dg2/g20| = J0/J_min - 1 must stay below 1"
        return None

    @property
    def input_gain_ratio_bound(self) -> float:
        """``max |Delta g2 / g20| = max |J0 / J - 1|`` over the box."""
        return max(
            abs(self.nominal_inertia / self.inertia_min - 1.0),
            abs(self.nominal_inertia / self.inertia_max - 1.0),
        )


def smc_gain(velocity: Value, reference_acceleration: float, e2: Value, p: SmcParameters) -> Value:
    """Switching gain K(e) of (A.16), rad/s^2, with the disturbance d(t) kept in the bound.

    ``K = k0 + (D + rho |f20 + lambda e2|) / (1 - rho)`` where ``f20 = -x_d''``,
    ``rho = max |J0/J - 1|`` and ``D = (Fc_max + Fs_max + sigma_max |x'| + T_Lmax) / J_min``
    bounds ``|Delta f2 + d|``. The printed (A.16) drops d(t) although the bound below it adds it;
    without it K is far below the friction and the SMC does not slide (``docs/model.md``).
    """
    rho = p.input_gain_ratio_bound
    disturbance_bound = (
        p.coulomb_torque_max
        + p.stiction_torque_max
        + p.viscous_friction_max * absolute(velocity)
        + p.load_torque_max
    ) / p.inertia_min
    nominal_drift = absolute(-reference_acceleration + p.surface_slope * e2)
    return p.gain_margin + (disturbance_bound + rho * nominal_drift) / (1.0 - rho)


class SlidingModeController(SampledLaw[SmcParameters, Value]):
    """Classical SMC (A.10): ``u = J0 (x_d'' - lambda e2 - K(e) sign(s))``. It has no state,
    so it needs neither the applied torque nor word of skipped samples."""

    name = "smc"

    def compute(self, measurement: ServoState[Value], ref: ReferenceSample) -> ControlOutput[Value]:
        """Torque of (A.10) for one sample."""
        p = self.params
        _, e2, s = self.surface(measurement, ref)
        gain = smc_gain(measurement.velocity, ref.acceleration, e2, p)
        equivalent = p.nominal_inertia * (ref.acceleration - p.surface_slope * e2)
        torque = equivalent - p.nominal_inertia * gain * sign(s)
        return ControlOutput(torque, s, gain, 0.0 * s, 0.0 * s, equivalent)
