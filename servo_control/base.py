"""What every controller of the servo shares: tracking errors, sliding variable, output record."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from servo_sim.numerics import Value
from servo_sim.parameters import spec
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample

#: The spec of lambda, shared by every law's sliding surface s = e2 + lambda e1.
SURFACE_SLOPE = spec("lambda, slope of s = e2 + lambda e1", "1/s", positive=True)
#: The spec of J0, the inertia a law's model assumes.
NOMINAL_INERTIA = spec("J0, nominal inertia of the model", "kg m^2", positive=True)


class HasSurface(Protocol):
    """Parameters of a law: they name the slope of its sliding surface."""

    @property
    def surface_slope(self) -> float: ...


#: A law's parameter class.
Params = TypeVar("Params", bound=HasSurface)

if sys.version_info >= (3, 11):
    from typing import NamedTuple
else:  # a generic NamedTuple needs Python 3.11; rosbags brings typing_extensions on 3.10
    from typing_extensions import NamedTuple


class ControlOutput(NamedTuple, Generic[Value]):
    """One controller sample: the torque and the internals worth plotting.

    ``gain`` is the switching gain in the controller's own units (SMC: rad/s^2, ASMC: N m),
    ``eta`` the ASMC's low-pass filtered sign(s) (0 where the law has none), ``in_band`` 1.0
    when |s| <= eps (ASMC) and ``equivalent_control`` the continuous part of the torque (SMC) or
    the estimate -K eta of the equivalent control (ASMC), N m. Floats, or arrays of them (a
    sweep; :data:`~servo_sim.numerics.Value`).
    """

    torque: Value
    sliding: Value
    gain: Value
    eta: Value
    in_band: Value
    equivalent_control: Value


INTERNAL_SIGNALS: tuple[str, ...] = ControlOutput._fields[1:]


class Controller(Protocol[Value]):
    """A sampled controller with explicit state: one :meth:`compute` call per control period.

    ``Controller[float]`` runs the hot loop; ``Controller[Samples]`` one plant per element of its
    arrays (the sweep). Every law of the registry is both (``Controller[Any]`` there).
    """

    name: str
    params: Any

    def reset(self) -> None:
        """Return to the initial state."""
        ...

    def compute(self, measurement: ServoState[Value], ref: ReferenceSample) -> ControlOutput[Value]:
        """Torque and internals for the sample ``measurement`` taken with reference ``ref``."""
        ...

    def observe_applied_torque(self, torque: Value) -> None:
        """Told, before the next :meth:`compute`, the torque that really acted over the last
        period (after clamping, watchdog or while on standby); laws that need it keep it."""
        ...

    def note_gap(self, missed: int) -> None:
        """Told, before the next :meth:`compute`, that ``missed`` samples were never seen (a
        real-time controller that fell behind skips to the newest state)."""
        ...

    def update_parameters(self, params: Any) -> None:
        """Use ``params`` (validated, same class) from the next :meth:`compute` on, keeping the
        law's state (gain, filter, estimate) continuous: live tuning and scheduled changes."""
        ...


def tracking_errors(measurement: ServoState[Value], ref: ReferenceSample) -> tuple[Value, Value]:
    """``(e1, e2) = (x - x_d, x' - x_d')``."""
    return measurement.position - ref.position, measurement.velocity - ref.velocity


def sliding_variable(e1: Value, e2: Value, surface_slope: float) -> Value:
    """``s = e2 + lambda e1``, Eq. (A.4)."""
    return e2 + surface_slope * e1


@dataclass(frozen=True)
class SurfaceParameters:
    """The first parameters of a law built on the nominal model: lambda of its sliding surface
    and the inertia J0 of its model (SMC, DSMC)."""

    surface_slope: float = field(metadata=SURFACE_SLOPE)
    nominal_inertia: float = field(metadata=NOMINAL_INERTIA)


class SampledLaw(Generic[Params, Value]):
    """What a law does in the loop besides :meth:`Controller.compute`: built from its
    parameters and Ts, given new parameters by :meth:`update_parameters`, told the applied
    torque and skipped samples (ignored here: a law that needs them overrides these), and
    :meth:`surface` gives the errors and s of a sample."""

    name: str
    params: Params

    def __init__(self, params: Params, control_period: float) -> None:
        self.control_period = control_period
        self.update_parameters(params)
        self.reset()

    def update_parameters(self, params: Params) -> None:
        """New constants from the next sample (a law with state keeps it)."""
        self.params = params

    def reset(self) -> None:
        """Back to the initial state (none here: a static law)."""

    def observe_applied_torque(self, torque: Value) -> None:
        """The torque that acted over the last period: not needed here."""

    def note_gap(self, missed: int) -> None:
        """``missed`` samples were never seen: nothing to make up here."""

    def surface(
        self, measurement: ServoState[Value], ref: ReferenceSample
    ) -> tuple[Value, Value, Value]:
        """``(e1, e2, s)`` of a sample, ``s`` on the law's surface ``surface_slope``."""
        e1, e2 = tracking_errors(measurement, ref)
        return e1, e2, sliding_variable(e1, e2, self.params.surface_slope)
