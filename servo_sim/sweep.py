"""Robustness sweep: many plants of the Table A.1 box in one vectorised offline closed loop.

The plants are drawn uniformly, seeded, with every parameter of :class:`PlantParameters` within
``+-spread`` of its Table 1 value (``config/sweep.yaml``: 25 %, the box of Table A.1). One
:class:`PlantParameters` whose fields are numpy arrays holds them all; the plant functions and the
controllers work elementwise, so one Python time loop advances every plant at once. Per sample the
loop is the one of :func:`servo_sim.simulation.simulate`: controller, torque clamp, RK4 sub-steps.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servo_control.base import Controller
from servo_control.registry import make_controller
from servo_sim.metrics import FIGURES_OF_MERIT, compute_metrics, load_band_width, load_claims
from servo_sim.parameters import (
    PlantParameters,
    SimulationSettings,
    build,
    load_parameters,
    load_plant,
    load_simulation,
    spec,
)
from servo_sim.plant import ServoState, advance
from servo_sim.reference import reference
from servo_sim.simulation import initial_state, sample_count, sample_time

#: Metrics summarised per controller (all of ``compute_metrics`` that vary between plants).
SWEEP_METRICS: tuple[str, ...] = FIGURES_OF_MERIT

#: Statistics over the plants of a sweep, in table order.
STATISTICS: tuple[str, ...] = ("p50", "p95", "max")

ProgressFactory = Callable[[str], Callable[[float], None] | None]


@dataclass(frozen=True)
class SweepSettings:
    """Size, seed, box and lateness of a sweep (``config/sweep.yaml``)."""

    samples: float = field(metadata=spec("N, number of plants", "1", minimum=1.0))
    seed: float = field(metadata=spec("seed of the plant draw", "1", minimum=0.0))
    spread: float = field(
        metadata=spec(
            "relative half width of the box around nominal", "1", minimum=0.0, maximum=0.9
        )
    )
    late_fraction: float = field(
        metadata=spec(
            "probability per tick that the plant applies the previous command", "1",
            minimum=0.0, maximum=1.0,
        )
    )  # fmt: skip

    def consistency_problem(self) -> str | None:
        """Why the settings cannot be used (a fractional count or seed), or ``None``."""
        for name in ("samples", "seed"):
            value = getattr(self, name)
            if value != round(value):
                return f"{name} must be a whole number, got {value:g}"
        return None


def load_sweep_settings(overrides: Mapping[str, Any] | None = None) -> SweepSettings:
    """Sweep settings from ``config/sweep.yaml`` with optional overrides."""
    return build(SweepSettings, load_parameters("sweep", overrides=overrides), "config/sweep")


def parameter_box(nominal: PlantParameters, spread: float) -> dict[str, tuple[float, float]]:
    """``(low, high)`` of every plant parameter: nominal ``x (1 -+ spread)`` (ordered if < 0)."""
    box = {}
    for f in dataclasses.fields(PlantParameters):
        value = float(getattr(nominal, f.name))
        low, high = value * (1.0 - spread), value * (1.0 + spread)
        box[f.name] = (min(low, high), max(low, high))
    return box


def draw_plants(
    nominal: PlantParameters, samples: int, spread: float, seed: int
) -> PlantParameters:
    """``samples`` plants uniform over the box, each field an array; reproducible for a seed."""
    rng = np.random.default_rng(seed)
    box = parameter_box(nominal, spread)
    return PlantParameters(
        **{name: rng.uniform(low, high, samples) for name, (low, high) in box.items()}
    )


def plant_at(plants: PlantParameters, index: int) -> PlantParameters:
    """Plant ``index`` of an array-valued :class:`PlantParameters`, as floats."""
    return PlantParameters(
        **{f.name: float(getattr(plants, f.name)[index]) for f in dataclasses.fields(plants)}
    )


def plant_count(plants: PlantParameters) -> int:
    """Number of plants held by an array-valued :class:`PlantParameters`."""
    return int(np.size(plants.inertia))


@dataclass(frozen=True)
class BatchLog:
    """Samples of a vectorised run: ``t`` (steps,) and per-plant traces (steps, plants)."""

    t: np.ndarray
    e1: np.ndarray
    sliding: np.ndarray
    torque: np.ndarray
    gain: np.ndarray
    control_period: float
    elapsed: float


def simulate_batch(
    controller: Controller,
    plants: PlantParameters,
    settings: SimulationSettings,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    late_fraction: float = 0.0,
    seed: int | Sequence[int] = 0,
) -> BatchLog:
    """The sampled closed loop of :func:`~servo_sim.simulation.simulate` for all plants at once.

    With ``late_fraction`` > 0, at each tick and for each plant independently (seeded), the new
    command misses its tick and the plant applies the previous command instead, as the real-time
    node graph does (``late_fraction = 1``: a constant one-period delay). The torque that acted is
    reported to controllers that take it (``observe_applied_torque``), as the simulator's
    ``/joint_states`` effort reports it.
    """
    n = plant_count(plants)
    period = settings.control_period
    substeps = settings.substeps_per_sample
    steps = sample_count(settings.duration if duration is None else duration, period)
    start = initial_state(settings)
    state = ServoState(np.full(n, start.position), np.full(n, start.velocity))
    t = np.array([sample_time(k, period) for k in range(steps)])
    e1, sliding, torque_log, gain = (np.empty((steps, n)) for _ in range(4))
    observe = getattr(controller, "observe_applied_torque", None)
    rng = np.random.default_rng(seed)
    previous = np.zeros(n)  # the last command received; zero torque before the first one
    report_every = max(1, steps // 20)
    begin = time.perf_counter()
    for k in range(steps):
        ref = reference(t[k])
        out = controller.compute(state, ref)
        command = np.clip(
            np.broadcast_to(out.torque, (n,)), -settings.max_torque, settings.max_torque
        )
        applied = command
        if late_fraction > 0.0:
            applied = np.where(rng.random(n) < late_fraction, previous, command)
        previous = command
        if observe is not None:
            observe(applied)
        e1[k] = state.position - ref.position
        sliding[k] = out.sliding
        torque_log[k] = applied
        gain[k] = out.gain
        state = advance(t[k], state, applied, settings.substep, substeps, plants)
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / steps)
    return BatchLog(t, e1, sliding, torque_log, gain, period, time.perf_counter() - begin)


def batch_metrics(log: BatchLog, band_width: float | None = None) -> list[dict[str, Any]]:
    """:func:`~servo_sim.metrics.compute_metrics` of every plant of a batch (diverged: NaN)."""
    claims = load_claims()
    eps = load_band_width() if band_width is None else band_width
    metrics = []
    for i in range(log.e1.shape[1]):
        columns = (log.e1[:, i], log.sliding[:, i], log.torque[:, i], log.gain[:, i])
        if all(np.all(np.isfinite(c)) for c in columns):
            metrics.append(compute_metrics(log.t, *columns, log.control_period, eps, claims))
        else:
            metrics.append({name: math.nan for name in SWEEP_METRICS} | {"diverged": True})
    return metrics


def summarize(metrics: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """p50, p95, max, min of each metric over the plants; ``undefined`` counts None/NaN values.

    ``time_to_band`` and ``settling_time`` are None for a plant that never gets there for good;
    such plants are counted in ``undefined`` and left out of the percentiles.
    """
    summary = {}
    for name in SWEEP_METRICS:
        values = np.array(
            [m[name] if m.get(name) is not None else math.nan for m in metrics], dtype=float
        )
        defined = values[np.isfinite(values)]
        stats: dict[str, Any] = {"undefined": int(len(values) - len(defined))}
        if len(defined):
            stats |= {
                "p50": float(np.percentile(defined, 50)),
                "p95": float(np.percentile(defined, 95)),
                "max": float(np.max(defined)),
                "min": float(np.min(defined)),
            }
        else:
            stats |= {"p50": None, "p95": None, "max": None, "min": None}
        summary[name] = stats
    return summary


@dataclass(frozen=True)
class ControllerSweep:
    """One controller over all plants: per-plant metrics, their summary and the run time."""

    controller: str
    metrics: list[dict[str, Any]]
    summary: dict[str, dict[str, Any]]
    elapsed: float
    log: BatchLog | None


@dataclass(frozen=True)
class SweepResult:
    """A sweep: the plants, the settings used and one :class:`ControllerSweep` per controller."""

    plants: PlantParameters
    box: dict[str, tuple[float, float]]
    settings: SweepSettings
    simulation: SimulationSettings
    duration: float
    runs: dict[str, ControllerSweep]

    def worst_plant(self, controller: str, metric: str = "max_abs_position_error") -> int:
        """Index of the plant with the largest ``metric`` under ``controller`` (NaN first)."""
        values = np.array([m[metric] for m in self.runs[controller].metrics], dtype=float)
        return int(np.argmax(np.where(np.isnan(values), np.inf, values)))

    def to_json(self) -> dict[str, Any]:
        """Plain data: settings, box, plants, summaries and per-plant metrics (JSON ready)."""
        names = [f.name for f in dataclasses.fields(PlantParameters)]
        return {
            "samples": plant_count(self.plants),
            "seed": int(self.settings.seed),
            "spread": self.settings.spread,
            "late_fraction": self.settings.late_fraction,
            "duration": self.duration,
            "control_period": self.simulation.control_period,
            "substep": self.simulation.substep,
            "box": {k: list(v) for k, v in self.box.items()},
            "plants": {k: np.asarray(getattr(self.plants, k)).tolist() for k in names},
            "controllers": {
                name: {
                    "elapsed_s": run.elapsed,
                    "summary": run.summary,
                    "worst_plant": self.worst_plant(name),
                    "per_plant": {
                        metric: [m[metric] for m in run.metrics] for metric in SWEEP_METRICS
                    },
                }
                for name, run in self.runs.items()
            },
        }


def run_sweep(
    controllers: Sequence[str],
    samples: int | None = None,
    seed: int | None = None,
    spread: float | None = None,
    duration: float | None = None,
    late_fraction: float | None = None,
    simulation: SimulationSettings | None = None,
    progress: ProgressFactory | None = None,
    keep_logs: bool = False,
) -> SweepResult:
    """Draw the plants and run every controller over all of them, vectorised (benchmark entry).

    Parameters left ``None`` come from ``config/sweep.yaml`` and ``config/simulation.yaml``; the
    box is centred on Table 1 (``config/plant_nominal.yaml``). ``progress(name)`` may return a
    callback that receives the completed fraction of controller ``name``'s run. The traces
    (``ControllerSweep.log``) are kept only with ``keep_logs``: 1,000 plants x 2 s take 64 MB.
    """
    given = {"samples": samples, "seed": seed, "spread": spread, "late_fraction": late_fraction}
    overrides = {k: v for k, v in given.items() if v is not None}
    settings = load_sweep_settings(overrides)
    simulation = simulation or load_simulation()
    run_duration = simulation.duration if duration is None else duration
    nominal = load_plant("nominal")
    plants = draw_plants(nominal, int(settings.samples), settings.spread, int(settings.seed))
    runs = {}
    for name in controllers:
        controller = make_controller(name, simulation.control_period)
        log = simulate_batch(
            controller,
            plants,
            simulation,
            run_duration,
            progress(name) if progress is not None else None,
            settings.late_fraction,
            (int(settings.seed), 1),  # lateness draws: a stream apart from the plant draw
        )
        metrics = batch_metrics(log)
        runs[name] = ControllerSweep(
            name, metrics, summarize(metrics), log.elapsed, log if keep_logs else None
        )
    return SweepResult(
        plants, parameter_box(nominal, settings.spread), settings, simulation, run_duration, runs
    )
