"""``servo-sil tune``: a law's gains with the best worst case over the Table A.1 box.

Writes ``<out>/<controller>_tuned.yaml`` (a parameter file for ``--params-file``), ``tune.md``,
``tune.json`` and ``tune.png`` (before vs after on the tuning draw and on a fresh draw). Nothing is
written into ``config/``: the paper's constants stay the paper's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS, controller_kind
from servo_sil.analysis.progress import format_value, markdown_table
from servo_sil.cli.arguments import (
    add_draw_arguments,
    add_loop_arguments,
    loop_from_args,
    non_negative_int,
    positive_float,
    positive_int,
)
from servo_sil.cli.stopping import (
    StopRequestedError,
    WorkSignals,
    check_writable,
    signal_name,
)
from servo_sil.errors import SilError
from servo_sil.graph.params_file import write_params_file
from servo_sil.graph.spec import default_root
from servo_sim.loop_spec import LoopSpec
from servo_sim.metrics import load_claims
from servo_sim.parameters import ParameterError, config_dir
from servo_sim.tuning import OBJECTIVES, TuneResult, tune

#: ``--quick``: a small run (smoke tests, the benchmark's quick mode).
QUICK = {"samples": 100, "check_samples": 100, "iterations": 3, "population": 4}

#: Command-line option -> config/tune.yaml setting.
SETTING_OPTIONS: dict[str, str] = {
    "samples": "samples",
    "seed": "seed",
    "check_samples": "check_samples",
    "check_seed": "check_seed",
    "max_rms_torque": "rms_torque_limit",
    "max_torque_variation": "torque_variation_limit",
    "iterations": "iterations",
    "population": "population",
    "optimiser_seed": "optimiser_seed",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``tune``; the defaults come from ``config/tune.yaml``."""
    parser.add_argument("--controller", required=True, choices=sorted(CONTROLLERS))
    parser.add_argument(
        "--objective",
        choices=list(OBJECTIVES),
        default="max",
        help="statistic of max|e1| (t >= 0.5 s) over the plants that is minimised (default: max,"
        " the worst plant)",
    )
    add_draw_arguments(parser, "the tuning draw")
    add_draw_arguments(parser, "the fresh draw", prefix="check-")
    parser.add_argument(
        "--max-rms-torque", type=positive_float, help="rms torque limit on every plant, N m"
    )
    parser.add_argument(
        "--max-torque-variation",
        type=positive_float,
        help="torque variation limit on every plant, N m/s",
    )
    parser.add_argument("--iterations", type=positive_int, help="generations of the optimiser")
    parser.add_argument(
        "--population", type=positive_int, help="candidates per generation per gain (>= 2)"
    )
    parser.add_argument("--optimiser-seed", type=non_negative_int, help="seed of the optimiser")
    parser.add_argument(
        "--gain",
        action="append",
        metavar="NAME",
        help="search only this gain (repeat; default: the law's whole box in config/tune.yaml)",
    )
    parser.add_argument(
        "--box",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="search interval of a gain, replacing config/tune.yaml's (repeat)",
    )
    parser.add_argument("--spread", type=positive_float, help="box half width (config: 0.25)")
    parser.add_argument(
        "--quick", action="store_true", help="a small run: 100 plants, 3 generations"
    )
    add_loop_arguments(parser, changes=False)
    parser.add_argument("--out", metavar="DIR", help="output folder (default: runs/tune)")


def tune_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """config/tune.yaml overrides of the command line (``--quick`` first, options win)."""
    values: dict[str, Any] = dict(QUICK) if args.quick else {}
    for option, setting in SETTING_OPTIONS.items():
        value = getattr(args, option)
        if value is not None:
            values[setting] = value
    return values


def parse_box(items: list[str]) -> dict[str, tuple[float, float]]:
    """``NAME=LOW:HIGH`` items as intervals; a malformed one is a clear error."""
    bounds = {}
    for item in items:
        name, _, interval = item.partition("=")
        low, sep, high = interval.partition(":")
        try:
            if not (name and sep):
                raise ValueError
            bounds[name] = (float(low), float(high))
        except ValueError:
            raise SilError(
                f"--box {item!r}: expected NAME=LOW:HIGH, e.g. surface_slope=5:500"
            ) from None
    return bounds


def figure_rows(result: TuneResult) -> list[list[Any]]:
    """Rows of the before/after table: one per figure, columns before/after x tuning/fresh."""
    columns = [(label, draw) for draw in ("tuning", "fresh") for label in ("before", "after")]

    def cell(label: str, draw: str, key: str, sub: str | None = None) -> Any:
        value = result.figures[label][draw][key]
        return value[sub] if sub is not None else value

    rows: list[list[Any]] = []
    for stat in OBJECTIVES:
        rows.append(
            [f"max abs e1 {stat} (rad)"]
            + [cell(*c, "max_abs_position_error", stat) for c in columns]
        )
    bound = load_claims().position_error_bound
    labels = {
        "plants_within_bound": f"plants with max abs e1 <= {bound:g} rad",
        "worst_rms_torque": "worst rms torque (N m)",
        "worst_torque_variation": "worst torque variation (N m/s)",
        "worst_max_abs_torque": "worst max abs torque (N m)",
        "clamped_plants": "plants clamped",
        "diverged_plants": "plants diverged",
    }
    for key, label in labels.items():
        rows.append([label] + [cell(*c, key) for c in columns])
    return rows


def verdict(result: TuneResult) -> str:
    """Whether the tuned gains meet every constraint on every plant of both draws."""
    broken = {
        f"{draw} draw: {', '.join(result.figures['after'][draw]['constraints_broken'])}"
        for draw in ("tuning", "fresh")
        if result.figures["after"][draw]["constraints_broken"]
    }
    if not broken:
        return "Constraints: met on every plant of both draws."
    return (
        "Constraints: **not met** by the best gains found ("
        + "; ".join(sorted(broken))
        + "); widen the search box or the limits, or run more generations."
    )


def report_text(result: TuneResult, params_path: Path, centre: str = "Table 1") -> str:
    """The Markdown report: objective, constraints, search box, gains, figures, verdict (the
    box of plants centred on ``centre``)."""
    s = result.settings
    lim = result.limits
    tuning, fresh = result.figures["after"]["tuning"], result.figures["after"]["fresh"]
    sim = result.simulation
    lines = [
        f"{result.controller} tuned over the Table A.1 box (every plant parameter within"
        f" +-{100 * result.spread:g} % of {centre}), Ts = {sim.control_period:g} s,"
        f" h = {sim.substep:g} s, {result.duration:g} s per plant.",
        "",
        f"- Objective: minimise the **{result.objective}** over the plants of max|e1| for"
        " t >= 0.5 s.",
        f"- Constraints on every plant: rms torque <= {lim.rms_torque:g} N m, torque variation"
        f" <= {lim.torque_variation:g} N m/s, |u| below the {lim.max_torque:g} N m clamp, no"
        f" divergence (searched {100 * s.margin:g} % tighter, judged at the limits).",
        f"- Tuning draw: {int(s.samples)} plants, seed {int(s.seed)}; fresh draw:"
        f" {int(s.check_samples)} plants, seed {int(s.check_seed)} (never seen by the optimiser).",
        f"- Optimiser: SciPy differential evolution, {int(s.iterations)} generations of"
        f" {int(s.population)} x {len(result.ranges)} candidates at most, seed"
        f" {int(s.optimiser_seed)}; {result.message}; {result.evaluations} candidates x"
        f" {int(s.samples)} plants in {result.elapsed:.1f} s.",
        "",
        markdown_table(
            ("gain", "unit", "search box", "scale", "before", "after"),
            [
                (
                    r.name,
                    r.unit,
                    f"[{r.low:g}, {r.high:g}]",
                    "log" if r.log else "linear",
                    result.before[r.name],
                    result.after[r.name],
                )
                for r in result.ranges
            ],
        ),
        "",
        markdown_table(
            (
                "figure",
                "before, tuning draw",
                "after, tuning draw",
                "before, fresh draw",
                "after, fresh draw",
            ),
            figure_rows(result),
        ),
        "",
        verdict(result),
        f"After: worst max|e1| {format_value(tuning['max_abs_position_error']['max'])} rad on the"
        f" tuning draw, {format_value(fresh['max_abs_position_error']['max'])} rad on the fresh"
        f" draw ({fresh['plants_within_bound']} of {fresh['plants']} plants within"
        f" {load_claims().position_error_bound:g} rad).",
        f"Parameter file: {params_path} (use it with --params-file; config/ is unchanged).",
    ]
    return "\n".join(lines)


def write_plot(result: TuneResult, path: Path) -> None:
    """Distributions over the plants before vs after, on both draws, with the limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from servo_sil.cli.sweep import (
        PLOTTED,
        draw_distribution,
        finish_distribution,
        save_distributions,
    )

    claims = load_claims()
    limits = {
        "max_abs_position_error": (claims.position_error_bound, "paper's bound", "rad"),
        "rms_torque": (result.limits.rms_torque, "limit", "N m"),
        "torque_variation": (result.limits.torque_variation, "limit", "N m/s"),
    }
    # Before in grey, after in the law's colour of every other figure.
    colours = {"before": "0.55", "after": controller_kind(result.controller).color}
    fig, axes = plt.subplots(1, len(PLOTTED), figsize=(5.0 * len(PLOTTED), 4.2))
    for ax, (metric, label, log_scale) in zip(axes, PLOTTED, strict=True):
        for name, colour in colours.items():
            for draw, style in (("tuning", "-"), ("fresh", "--")):
                draw_distribution(
                    ax,
                    result.per_plant[name][draw][metric],
                    color=colour,
                    linestyle=style,
                    label=f"{name}, {draw} draw",
                )
        value, text, unit = limits[metric]
        xlabel = label.format(start=claims.metrics_start)
        finish_distribution(ax, xlabel, log_scale, value, f"{text}\n{value:g} {unit}")
    s = result.settings
    title = (
        f"{result.controller} before vs after tuning ({result.objective} of max|e1|):"
        f" {int(s.samples)} tuning plants (seed {int(s.seed)}), {int(s.check_samples)} fresh"
        f" (seed {int(s.check_seed)}), +-{100 * result.spread:g} % box,"
        f" Ts = {result.simulation.control_period * 1e3:g} ms"
    )
    save_distributions(fig, title, path)


def progress_line(entry: dict[str, Any]) -> None:
    """One line per generation on stderr."""
    best = "infeasible" if entry["objective"] is None else f"{entry['objective']:.4g} rad"
    gains = ", ".join(f"{k} {v:.4g}" for k, v in entry["gains"].items())
    print(
        f"  tune: generation {entry['generation']}/{entry['iterations']}: best {best} ({gains});"
        f" {entry['evaluations']} candidates, {entry['elapsed_s']:.1f} s",
        file=sys.stderr,
        flush=True,
    )


def run(args: argparse.Namespace) -> int:
    """Tune, print the report, write the parameter file, report and plot.

    ``--out`` is checked (created, written to) before the search; a stop signal (Ctrl-C,
    SIGTERM) ends it after the last finished generation, whose best gains are kept in
    ``<controller>_partial.yaml`` (not checked on fresh plants) with the history so far.
    """
    out = Path(args.out) if args.out else default_root("runs") / "tune"
    try:
        where, config = out.resolve(), config_dir().resolve()
    except (OSError, ValueError) as error:
        raise SilError(f"--out {args.out!r}: not a usable folder ({error})") from None
    if where == config or config in where.parents:
        raise SilError(f"--out {out}: tuned gains never go into config/; choose another folder")
    loop = loop_from_args(args, [args.controller])
    bounds = parse_box(args.box)
    check_writable(out, "--out")
    history: list[dict[str, Any]] = []

    def progress(entry: dict[str, Any]) -> None:
        history.append(entry)
        progress_line(entry)

    with WorkSignals() as signals:
        try:
            result = tune(
                args.controller,
                args.objective,
                overrides=tune_overrides(args),
                searched=args.gain,
                bounds=bounds,
                spread=args.spread,
                loop=loop,
                progress=progress,
            )
        except ValueError as error:  # a setting SciPy refuses (e.g. too small a population)
            if isinstance(error, ParameterError):
                raise
            raise SilError(f"the optimiser refused the settings: {error}") from None
        except StopRequestedError as stop:
            signals.writing()
            return keep_partial(args.controller, out, history, stop)
        signals.writing()
        return write_results(args, out, result, loop, signals.status or 0)


def write_results(
    args: argparse.Namespace, out: Path, result: TuneResult, loop: LoopSpec, status: int
) -> int:
    """Write the tuned parameter file, report, JSON and plot; print the report."""
    params_path = out / f"{args.controller}_tuned.yaml"
    from servo_sil.cli.sweep import box_centre

    text = report_text(result, params_path, box_centre(loop))
    worst = result.figures["after"]["fresh"]["max_abs_position_error"]["max"]
    header = (
        f"Tuned by servo-sil tune --controller {args.controller} --objective {args.objective}:"
        f" worst max|e1| {format_value(worst)}"
        f" rad on a fresh draw of {int(result.settings.check_samples)} plants.\n"
        "Not the paper's constants; use with --params-file. Report: tune.md in this folder."
    )
    out.mkdir(parents=True, exist_ok=True)
    write_params_file({args.controller: result.after}, params_path, header)
    (out / "tune.md").write_text(f"# Robust tuning of {args.controller}\n\n{text}\n")
    (out / "tune.json").write_text(json.dumps(result.to_json(), indent=1) + "\n")
    write_plot(result, out / "tune.png")
    print(text)
    print(f"written: {params_path}, {out / 'tune.md'}, {out / 'tune.json'}, {out / 'tune.png'}")
    return status


def keep_partial(
    controller: str, out: Path, history: list[dict[str, Any]], stop: StopRequestedError
) -> int:
    """After a stop: say how far the search got and keep its best gains and history."""
    name = signal_name(stop.signum)
    if not history:
        print(f"tune: stopped by {name} before the first generation ended; nothing to keep",
              file=sys.stderr)  # fmt: skip
        return stop.status
    last = history[-1]
    best = "infeasible" if last["objective"] is None else f"{last['objective']:.4g} rad"
    path = out / f"{controller}_partial.yaml"
    header = (
        f"Partial servo-sil tune --controller {controller}: stopped by {name} after generation"
        f" {last['generation']} of {last['iterations']}, best {best} on the tuning plants.\n"
        "Not checked on fresh plants; not the paper's constants."
    )
    write_params_file({controller: last["gains"]}, path, header)
    history_path = out / "tune_partial.json"
    document = {"controller": controller, "stopped_by": name, "partial": True,
                "generations": history}  # fmt: skip
    history_path.write_text(json.dumps(document, indent=1) + "\n")
    print(
        f"tune: stopped by {name} after generation {last['generation']}/{last['iterations']};"
        f" best so far {best}; kept: {path} (not checked on fresh plants), {history_path}",
        file=sys.stderr,
    )
    return stop.status
