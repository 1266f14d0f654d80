"""Paper mode of ``servo-sil simulate``: each claim of Sec. 5 beside what this model gives.

Every registered controller runs on both parameter sets (Table 1, Table 2) at two rates: the paper's
fine step (``Ts = h = paper_step``) and the node graph's rate (``Ts = control_period``,
``h = substep``). :func:`paper_comparison` does the computation and returns the run logs, their
metrics and the claim checks; :func:`format_paper_table` and :func:`write_paper_outputs` only
present them, so tests and the plot command reuse the same result.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS, make_controller
from servo_sim.metrics import (
    FIGURES_OF_MERIT,
    GAIN_METRICS,
    METRIC_UNITS,
    PaperClaims,
    gain_unit,
    load_band_width,
    load_claims,
    run_metrics,
)
from servo_sim.parameters import CASES, SimulationSettings, load_plant, load_simulation
from servo_sim.simulation import RunLog, simulate, write_csv
from servo_sim.tables import format_value, markdown_table, with_unit

#: The two laws the paper compares: effort and chattering claims are ASMC against SMC.
ADAPTIVE = "asmc"
CLASSICAL = "smc"
PAPER_CONTROLLERS: tuple[str, ...] = (CLASSICAL, ADAPTIVE)

#: Definitions of "control effort" under which the effort claims are checked.
EFFORT_DEFINITIONS: tuple[str, ...] = ("rms_torque", "mean_abs_torque", "max_abs_torque")

#: Metrics shown in the per-run table (all of ``compute_metrics`` but the sample count).
TABLE_METRICS: tuple[str, ...] = FIGURES_OF_MERIT

ProgressFactory = Callable[[str], Callable[[float], None] | None]
#: What a claim check gives at one rate: the model's figure as text and the verdict (None: a run
#: is missing).
Outcome = tuple[str, bool | None] | None
RunKey = tuple[str, str, str]  # (rate key, case, controller)


@dataclass(frozen=True)
class Rate:
    """A sampling setup: controller period Ts and RK4 sub-step h of the plant."""

    key: str
    title: str
    control_period: float
    substep: float

    @property
    def label(self) -> str:
        """``Ts = ... s, h = ... s``."""
        return f"Ts = {self.control_period:g} s, h = {self.substep:g} s"


def paper_rates(settings: SimulationSettings | None = None) -> tuple[Rate, ...]:
    """The paper's fine step and the node graph's rate, from ``config/simulation.yaml``."""
    settings = settings or load_simulation()
    return (
        Rate("fine", "paper's fine step", settings.paper_step, settings.paper_step),
        Rate("node", "node graph rate", settings.control_period, settings.substep),
    )


@dataclass(frozen=True)
class PaperRun:
    """One closed-loop run of the comparison, its metrics and its wall-clock time."""

    rate: Rate
    case: str
    controller: str
    log: RunLog
    metrics: dict[str, Any]
    wall_time: float

    @property
    def key(self) -> RunKey:
        """``(rate key, case, controller)``."""
        return (self.rate.key, self.case, self.controller)

    @property
    def file_stem(self) -> str:
        """Base name of this run's output files, e.g. ``fine_nominal_asmc``."""
        return f"{self.rate.key}_{self.case}_{self.controller}"


@dataclass(frozen=True)
class ClaimCheck:
    """One claim of the paper for one case and subject, evaluated at every rate.

    ``model[rate]`` is what the model gives (text), ``reproduced[rate]`` the verdict: ``None``
    where it cannot be decided (a run the claim needs is missing, or its window is empty).
    """

    claim: str
    case: str
    subject: str
    paper: str
    model: dict[str, str]
    reproduced: dict[str, bool | None]


@dataclass(frozen=True)
class PaperComparison:
    """Everything the paper mode computed; presentation lives in :func:`format_paper_table`."""

    duration: float
    rates: tuple[Rate, ...]
    cases: tuple[str, ...]
    controllers: tuple[str, ...]
    runs: dict[RunKey, PaperRun]
    claims: tuple[ClaimCheck, ...]
    paper_claims: PaperClaims
    band_width: float

    def run(self, rate: str, case: str, controller: str) -> PaperRun:
        """The run of ``controller`` on ``case`` at rate key ``rate``."""
        return self.runs[(rate, case, controller)]


def run_once(
    rate: Rate,
    case: str,
    controller: str,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    band_width: float | None = None,
) -> PaperRun:
    """Simulate ``controller`` on ``case`` at ``rate`` and compute its metrics."""
    overrides: dict[str, float] = {"control_period": rate.control_period, "substep": rate.substep}
    if duration is not None:
        overrides["duration"] = duration
    settings = load_simulation(overrides)
    reported = [0.0]

    def report(fraction: float) -> None:
        reported[0] = fraction
        if progress is not None:
            progress(fraction)

    start = time.perf_counter()
    law = make_controller(controller, settings.control_period)
    log = simulate(law, load_plant(case), settings, progress=report)
    wall_time = time.perf_counter() - start
    if progress is not None and reported[0] < 1.0:
        progress(1.0)
    return PaperRun(rate, case, controller, log, run_metrics(log, band_width), wall_time)


def _percent(fraction: float) -> str:
    return f"{100.0 * fraction:.1f} %"


def _seconds(value: float | None) -> str:
    return "never" if value is None else f"{value:.4g} s"


def _radians(value: float | None) -> str:
    return "-" if value is None else f"{format_value(value)} rad"


@dataclass(frozen=True)
class TrackingClaim:
    """A claim about one controller's run: a metric, its bound, and how to show the value."""

    claim: str
    paper: str
    metric: str
    holds: Callable[[Any], bool | None]
    show: Callable[[Any], str]


def tracking_claims(claims: PaperClaims) -> tuple[TrackingClaim, ...]:
    """Settling under 0.5 s, max |e1| <= 2.5e-4 rad for t >= 0.5 s, |s| <= eps after 7 ms.

    ``holds`` gives ``None`` where the metric is undefined (no sample in the steady window);
    a settling time or band entry that never happens is a failure.
    """
    return (
        TrackingClaim(
            "settling time (abs(e1) <= bound from then on)",
            f"< {claims.settling_time:g} s",
            "settling_time",
            lambda v: v is not None and v < claims.settling_time,
            _seconds,
        ),
        TrackingClaim(
            f"max abs(e1) for t >= {claims.metrics_start:g} s",
            f"<= {claims.position_error_bound:g} rad",
            "max_abs_position_error",
            lambda v: None if v is None else v <= claims.position_error_bound,
            _radians,
        ),
        TrackingClaim(
            "abs(s) <= eps from then on (time_to_band)",
            f"<= {claims.band_entry_time:g} s",
            "time_to_band",
            lambda v: v is not None and v <= claims.band_entry_time,
            _seconds,
        ),
    )


def _effort_outcome(adaptive: float, classical: float, claimed: float) -> tuple[str, bool]:
    reduction = 1.0 - adaptive / classical
    return f"{_percent(reduction)} ({adaptive:.4g} vs {classical:.4g} N m)", reduction >= claimed


def _chattering_outcome(adaptive: float, classical: float) -> tuple[str, bool]:
    change = _percent(adaptive / classical - 1.0)
    return f"{adaptive:.3g} vs {classical:.3g} N m/s ({change})", adaptive < classical


def evaluate_claims(
    metrics: Mapping[RunKey, Mapping[str, Any]],
    rates: Sequence[Rate],
    cases: Sequence[str],
    controllers: Sequence[str],
    claims: PaperClaims,
) -> tuple[ClaimCheck, ...]:
    """Check each claim of Sec. 5 against the metrics of the runs, at every rate.

    Tracking claims (:func:`tracking_claims`) are checked for every controller; the effort
    claims (under each of :data:`EFFORT_DEFINITIONS`) and the chattering claim compare ASMC with
    SMC and are left out when either is not among ``controllers``. An effort claim counts as
    reproduced when the measured reduction ``1 - ASMC/SMC`` is at least the claimed one. A run
    missing from ``metrics`` gives the verdict ``None``.
    """
    checks: list[ClaimCheck] = []

    def add(
        claim: str,
        case: str,
        subject: str,
        paper: str,
        outcome: Callable[[str], Outcome],
    ) -> None:
        model: dict[str, str] = {}
        verdicts: dict[str, bool | None] = {}
        for rate in rates:
            result = outcome(rate.key)
            model[rate.key], verdicts[rate.key] = ("-", None) if result is None else result
        checks.append(ClaimCheck(claim, case, subject, paper, model, verdicts))

    def pair(rate: str, case: str, name: str) -> tuple[float, float] | None:
        adaptive = metrics.get((rate, case, ADAPTIVE))
        classical = metrics.get((rate, case, CLASSICAL))
        if adaptive is None or classical is None:
            return None
        return adaptive[name], classical[name]

    def tracking(rate: str, case: str, controller: str, spec: TrackingClaim) -> Outcome:
        run = metrics.get((rate, case, controller))
        return None if run is None else (spec.show(run[spec.metric]), spec.holds(run[spec.metric]))

    def effort(rate: str, case: str, definition: str, claimed: float) -> Outcome:
        values = pair(rate, case, definition)
        return None if values is None else _effort_outcome(*values, claimed)

    def chattering(rate: str, case: str) -> Outcome:
        values = pair(rate, case, "torque_variation")
        return None if values is None else _chattering_outcome(*values)

    for case in cases:
        for controller in controllers:
            subject = (
                controller if controller in PAPER_CONTROLLERS else f"{controller} (not in paper)"
            )
            for spec in tracking_claims(claims):
                outcome = partial(tracking, case=case, controller=controller, spec=spec)
                add(spec.claim, case, subject, spec.paper, outcome)
    if ADAPTIVE not in controllers or CLASSICAL not in controllers:
        return tuple(checks)
    subject = f"{ADAPTIVE} vs {CLASSICAL}"
    for case in cases:
        claimed: float | None = getattr(claims, f"effort_reduction_{case}", None)
        if claimed is not None:
            for definition in EFFORT_DEFINITIONS:
                outcome = partial(effort, case=case, definition=definition, claimed=claimed)
                add(
                    f"effort reduction, {definition}",
                    case,
                    subject,
                    f"{_percent(claimed)} lower",
                    outcome,
                )
        outcome = partial(chattering, case=case)
        add("chattering attenuated (torque_variation)", case, subject, "ASMC < SMC", outcome)
    return tuple(checks)


def paper_comparison(
    rates: Sequence[Rate] | None = None,
    cases: Sequence[str] | None = None,
    controllers: Sequence[str] | None = None,
    duration: float | None = None,
    progress: ProgressFactory | None = None,
) -> PaperComparison:
    """Run every controller on every case at every rate and check the paper's claims.

    Parameters
    ----------
    rates : sequence of Rate, optional
        Default :func:`paper_rates` (fine step and node rate).
    cases : sequence of str, optional
        Parameter sets; default every case of ``servo_sim.parameters.CASES``.
    controllers : sequence of str, optional
        Default every controller of ``servo_control.registry.CONTROLLERS``.
    duration : float, optional
        Simulated time, s; ``duration`` of ``config/simulation.yaml`` when omitted.
    progress : callable, optional
        Called with a run label, returns a progress callback for that run (or None).
    """
    rates = tuple(rates or paper_rates())
    cases = tuple(cases or CASES)
    controllers = tuple(controllers or CONTROLLERS)
    if duration is None:
        duration = load_simulation().duration
    band_width = load_band_width()
    runs: dict[RunKey, PaperRun] = {}
    for rate in rates:
        for case in cases:
            for controller in controllers:
                label = f"{rate.key} ({rate.label}) {case} {controller}"
                callback = progress(label) if progress is not None else None
                run = run_once(rate, case, controller, duration, callback, band_width)
                runs[run.key] = run
    paper_claims = load_claims()
    metrics = {key: run.metrics for key, run in runs.items()}
    claims = evaluate_claims(metrics, rates, cases, controllers, paper_claims)
    return PaperComparison(
        duration, rates, cases, controllers, runs, claims, paper_claims, band_width
    )


def _verdict(value: bool | None) -> str:
    return "n/a" if value is None else ("reproduced" if value else "not reproduced")


def format_claims_table(result: PaperComparison) -> str:
    """Markdown table: each claim, what the paper says, and model value and verdict per rate."""
    header = ["claim", "case", "controller", "paper"]
    for rate in result.rates:
        header += [f"model, {rate.key} ({rate.label})", f"verdict, {rate.key}"]
    rows = []
    for c in result.claims:
        row = [c.claim, c.case, c.subject, c.paper]
        for rate in result.rates:
            row += [c.model[rate.key], _verdict(c.reproduced[rate.key])]
        rows.append(row)
    return markdown_table(header, rows)


def format_metrics_table(result: PaperComparison) -> str:
    """Markdown table of every metric of every run, one row per (rate, case, controller)."""
    header = ["rate", "case", "controller", *TABLE_METRICS, "wall time"]
    rows = [
        [run.rate.key, run.case, run.controller]
        + [
            with_unit(run.metrics[name], gain_unit(run.controller))
            if name in GAIN_METRICS
            else run.metrics[name]
            for name in TABLE_METRICS
        ]
        + [f"{run.wall_time:.2f} s"]
        for run in result.runs.values()
    ]
    units = ", ".join(
        f"{name} [{METRIC_UNITS[name]}{', in each cell' if name in GAIN_METRICS else ''}]"
        for name in TABLE_METRICS
    )
    return markdown_table(header, rows) + f"\n\nUnits: {units}."


def format_paper_table(result: PaperComparison) -> str:
    """The paper-mode report: claims table with verdicts, then the metrics of every run."""
    rates = "; ".join(f"{r.key}: {r.title}, {r.label}" for r in result.rates)
    claims = result.paper_claims
    lines = [
        "# Paper claims (Sec. 5) against this model",
        "",
        f"Runs: {len(result.runs)} ({', '.join(result.controllers)} on"
        f" {', '.join(result.cases)}), {result.duration:g} s each. Rates: {rates}."
        f" eps = {result.band_width:g} rad/s.",
        "",
        format_claims_table(result),
        "",
        "Settling time: earliest t after which"
        f" |e1| <= {claims.position_error_bound:g} rad at every sample."
        " time_to_band: earliest t after which |s| <= eps at every sample."
        " Effort reduction = 1 - ASMC/SMC under each effort definition; it counts as reproduced"
        " when it is at least the claimed percentage. The paper defines no effort measure and"
        " reads it off its plots of u(t) (Fig. 7, Fig. 14), whose visible feature is the peak"
        " |u|: max_abs_torque is the likely reading."
        " Chattering: torque_variation = sum |u[k+1] - u[k]| / duration.",
        "",
        "## Metrics of every run",
        "",
        format_metrics_table(result),
    ]
    return "\n".join(lines) + "\n"


def comparison_document(
    result: PaperComparison, csv_names: Mapping[RunKey, str] | None = None
) -> dict[str, Any]:
    """The JSON-ready summary of a comparison (no sample data)."""
    csv_names = csv_names or {}
    return {
        "duration": result.duration,
        "band_width": result.band_width,
        "rates": [
            {
                "key": r.key,
                "title": r.title,
                "control_period": r.control_period,
                "substep": r.substep,
            }
            for r in result.rates
        ],
        "paper_claims": {
            name: getattr(result.paper_claims, name)
            for name in result.paper_claims.__dataclass_fields__
        },
        "runs": [
            {
                "rate": run.rate.key,
                "case": run.case,
                "controller": run.controller,
                "control_period": run.rate.control_period,
                "substep": run.rate.substep,
                "wall_time": run.wall_time,
                "csv": csv_names.get(key),
                "metrics": run.metrics,
                "final_gain_unit": gain_unit(run.controller),
            }
            for key, run in result.runs.items()
        ],
        "claims": [
            {
                "claim": c.claim,
                "case": c.case,
                "subject": c.subject,
                "paper": c.paper,
                "model": c.model,
                "reproduced": c.reproduced,
            }
            for c in result.claims
        ],
    }


def write_paper_outputs(result: PaperComparison, out_dir: str | Path) -> list[Path]:
    """Write ``paper_table.md``, ``paper_metrics.json`` and one gzipped CSV per run (a fine-step
    run is 200,000 rows) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    csv_names: dict[RunKey, str] = {}
    for key, run in result.runs.items():
        path = out / f"{run.file_stem}.csv.gz"
        write_csv(run.log, str(path))
        csv_names[key] = path.name
        written.append(path)
    table = out / "paper_table.md"
    table.write_text(format_paper_table(result))
    metrics = out / "paper_metrics.json"
    metrics.write_text(json.dumps(comparison_document(result, csv_names), indent=2) + "\n")
    return [table, metrics, *written]
