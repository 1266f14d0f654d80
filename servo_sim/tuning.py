"""Robust tuning: the law's gains with the best worst case over plants of the Table A.1 box.

The search (``docs/discrete-time-control.md``, section 4):

- **Objective**: a statistic over the plants (default ``max``: the worst plant; or ``p99``,
  ``p95``, ``p50``) of max|e1| for t >= 0.5 s, the paper's accuracy figure.
- **Constraints, on every plant**: rms torque <= ``rms_torque_limit``, torque variation <=
  ``torque_variation_limit`` (chattering), the command never reaches the actuator limit (no clamp),
  no diverged plant. The search applies them ``margin`` tighter (5 %), so that plants it never saw
  keep them too; the report judges the full limits. A candidate that breaks one scores ``10 + the
  relative violations``, above any candidate that keeps them all (those score ``log10`` of the
  objective), so the search goes first to the feasible set, then down in it.
- **Search box**: ``config/tune.yaml`` per law, log scale where it spans a decade or more.
- **Optimiser**: SciPy's differential evolution (``best1bin``, Latin hypercube start, the current
  gains as one member of the first generation, no gradient polish), seeded: a seed gives the same
  gains. It stops after ``iterations`` generations, or after ``patience`` generations in which
  the best score improved by less than ``tolerance`` (log10 rad: 0.002 is 0.5 % in max|e1|).
  Each generation is one vectorised evaluation: every candidate x every plant as one array of
  ``candidates x plants`` closed loops, run in chunks by :func:`servo_sim.sweep.sweep_figures`.
- **Judgement**: before and after on the tuning draw and on a fresh draw of another seed.

Every gain goes through the law's own parameter class (``servo_control.registry``), so a candidate
is validated by the same specification as the config files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servo_control.registry import controller_kind
from servo_sim.loop_spec import LoopSpec, resolve_loop
from servo_sim.parameters import (
    ParameterError,
    PlantParameters,
    SimulationSettings,
    build,
    load_parameters,
    replaced,
    spec,
    specs_of,
    whole_number_problem,
)
from servo_sim.sweep import (
    draw_plants,
    load_sweep_settings,
    plant_count,
    plant_take,
    sweep_figures,
)

#: Objectives: the statistic of max|e1| (t >= 0.5 s) over the plants that is minimised.
OBJECTIVES: dict[str, float] = {"max": 100.0, "p99": 99.0, "p95": 95.0, "p50": 50.0}

#: The figure the objective is taken of.
OBJECTIVE_METRIC = "max_abs_position_error"

#: Score of a candidate that breaks a constraint, before its violations are added.
INFEASIBLE = 10.0


@dataclass(frozen=True)
class TuneSettings:
    """Sizes, seeds, limits and optimiser settings of a tuning run (``config/tune.yaml``)."""

    samples: float = field(metadata=spec("N, plants of the tuning draw", "1", minimum=1.0))
    seed: float = field(metadata=spec("seed of the tuning draw", "1", minimum=0.0))
    check_samples: float = field(metadata=spec("plants of the fresh draw", "1", minimum=1.0))
    check_seed: float = field(metadata=spec("seed of the fresh draw", "1", minimum=0.0))
    rms_torque_limit: float = field(
        metadata=spec("largest rms torque allowed on any plant", "N m", positive=True)
    )
    torque_variation_limit: float = field(
        metadata=spec("largest torque variation allowed on any plant", "N m/s", positive=True)
    )
    iterations: float = field(metadata=spec("generations of the optimiser", "1", minimum=1.0))
    population: float = field(
        metadata=spec("candidates per generation per gain searched", "1", minimum=2.0)
    )
    optimiser_seed: float = field(metadata=spec("seed of the optimiser", "1", minimum=0.0))
    margin: float = field(
        metadata=spec(
            "the search keeps every limit x (1 - margin), so that plants it never saw keep the"
            " limits too",
            "1",
            minimum=0.0,
            maximum=0.5,
        )
    )
    tolerance: float = field(
        metadata=spec(
            "an improvement of the best score (log10 rad) smaller than this is none",
            "1",
            positive=True,
        )
    )
    patience: float = field(
        metadata=spec("stop after this many generations without improvement", "1", minimum=1.0)
    )

    def consistency_problem(self) -> str | None:
        """Why the settings cannot be used (a fractional count or seed), or ``None``."""
        counts = ("samples", "seed", "check_samples", "check_seed", "iterations", "population")
        return whole_number_problem(self, (*counts, "optimiser_seed", "patience"))


@dataclass(frozen=True)
class GainRange:
    """Search interval of one gain, in ``unit`` (its law's spec); ``log``: searched uniformly in
    its logarithm."""

    name: str
    low: float
    high: float
    log: bool
    unit: str = ""

    def to_unit(self, value: float) -> float:
        """Optimiser coordinate of a gain value."""
        return math.log10(value) if self.log else value

    def from_unit(self, coordinate: np.ndarray) -> np.ndarray:
        """Gain values of optimiser coordinates."""
        return 10.0**coordinate if self.log else coordinate

    @property
    def bounds(self) -> tuple[float, float]:
        """Optimiser bounds."""
        return (self.to_unit(self.low), self.to_unit(self.high))


def load_tune_settings(overrides: Mapping[str, Any] | None = None) -> TuneSettings:
    """Tuning settings of ``config/tune.yaml`` (the search boxes excluded) with overrides."""
    values = load_parameters("tune", overrides=overrides)
    values.pop("search_box", None)
    return build(TuneSettings, values, "config/tune")


def search_box(
    controller: str,
    gains: Sequence[str] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
) -> list[GainRange]:
    """The search box of a law from ``config/tune.yaml``, checked against the law's specs.

    ``gains`` restricts it to those names (in that order); ``bounds`` replaces or adds the
    interval of some gains (``tune --box NAME=LOW:HIGH``). A bound that the law's specification
    refuses, an inverted interval or a name that is not a gain of the law is a
    :class:`ParameterError`.
    """
    kind = controller_kind(controller)
    boxes = load_parameters("tune").get("search_box") or {}
    box = dict(boxes.get(controller) or {})
    box |= {name: list(interval) for name, interval in (bounds or {}).items()}
    if not box:
        raise ParameterError(f"config/tune.yaml: no search_box for {controller}")
    specs = {s.name: s for s in specs_of(kind.parameter_class)}
    names = list(box) if gains is None else list(gains)
    ranges = []
    for name in names:
        if name not in box:
            raise ParameterError(
                f"{name} is not in the search box of {controller}; choose from {', '.join(box)}"
            )
        if name not in specs:
            known = ", ".join(specs)
            raise ParameterError(f"{name} is not a parameter of {controller}; choose from {known}")
        bounds = box[name]
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise ParameterError(f"config/tune.yaml: {controller}.{name} must be [low, high]")
        low, high = (float(b) for b in bounds)
        problems = [p for b in (low, high) if (p := specs[name].problem(b)) is not None]
        if problems or not low < high:
            reason = "; ".join(problems) or f"low {low:g} must be below high {high:g}"
            raise ParameterError(f"config/tune.yaml: search box of {controller}: {reason}")
        log = low > 0.0 and high / low >= 10.0
        ranges.append(GainRange(name, low, high, log, specs[name].unit))
    return ranges


@dataclass(frozen=True)
class Limits:
    """The constraints every plant must meet."""

    rms_torque: float
    torque_variation: float
    max_torque: float

    def to_json(self) -> dict[str, float]:
        """Plain data."""
        return dataclasses.asdict(self)


def draw_figures(figures: Mapping[str, np.ndarray], limits: Limits) -> dict[str, Any]:
    """What a tuning run reports of one law over one draw of plants (JSON ready)."""
    error = np.asarray(figures[OBJECTIVE_METRIC], dtype=float)
    diverged = np.asarray(figures["diverged"], dtype=bool)
    finite = error[np.isfinite(error)]

    def stat(q: float) -> float | None:
        return float(np.percentile(finite, q)) if len(finite) else None

    def worst(name: str) -> float | None:
        values = np.asarray(figures[name], dtype=float)
        values = values[np.isfinite(values)]
        return float(values.max()) if len(values) else None

    bound = load_parameters("paper_claims")["position_error_bound"]
    clamped = int(np.count_nonzero(np.asarray(figures["max_abs_torque"]) >= limits.max_torque))
    broken = [
        text
        for text, failed in (
            (
                f"rms torque > {limits.rms_torque:g} N m",
                (worst("rms_torque") or 0.0) > limits.rms_torque,
            ),
            (
                f"torque variation > {limits.torque_variation:g} N m/s",
                (worst("torque_variation") or 0.0) > limits.torque_variation,
            ),
            ("clamped", clamped > 0),
            ("diverged", bool(diverged.any())),
        )
        if failed
    ]
    return {
        "constraints_broken": broken,
        "plants": len(error),
        "max_abs_position_error": {k: stat(q) for k, q in OBJECTIVES.items()},
        "plants_within_bound": int(np.count_nonzero(finite <= bound)),
        "worst_rms_torque": worst("rms_torque"),
        "worst_torque_variation": worst("torque_variation"),
        "worst_max_abs_torque": worst("max_abs_torque"),
        "clamped_plants": clamped,
        "diverged_plants": int(np.count_nonzero(diverged)),
    }


def scores(
    figures: Mapping[str, np.ndarray], candidates: int, objective: str, limits: Limits
) -> tuple[np.ndarray, np.ndarray]:
    """Score and objective value of each candidate, figures laid out ``candidate x plant``."""
    q = OBJECTIVES[objective]
    shape = (candidates, -1)
    error = np.asarray(figures[OBJECTIVE_METRIC], dtype=float).reshape(shape)
    diverged = np.asarray(figures["diverged"], dtype=bool).reshape(shape)
    rms = np.asarray(figures["rms_torque"], dtype=float).reshape(shape)
    variation = np.asarray(figures["torque_variation"], dtype=float).reshape(shape)
    peak = np.asarray(figures["max_abs_torque"], dtype=float).reshape(shape)
    with np.errstate(invalid="ignore"):
        value = np.where(diverged.any(axis=1), math.inf, np.percentile(error, q, axis=1))
        violation = (
            np.maximum(0.0, np.nanmax(rms, axis=1) / limits.rms_torque - 1.0)
            + np.maximum(0.0, np.nanmax(variation, axis=1) / limits.torque_variation - 1.0)
            + np.mean(peak >= limits.max_torque, axis=1)
            + np.mean(diverged, axis=1)
        )
    violation = np.nan_to_num(violation, nan=1.0)
    feasible = (violation == 0.0) & np.isfinite(value) & (value > 0.0)
    safe = np.where(feasible, value, 1.0)
    return np.where(feasible, np.log10(safe), INFEASIBLE + violation), value


@dataclass
class Evaluator:
    """Scores a whole generation of candidates with one vectorised run over the plants."""

    controller: str
    ranges: list[GainRange]
    base: Any  # the law's parameter instance the candidates change
    plants: PlantParameters
    simulation: SimulationSettings
    objective: str
    limits: Limits
    duration: float | None = None
    chunk: int = 4096
    evaluations: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)

    def gains_of(self, coordinates: np.ndarray) -> dict[str, np.ndarray]:
        """Gain values (one array per gain, one value per candidate) of optimiser coordinates."""
        x = np.atleast_2d(np.asarray(coordinates, dtype=float).T).T  # (gains, candidates)
        return {
            r.name: np.asarray(r.from_unit(x[i]), dtype=float) for i, r in enumerate(self.ranges)
        }

    def figures(self, gains: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Figures of every candidate x plant (candidate-major), validated candidates only."""
        kind = controller_kind(self.controller)
        count = len(next(iter(gains.values())))
        for c in range(count):  # every candidate passes the law's own specification
            replaced(self.base, {k: float(v[c]) for k, v in gains.items()}, "candidate")
        n = plant_count(self.plants)
        plants = plant_take(self.plants, np.tile(np.arange(n), count))
        per_element = {k: np.repeat(v, n) for k, v in gains.items()}

        def make(start: int, stop: int) -> Any:
            chunk = {k: v[start:stop] for k, v in per_element.items()}
            return kind.factory(
                dataclasses.replace(self.base, **chunk), self.simulation.control_period
            )

        self.evaluations += count
        return sweep_figures(make, plants, self.simulation, self.duration, self.chunk)

    def __call__(self, coordinates: np.ndarray) -> np.ndarray:
        """Scores of a generation: ``coordinates`` is (gains, candidates), SciPy's layout."""
        gains = self.gains_of(coordinates)
        score, _ = scores(
            self.figures(gains), len(next(iter(gains.values()))), self.objective, self.limits
        )
        return score


@dataclass(frozen=True)
class TuneResult:
    """A tuning run: settings, the gains before and after, and their figures on both draws."""

    controller: str
    objective: str
    limits: Limits
    ranges: list[GainRange]
    settings: TuneSettings
    simulation: SimulationSettings
    duration: float
    spread: float
    before: dict[str, float]
    after: dict[str, float]
    figures: dict[str, dict[str, dict[str, Any]]]  # "before"/"after" -> "tuning"/"fresh" -> report
    per_plant: dict[str, dict[str, dict[str, np.ndarray]]]
    history: list[dict[str, Any]]
    evaluations: int
    elapsed: float
    stalled: bool
    message: str

    def to_json(self) -> dict[str, Any]:
        """Plain data (per-plant figures left out: they are in the plot)."""
        return {
            "controller": self.controller,
            "objective": f"{self.objective} over the plants of max|e1| for t >= 0.5 s, rad",
            "constraints": {
                "rms_torque_max": self.limits.rms_torque,
                "torque_variation_max": self.limits.torque_variation,
                "no_clamp_below": self.limits.max_torque,
                "no_diverged_plant": True,
                "searched_with_margin": self.settings.margin,
            },
            "search_box": {
                r.name: {
                    "low": r.low,
                    "high": r.high,
                    "unit": r.unit,
                    "scale": "log" if r.log else "linear",
                }
                for r in self.ranges
            },
            "settings": dataclasses.asdict(self.settings),
            "control_period": self.simulation.control_period,
            "substep": self.simulation.substep,
            "duration": self.duration,
            "spread": self.spread,
            "before": self.before,
            "after": self.after,
            "figures": self.figures,
            "history": self.history,
            "evaluations": self.evaluations,
            "elapsed_s": self.elapsed,
            "stopped_without_improvement": self.stalled,
            "message": self.message,
        }


def tune(
    controller: str,
    objective: str = "max",
    overrides: Mapping[str, Any] | None = None,
    searched: Sequence[str] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    duration: float | None = None,
    spread: float | None = None,
    loop: LoopSpec | None = None,
    chunk: int = 4096,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> TuneResult:
    """Search the gains of ``controller`` for the best worst case over the box (module docstring).

    Parameters
    ----------
    controller : str
        A registered law (``smc``, ``asmc``, ``dsmc``).
    objective : str
        One of :data:`OBJECTIVES`.
    overrides : mapping, optional
        Overrides of ``config/tune.yaml`` (samples, seeds, limits, iterations, population).
    searched : sequence of str, optional
        The gains searched (default: the whole search box of the law).
    bounds : mapping, optional
        Search intervals that replace or add to the law's box in ``config/tune.yaml``.
    duration, spread : float, optional
        Simulated time per plant (default: the loop's) and box half width (config/sweep.yaml).
    loop : LoopSpec, optional
        The plant the box is centred on, the settings, and the law's starting parameters (a
        ``--params-file``, ``--set``): the starting point of the search and the "before" of the
        report (:func:`servo_sim.loop_spec.resolve_loop`; default: config/ and Table 1).
    progress : callable, optional
        Called after each generation with a dict (generation, best score, best objective, ...).
    """
    from scipy.optimize import differential_evolution

    if objective not in OBJECTIVES:
        raise ParameterError(
            f"unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}"
        )
    settings = load_tune_settings(overrides)
    if loop is None:
        loop = resolve_loop("nominal", [controller])
    if controller not in loop.laws:
        raise ParameterError(f"{controller}: not a law of the loop ({', '.join(loop.laws)})")
    base: Any = loop.laws[controller]
    ranges = search_box(controller, searched, bounds)
    simulation = loop.settings
    run_duration = simulation.duration if duration is None else duration
    spread = load_sweep_settings({} if spread is None else {"spread": spread}).spread
    limits = Limits(
        settings.rms_torque_limit, settings.torque_variation_limit, simulation.max_torque
    )
    keep = 1.0 - settings.margin
    searched_limits = Limits(
        limits.rms_torque * keep, limits.torque_variation * keep, limits.max_torque * keep
    )
    nominal = loop.plant
    draws = {
        "tuning": draw_plants(nominal, int(settings.samples), spread, int(settings.seed)),
        "fresh": draw_plants(
            nominal, int(settings.check_samples), spread, int(settings.check_seed)
        ),
    }
    evaluator = Evaluator(
        controller,
        ranges,
        base,
        draws["tuning"],
        simulation,
        objective,
        searched_limits,
        run_duration,
        chunk,
    )
    before = {r.name: float(getattr(base, r.name)) for r in ranges}
    x0 = [min(max(r.to_unit(before[r.name]), r.bounds[0]), r.bounds[1]) for r in ranges]
    begin = time.perf_counter()
    generation = 0
    record = (math.inf, 0)  # best score that counted as an improvement, and its generation

    def callback(intermediate_result: Any) -> bool:  # SciPy passes it by this name
        intermediate = intermediate_result
        nonlocal generation, record
        generation += 1
        if intermediate.fun < record[0] - settings.tolerance:
            record = (float(intermediate.fun), generation)
        best = evaluator.gains_of(np.asarray(intermediate.x)[:, None])
        entry = {
            "generation": generation,
            "score": float(intermediate.fun),
            "feasible": bool(intermediate.fun < INFEASIBLE),
            "objective": 10.0 ** float(intermediate.fun) if intermediate.fun < INFEASIBLE else None,
            "gains": {k: float(v[0]) for k, v in best.items()},
            "evaluations": evaluator.evaluations,
            "elapsed_s": time.perf_counter() - begin,
        }
        evaluator.history.append(entry)
        if progress is not None:
            progress(entry | {"iterations": int(settings.iterations)})
        return generation - record[1] >= settings.patience  # True stops the search

    found = differential_evolution(
        evaluator,
        [r.bounds for r in ranges],
        maxiter=int(settings.iterations),
        popsize=int(settings.population),
        rng=int(settings.optimiser_seed),
        polish=False,
        tol=0.0,
        atol=0.0,
        init="latinhypercube",
        x0=x0,
        updating="deferred",
        vectorized=True,
        callback=callback,
    )
    after = {k: float(v[0]) for k, v in evaluator.gains_of(np.asarray(found.x)[:, None]).items()}
    figures: dict[str, dict[str, dict[str, Any]]] = {"before": {}, "after": {}}
    per_plant: dict[str, dict[str, dict[str, np.ndarray]]] = {"before": {}, "after": {}}
    for label, values in (("before", before), ("after", after)):
        for draw, plants in draws.items():
            judge = dataclasses.replace(evaluator, plants=plants)
            result = judge.figures({k: np.array([v]) for k, v in values.items()})
            figures[label][draw] = draw_figures(result, limits)
            per_plant[label][draw] = result
    stalled = generation < int(settings.iterations)
    message = (
        f"stopped after {generation} generations: no improvement over the last"
        f" {int(settings.patience)}"
        if stalled
        else f"{generation} generations, the maximum"
    )
    return TuneResult(
        controller,
        objective,
        limits,
        ranges,
        settings,
        simulation,
        run_duration,
        spread,
        before,
        after,
        figures,
        per_plant,
        evaluator.history,
        evaluator.evaluations,
        time.perf_counter() - begin,
        stalled,
        message,
    )
