"""Adaptive sliding mode control of the servo, Eqs. (6)-(10) (Utkin and Poznyak, 2013)."""

from __future__ import annotations

from dataclasses import dataclass, field

from servo_control.base import SURFACE_SLOPE, ControlOutput, SampledLaw
from servo_sim.numerics import Condition, Value, absolute, exp, select, sign
from servo_sim.parameters import spec
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample


@dataclass(frozen=True)
class AsmcParameters:
    """ASMC constants of Sec. 5: lambda, eps, K(0), alpha, gamma, tau."""

    surface_slope: float = field(metadata=SURFACE_SLOPE)
    band_width: float = field(
        metadata=spec("epsilon, half width of the band |s| <= eps", "rad/s", positive=True)
    )
    initial_gain: float = field(
        metadata=spec(
            "K(0), initial switching gain",
            "N m",
            positive=True,
            read_only="K(0) is the adaptation's initial state, used at start-up only; while the"
            " graph runs K evolves from its current value (set gain_rate, gain_floor instead)",
        )
    )
    gain_rate: float = field(
        metadata=spec("alpha, dK/dt = alpha |s| outside the band", "N m/rad", positive=True)
    )
    gain_floor: float = field(
        metadata=spec("gamma, K = beta |eta| + gamma inside the band", "N m", positive=True)
    )
    filter_time_constant: float = field(
        metadata=spec("tau, time constant of the eta filter", "s", positive=True)
    )
    nominal_inertia: float = field(
        metadata=spec(
            "J0, nominal inertia (used by the sample-aware band only)", "kg m^2", positive=True
        )
    )
    sample_aware_band: float = field(
        metadata=spec(
            "c: band eps_eff = max(eps, c K Ts / J0); 0 = the paper's eps", "1", minimum=0.0
        )
    )


class AdaptiveSlidingModeController(SampledLaw[AsmcParameters, Value]):
    """ASMC ``u = -K(t) sign(s)`` with the two-regime gain of Eqs. (8)-(10), sampled every Ts.

    Discretisation (``docs/model.md``): outside the band K follows forward Euler of (8); the filter
    ``tau eta' + eta = sign(s)`` runs at every sample, discretised exactly for a zero-order-held
    input (``eta <- a eta + (1 - a) sign(s)``, ``a = exp(-Ts / tau)``), from ``eta(0) = 0``; on each
    entry into the band ``beta`` latches the gain reached, and K leaves the band from its value
    there. The controller starts in the reaching regime with K = K(0), so with |s(0)| <= eps the
    first sample is an entry with ``beta = K(0)``. The adaptation uses s only (not the applied
    torque), and K and eta advance once per sample seen (a skipped sample is not made up).

    Works on floats or elementwise on numpy arrays (one controller per plant of a sweep).
    """

    name = "asmc"

    def update_parameters(self, params: AsmcParameters) -> None:
        """New constants from the next sample; K, beta, eta and the regime carry on unchanged
        (a new tau changes the filter's pole, not its output)."""
        self.params = params
        self._filter_pole = exp(-self.control_period / params.filter_time_constant)

    def reset(self) -> None:
        """K = K(0), eta = 0, reaching regime, beta = K(0)."""
        self.gain: Value = self.params.initial_gain
        self.beta: Value = self.params.initial_gain
        self.eta: Value = 0.0
        self.in_band: Condition = False

    def band_width_at(self, gain: Value) -> Value:
        """Band half width: ``eps``, or ``c K Ts / J0`` where wider (Plestan et al., 2010)."""
        p = self.params
        sampled = p.sample_aware_band * gain * self.control_period / p.nominal_inertia
        return select(sampled > p.band_width, sampled, p.band_width)

    def compute(self, measurement: ServoState[Value], ref: ReferenceSample) -> ControlOutput[Value]:
        """Torque of Eq. (6) for one sample, then the state update for the next one."""
        p = self.params
        _, _, s = self.surface(measurement, ref)
        magnitude = absolute(s)
        in_band = magnitude <= self.band_width_at(self.gain)
        entering = in_band > self.in_band  # True where the band is entered at this sample
        self.beta = select(entering, self.gain, self.beta)
        gain = select(in_band, self.beta * absolute(self.eta) + p.gain_floor, self.gain)
        switching = sign(s)
        torque = -gain * switching
        output = ControlOutput(torque, s, gain, self.eta, 1.0 * in_band, -gain * self.eta)
        self.eta = self._filter_pole * self.eta + (1.0 - self._filter_pole) * switching
        self.gain = select(in_band, gain, gain + self.control_period * p.gain_rate * magnitude)
        self.in_band = in_band
        return output
