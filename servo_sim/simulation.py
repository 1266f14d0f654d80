"""Offline closed loop: the sampled controller and the RK4 plant, exactly as the graph runs them."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from servo_control.base import Controller
from servo_sim.parameters import PlantParameters, SimulationSettings
from servo_sim.plant import ServoState, advance
from servo_sim.reference import reference
from servo_sim.schedule import (
    SCHEDULED,
    SIMULATOR_NODE,
    AppliedChange,
    LoopParameters,
    Schedule,
    ScheduleCursor,
    controller_of_node,
)

#: Columns of a run log, in CSV order. The first eleven are the ``simulate --csv`` contract.
RUN_COLUMNS: tuple[str, ...] = (
    "t", "x", "v", "x_ref", "v_ref", "a_ref", "e1", "e2", "s", "u", "K",
    "eta", "in_band", "u_eq",
)  # fmt: skip


@dataclass(frozen=True)
class RunLog:
    """One row per control sample: ``columns[name]`` is a float array for each of RUN_COLUMNS."""

    columns: dict[str, np.ndarray]
    control_period: float
    #: Parameter changes in the order they took effect (a scheduled run).
    changes: tuple[AppliedChange, ...] = ()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def duration(self) -> float:
        """Simulated time covered: samples x Ts."""
        return len(self) * self.control_period


def sample_time(step: int, control_period: float) -> float:
    """Time of control sample ``step``; every part of the project computes it this way."""
    return step * control_period


def sample_count(duration: float, control_period: float) -> int:
    """Number of control samples in ``duration`` (rounded to the nearest whole sample)."""
    return max(1, round(duration / control_period))


def initial_state(settings: SimulationSettings) -> ServoState[float]:
    """Plant state at t = 0: the reference at 0 plus the initial errors e(0)."""
    ref = reference(0.0)
    return ServoState(
        ref.position + settings.initial_position_error,
        ref.velocity + settings.initial_velocity_error,
    )


def saturate(torque: float, limit: float) -> tuple[float, bool]:
    """Clamp a finite command to ``[-limit, limit]``; also say whether it was clamped."""
    if torque > limit:
        return limit, True
    if torque < -limit:
        return -limit, True
    return torque, False


def simulate(
    controller: Controller[float],
    plant: PlantParameters,
    settings: SimulationSettings,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    schedule: Schedule | None = None,
    standby: Sequence[Controller[float]] = (),
) -> RunLog:
    """Run the sampled closed loop offline and log every control sample.

    At sample k (t = k Ts) the controller sees the plant state and the reference of Eq. (5); its
    torque, clamped to ``max_torque``, is held over ``Ts / h`` RK4 steps of length h.

    Parameters
    ----------
    controller : Controller[float]
        A freshly reset controller; its state is advanced in place. It is the active one at t = 0.
    plant : PlantParameters
        The plant that is simulated (nominal or perturbed).
    settings : SimulationSettings
        Ts, h, e(0) and the torque limit.
    duration : float, optional
        Simulated time, s; ``settings.duration`` when omitted.
    progress : callable, optional
        Called with the completed fraction about every 5 %.
    schedule : Schedule, optional
        Parameter changes, each applied at its step (``servo_sim.schedule``): plant, actuator
        limit and ``active_controller`` of ``servo_simulator``, the constants of each law.
    standby : sequence of Controller[float]
        Further controllers that run on every sample, as in the graph's hot standby (their
        commands are applied once ``active_controller`` names them); every law is told the
        torque that was applied.
    """
    period = settings.control_period
    substeps = settings.substeps_per_sample
    steps = sample_count(settings.duration if duration is None else duration, period)
    rows = np.empty((steps, len(RUN_COLUMNS)))
    state = initial_state(settings)
    report_every = max(1, steps // 20)
    laws: dict[str, Controller[float]] = {}
    for law in (controller, *standby):
        laws.setdefault(law.name, law)  # one law per name, the active one first
    params = {n: getattr(c, "params", None) for n, c in laws.items()}
    loop = LoopParameters(plant, settings, controller.name, params)
    cursor = ScheduleCursor(schedule or Schedule(), period)
    applied: list[AppliedChange] = []
    active = controller
    everyone = tuple(laws.values())
    others = everyone[1:]
    next_change = steps if cursor.next_step is None else cursor.next_step
    for k in range(steps):
        t = sample_time(k, period)
        if k == next_change:
            for change in cursor.due(k):
                applied.append(loop.apply(change, k, t, SCHEDULED))
                if change.node != SIMULATOR_NODE:
                    law = laws[str(controller_of_node(change.node))]
                    law.update_parameters(loop.laws[law.name])
            plant, settings, active = loop.plant, loop.settings, laws[loop.active]
            others = tuple(law for law in everyone if law is not active)
            next_change = steps if cursor.next_step is None else cursor.next_step
        ref = reference(t)
        out = active.compute(state, ref)
        for law in others:
            law.compute(state, ref)
        torque, _ = saturate(out.torque, settings.max_torque)
        rows[k] = (
            t,
            state.position,
            state.velocity,
            ref.position,
            ref.velocity,
            ref.acceleration,
            state.position - ref.position,
            state.velocity - ref.velocity,
            out.sliding,
            torque,
            out.gain,
            out.eta,
            out.in_band,
            out.equivalent_control,
        )
        state = advance(t, state, torque, settings.substep, substeps, plant)
        for law in everyone:
            law.observe_applied_torque(torque)
        if not (math.isfinite(state.position) and math.isfinite(state.velocity)):
            raise FloatingPointError(f"the plant state diverged at t = {t:.6f} s")
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / steps)
    columns = {name: rows[:, i].copy() for i, name in enumerate(RUN_COLUMNS)}
    return RunLog(columns, period, tuple(applied))


def write_csv(log: RunLog, path: str, columns: tuple[str, ...] = RUN_COLUMNS[:11]) -> None:
    """Write ``columns`` of a run log as CSV with a header row, full double precision."""
    data = np.column_stack([log[name] for name in columns])
    np.savetxt(path, data, delimiter=",", header=",".join(columns), comments="", fmt="%.17g")


def read_csv(path: str, control_period: float | None = None) -> RunLog:
    """Read a run log written by :func:`write_csv` (Ts inferred from the time column if omitted)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    columns = {name: np.asarray(data[name], dtype=float) for name in data.dtype.names or ()}
    if control_period is None:
        t = columns["t"]
        control_period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    return RunLog(columns, control_period)
