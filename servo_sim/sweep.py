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
from servo_control.registry import controller_kind
from servo_sim.loop_spec import LoopSpec, resolve_loop
from servo_sim.metrics import (
    FIGURES_OF_MERIT,
    PaperClaims,
    gain_unit,
    load_band_width,
    load_claims,
)
from servo_sim.numerics import Samples
from servo_sim.parameters import (
    ParameterError,
    ParameterSpec,
    PlantParameters,
    SimulationSettings,
    build,
    load_parameters,
    spec,
    specs_of,
    whole_number_problem,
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
            "probability per tick that the plant applies the previous command",
            "1",
            minimum=0.0,
            maximum=1.0,
        )
    )
    chunk: float = field(
        metadata=spec("plants run at once (bounds the memory of a sweep)", "1", minimum=1.0)
    )

    def consistency_problem(self) -> str | None:
        """Why the settings cannot be used (a fractional count or seed), or ``None``."""
        return whole_number_problem(self, ("samples", "seed", "chunk"))


def load_sweep_settings(overrides: Mapping[str, Any] | None = None) -> SweepSettings:
    """Sweep settings from ``config/sweep.yaml`` with optional overrides."""
    return build(SweepSettings, load_parameters("sweep", overrides=overrides), "config/sweep")


def swept_specs() -> list[ParameterSpec]:
    """The plant parameters the sweep varies, in the order of the seeded draw (``sweep_slot``)."""
    swept = [s for s in specs_of(PlantParameters) if s.sweep_slot is not None]
    return sorted(swept, key=lambda s: int(s.sweep_slot or 0))


def parameter_box(nominal: PlantParameters, spread: float) -> dict[str, tuple[float, float]]:
    """``(low, high)`` of every swept plant parameter: nominal ``x (1 -+ spread)`` (ordered if
    < 0), or ``+-spread * sweep_scale`` around a nominal 0 (a :class:`ParameterError` if the
    field has no ``sweep_scale``: the sweep would never vary it)."""
    box = {}
    for spec_ in swept_specs():
        value = float(getattr(nominal, spec_.name))
        if value == 0.0:
            if spec_.sweep_scale <= 0.0:
                raise ParameterError(
                    f"{spec_.name}: nominal 0 {spec_.unit} and no sweep_scale, so the sweep"
                    " cannot vary it; give its field a sweep_scale (servo_sim/parameters.py)"
                )
            low, high = -spread * spec_.sweep_scale, spread * spec_.sweep_scale
        else:
            low, high = value * (1.0 - spread), value * (1.0 + spread)
        box[spec_.name] = (min(low, high), max(low, high))
    return box


def draw_plants(
    nominal: PlantParameters, samples: int, spread: float, seed: int
) -> PlantParameters:
    """``samples`` plants uniform over the box, each field an array; reproducible for a seed.

    The swept fields are drawn in ``sweep_slot`` order from one seeded stream, so a field added
    with the next slot leaves the plants an older seed draws as they were; a field the sweep does
    not vary keeps its nominal value in every plant.
    """
    rng = np.random.default_rng(seed)
    box = parameter_box(nominal, spread)
    # Each field an array: the model's functions are elementwise (servo_sim.numerics.Value).
    fields: dict[str, Any] = {
        f.name: np.full(samples, float(getattr(nominal, f.name)))
        for f in dataclasses.fields(PlantParameters)
    }
    fields.update({name: rng.uniform(low, high, samples) for name, (low, high) in box.items()})
    return PlantParameters(**fields)


def plant_at(plants: PlantParameters, index: int) -> PlantParameters:
    """Plant ``index`` of an array-valued :class:`PlantParameters`, as floats."""
    return PlantParameters(
        **{f.name: float(getattr(plants, f.name)[index]) for f in dataclasses.fields(plants)}
    )


def plant_count(plants: PlantParameters) -> int:
    """Number of plants held by an array-valued :class:`PlantParameters`."""
    return int(np.size(plants.inertia))


def plant_slice(plants: PlantParameters, start: int, stop: int) -> PlantParameters:
    """Plants ``start`` to ``stop - 1`` of an array-valued :class:`PlantParameters` (views)."""
    return PlantParameters(
        **{f.name: getattr(plants, f.name)[start:stop] for f in dataclasses.fields(plants)}
    )


def plant_take(plants: PlantParameters, indices: np.ndarray) -> PlantParameters:
    """The plants at ``indices`` (repeats allowed: one copy per candidate of a tuning run)."""
    return PlantParameters(
        **{f.name: np.asarray(getattr(plants, f.name))[indices] for f in dataclasses.fields(plants)}
    )


#: Ticks of lateness drawn at once per plant (any value gives the same draws; it bounds memory).
LATE_BLOCK = 500


class LateCommands:
    """Which ticks each plant applies the previous command, drawn per plant, seeded.

    Plant ``i`` has its own stream ``default_rng([*seed, i])``, so a plant's draws do not depend on
    how the plants are split into chunks, nor on how many plants are swept.
    """

    def __init__(self, fraction: float, seed: Sequence[int], first: int, count: int) -> None:
        self.fraction = fraction
        self.streams = [np.random.default_rng([*seed, first + i]) for i in range(count)]
        self.block = np.empty((0, count), dtype=bool)
        self.block_start = 0

    def late(self, k: int) -> np.ndarray:
        """Per plant: is the command of tick ``k`` late? (ticks are asked for in order)"""
        row = k - self.block_start
        if row >= len(self.block):
            draws = np.column_stack([stream.random(LATE_BLOCK) for stream in self.streams])
            self.block, self.block_start, row = draws < self.fraction, k, 0
        late: np.ndarray = self.block[row]
        return late


#: ``record(k, e1, sliding, applied_torque, gain)``, each per plant (typed as every quantity of
#: the vectorised path: ``Samples``, servo_sim.numerics).
Recorder = Callable[[int, Samples, Samples, np.ndarray, Samples], None]


def closed_loop(
    controller: Controller[Samples],
    plants: PlantParameters,
    settings: SimulationSettings,
    steps: int,
    record: Recorder,
    late: LateCommands | None = None,
    progress: Callable[[int], None] | None = None,
) -> None:
    """The sampled loop of :func:`~servo_sim.simulation.simulate` for every plant at once.

    Calls ``record(k, e1, sliding, applied_torque, gain)`` at every sample and ``progress(k + 1)``
    after it. With ``late``, a plant whose command is late applies the previous command (zero
    before the first); the torque that acted is reported to the controller
    (``observe_applied_torque``), as the simulator's ``/joint_states`` effort reports it.
    """
    n = plant_count(plants)
    period = settings.control_period
    substeps = settings.substeps_per_sample
    start = initial_state(settings)
    state = ServoState(np.full(n, start.position), np.full(n, start.velocity))
    observe = getattr(controller, "observe_applied_torque", None)
    previous = np.zeros(n)  # the last command received; zero torque before the first one
    for k in range(steps):
        t = sample_time(k, period)
        ref = reference(t)
        out = controller.compute(state, ref)
        command = np.clip(
            np.broadcast_to(out.torque, (n,)), -settings.max_torque, settings.max_torque
        )
        applied = command
        if late is not None:
            applied = np.where(late.late(k), previous, command)
        previous = command
        if observe is not None:
            observe(applied)
        record(k, state.position - ref.position, out.sliding, applied, out.gain)
        state = advance(t, state, applied, settings.substep, substeps, plants)
        if progress is not None:
            progress(k + 1)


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


def every_twentieth(steps: int, progress: Callable[[float], None] | None) -> Callable[[int], None]:
    """A per-sample callback that reports the completed fraction about every 5 %."""
    report_every = max(1, steps // 20)

    def report(done: int) -> None:
        if progress is not None and done % report_every == 0:
            progress(done / steps)

    return report


def simulate_batch(
    controller: Controller[Samples],
    plants: PlantParameters,
    settings: SimulationSettings,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    late_fraction: float = 0.0,
    seed: Sequence[int] = (0,),
) -> BatchLog:
    """:func:`closed_loop` keeping every trace: 32 bytes per plant and sample, for small batches.

    With ``late_fraction`` > 0, at each tick and for each plant independently (stream
    ``[*seed, plant index]``), the new command misses its tick and the plant applies the previous
    command instead, as the real-time node graph does (``late_fraction = 1``: a constant
    one-period delay). :func:`sweep_figures` gives the figures of merit without the traces.
    """
    n = plant_count(plants)
    period = settings.control_period
    steps = sample_count(settings.duration if duration is None else duration, period)
    t = np.array([sample_time(k, period) for k in range(steps)])
    e1, sliding, torque, gain = (np.empty((steps, n)) for _ in range(4))

    def record(k: int, e: Samples, s: Samples, u: np.ndarray, g: Samples) -> None:
        e1[k], sliding[k], torque[k], gain[k] = e, s, u, g

    late = LateCommands(late_fraction, seed, 0, n) if late_fraction > 0.0 else None
    begin = time.perf_counter()
    closed_loop(controller, plants, settings, steps, record, late, every_twentieth(steps, progress))
    return BatchLog(t, e1, sliding, torque, gain, period, time.perf_counter() - begin)


class MetricStream:
    """:func:`~servo_sim.metrics.compute_metrics` of many plants, accumulated sample by sample.

    Memory is a few arrays of one value per plant, whatever the duration. A plant whose e1, s, u
    or gain is ever non-finite is marked diverged and all its figures are NaN; a figure that is
    undefined (``time_to_band`` or ``settling_time`` never reached for good, steady-state figures
    of a run shorter than ``metrics_start``) is NaN too.
    """

    def __init__(
        self,
        n: int,
        steps: int,
        control_period: float,
        band_width: float | None = None,
        claims: PaperClaims | None = None,
    ) -> None:
        self.claims = claims or load_claims()
        self.eps = load_band_width() if band_width is None else band_width
        self.steps = steps
        self.control_period = control_period
        self.steady_samples = 0
        zeros = np.zeros(n)
        self.max_e1, self.max_s, self.within = zeros.copy(), zeros.copy(), zeros.copy()
        self.sum_u2, self.sum_abs_u, self.max_u, self.sum_du = (zeros.copy() for _ in range(4))
        self.probe, self.previous_u, self.final_gain = zeros.copy(), zeros.copy(), zeros.copy()
        self.outside_band = np.full(n, -1)  # last sample with |s| > eps
        self.unsettled = np.full(n, -1)  # last sample with |e1| > the claimed bound

    def add(self, k: int, e1: Samples, s: Samples, u: np.ndarray, gain: Samples) -> None:
        """Take sample ``k`` (in order from 0) of every plant."""
        abs_e1, abs_s, abs_u = np.abs(e1), np.abs(s), np.abs(u)
        self.probe += e1 + s + u + gain  # non-finite for good once any of them is
        in_band = abs_s <= self.eps
        self.outside_band = np.where(in_band, self.outside_band, k)
        self.unsettled = np.where(abs_e1 <= self.claims.position_error_bound, self.unsettled, k)
        if sample_time(k, self.control_period) >= self.claims.metrics_start:
            self.steady_samples += 1
            np.maximum(self.max_e1, abs_e1, out=self.max_e1)
            np.maximum(self.max_s, abs_s, out=self.max_s)
            self.within += in_band
        self.sum_u2 += u * u
        self.sum_abs_u += abs_u
        np.maximum(self.max_u, abs_u, out=self.max_u)
        if k > 0:
            self.sum_du += np.abs(u - self.previous_u)
        self.previous_u = u
        if k == self.steps - 1:
            self.final_gain = self.final_gain + gain

    def figures(self) -> dict[str, np.ndarray]:
        """Every figure of :data:`SWEEP_METRICS` per plant, and ``diverged`` (bool)."""
        steps, period = self.steps, self.control_period
        duration = steps * period
        undefined = np.full_like(self.max_e1, math.nan)

        def reached_after(last_failing: np.ndarray) -> np.ndarray:
            return np.where(last_failing == steps - 1, math.nan, (last_failing + 1) * period)

        steady = self.steady_samples > 0
        figures = {
            "max_abs_position_error": self.max_e1 if steady else undefined,
            "max_abs_sliding": self.max_s if steady else undefined,
            "fraction_within_band": self.within / self.steady_samples if steady else undefined,
            "time_to_band": reached_after(self.outside_band),
            "settling_time": reached_after(self.unsettled),
            "rms_torque": np.sqrt(self.sum_u2 / steps),
            "mean_abs_torque": self.sum_abs_u / steps,
            "max_abs_torque": self.max_u.copy(),
            "torque_variation": self.sum_du / duration,
            "final_gain": self.final_gain,
        }
        diverged = ~np.isfinite(self.probe)
        return {
            name: np.where(diverged, math.nan, np.asarray(values, dtype=float))
            for name, values in figures.items()
        } | {"diverged": diverged}


def batch_metrics(log: BatchLog, band_width: float | None = None) -> dict[str, np.ndarray]:
    """:class:`MetricStream` figures of every plant of a batch with traces (diverged: NaN)."""
    stream = MetricStream(log.e1.shape[1], len(log.t), log.control_period, band_width)
    for k in range(len(log.t)):
        stream.add(k, log.e1[k], log.sliding[k], log.torque[k], log.gain[k])
    return stream.figures()


#: Bytes of a sweep's result per plant and controller: the figures, ``diverged``, slack.
RESULT_BYTES_PER_PLANT = 8 * (len(FIGURES_OF_MERIT) + 4)


def sweep_memory_bytes(samples: int, controllers: int) -> int:
    """Memory a sweep's results take (the plants, every figure of every controller), bytes.

    The working set of the run itself is bounded by the chunk size and does not grow with N.
    """
    plant_fields = len(dataclasses.fields(PlantParameters))
    return samples * (8 * plant_fields + controllers * RESULT_BYTES_PER_PLANT)


def sweep_figures(
    make: Callable[[int, int], Controller[Samples]],
    plants: PlantParameters,
    settings: SimulationSettings,
    duration: float | None = None,
    chunk: int = 4096,
    late_fraction: float = 0.0,
    seed: Sequence[int] = (0,),
    progress: Callable[[float], None] | None = None,
) -> dict[str, np.ndarray]:
    """Figures of merit of every plant, run ``chunk`` plants at a time with no trace kept.

    ``make(start, stop)`` builds a fresh controller for plants ``start`` to ``stop - 1`` (arrays
    of gains may differ per plant). Memory is bounded by ``chunk`` whatever the number of plants
    and the duration; the figures equal one unchunked run's, lateness included (its draws are per
    plant). ``progress`` receives the completed fraction of the whole run about every 5 %.
    """
    n = plant_count(plants)
    period = settings.control_period
    steps = sample_count(settings.duration if duration is None else duration, period)
    total = n * steps
    report_every = max(1, total // 20)
    reported = 0
    results: dict[str, np.ndarray] = {}
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        stream = MetricStream(stop - start, steps, period)
        late = LateCommands(late_fraction, seed, start, stop - start) if late_fraction else None

        def tick(done: int, start: int = start, stop: int = stop) -> None:
            nonlocal reported
            work = start * steps + done * (stop - start)
            if progress is not None and work - reported >= report_every:
                reported = work
                progress(work / total)

        closed_loop(
            make(start, stop),
            plant_slice(plants, start, stop),
            settings,
            steps,
            stream.add,
            late,
            tick,
        )
        for name, values in stream.figures().items():
            if name not in results:
                results[name] = np.empty(n, dtype=values.dtype)
            results[name][start:stop] = values
    if progress is not None and reported < total:
        progress(1.0)
    return results


def summarize(metrics: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """p50, p95, max, min of each metric over the plants; ``undefined`` counts NaN values.

    ``time_to_band`` and ``settling_time`` are NaN for a plant that never gets there for good, as
    is every figure of a diverged plant; such plants are counted in ``undefined`` and left out of
    the percentiles.
    """
    summary = {}
    for name in SWEEP_METRICS:
        values = np.asarray(metrics[name], dtype=float)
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


def json_values(values: np.ndarray) -> list[float | None]:
    """A float array as a JSON-ready list, NaN as None."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float)]


@dataclass(frozen=True)
class ControllerSweep:
    """One controller over all plants: per-plant figures (arrays), their summary, the run time."""

    controller: str
    metrics: dict[str, np.ndarray]
    summary: dict[str, dict[str, Any]]
    elapsed: float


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
        values = np.asarray(self.runs[controller].metrics[metric], dtype=float)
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
                    "final_gain_unit": gain_unit(name),
                    "summary": run.summary,
                    "worst_plant": self.worst_plant(name),
                    "diverged": int(np.count_nonzero(run.metrics["diverged"])),
                    "per_plant": {
                        metric: json_values(run.metrics[metric]) for metric in SWEEP_METRICS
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
    progress: ProgressFactory | None = None,
    chunk: int | None = None,
    loop: LoopSpec | None = None,
) -> SweepResult:
    """Draw the plants and run every controller over all of them, vectorised (benchmark entry).

    Parameters left ``None`` come from ``config/sweep.yaml``; the box is centred on ``loop``'s
    plant, the loop runs with its settings and each law with its parameters (``--set``,
    ``--params-file``: :func:`servo_sim.loop_spec.resolve_loop`); without ``loop``, on Table 1
    and the laws of ``config/``. ``progress(name)`` may return a callback that receives the
    completed fraction of controller ``name``'s run. The plants are run ``chunk`` at a time
    (``config/sweep.yaml``), so memory does not grow with their number beyond
    :func:`sweep_memory_bytes`.
    """
    given = {
        "samples": samples,
        "seed": seed,
        "spread": spread,
        "late_fraction": late_fraction,
        "chunk": chunk,
    }
    settings = load_sweep_settings({k: v for k, v in given.items() if v is not None})
    if loop is None:
        loop = resolve_loop("nominal", controllers)
    missing = [name for name in controllers if name not in loop.laws]
    if missing:
        laws = ", ".join(loop.laws)
        raise ParameterError(f"{', '.join(missing)}: not a law of the loop ({laws})")
    simulation = loop.settings
    run_duration = simulation.duration if duration is None else duration
    nominal = loop.plant
    plants = draw_plants(nominal, int(settings.samples), settings.spread, int(settings.seed))
    runs = {}
    for name in controllers:
        params = loop.laws[name]
        factory = controller_kind(name).factory
        begin = time.perf_counter()
        metrics = sweep_figures(
            lambda _start, _stop, p=params, make=factory: make(p, simulation.control_period),  # type: ignore[misc]
            plants,
            simulation,
            run_duration,
            int(settings.chunk),
            settings.late_fraction,
            (int(settings.seed), 1),  # lateness draws: a stream apart from the plant draw
            progress(name) if progress is not None else None,
        )
        runs[name] = ControllerSweep(name, metrics, summarize(metrics), time.perf_counter() - begin)
    return SweepResult(
        plants, parameter_box(nominal, settings.spread), settings, simulation, run_duration, runs
    )
