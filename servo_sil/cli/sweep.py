"""``servo-sil sweep``: robustness of each controller over plants drawn from the Table A.1 box."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil.analysis.progress import format_value, markdown_table, progress_printer
from servo_sil.cli.arguments import (
    add_draw_arguments,
    add_loop_arguments,
    fraction,
    loop_from_args,
    positive_int,
    spread_fraction,
)
from servo_sil.cli.stopping import (
    StopRequestedError,
    WorkSignals,
    check_writable,
    signal_name,
)
from servo_sil.memory import require_memory
from servo_sim.loop_spec import PLANT, LoopSpec
from servo_sim.metrics import load_claims, metric_units
from servo_sim.sweep import (
    STATISTICS,
    SWEEP_METRICS,
    SweepResult,
    load_sweep_settings,
    plant_count,
    run_sweep,
    sweep_memory_bytes,
)
from servo_sim.tables import with_unit

#: Metrics drawn in the figure: (metric, axis label, logarithmic axis).
PLOTTED: tuple[tuple[str, str, bool], ...] = (
    ("max_abs_position_error", "max |e1| for t >= {start:g} s (rad)", True),
    ("rms_torque", "rms torque (N m)", False),
    ("torque_variation", "torque variation (N m/s)", True),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sweep``; the defaults of N, seed, spread come from ``config/sweep.yaml``."""
    parser.add_argument(
        "--controller",
        action="append",
        choices=sorted(CONTROLLERS),
        help="controller to sweep; repeat for several (default: all registered)",
    )
    add_draw_arguments(parser, "the draw", default="config/sweep.yaml")
    parser.add_argument(
        "--spread",
        type=spread_fraction,
        help="relative half width of the box around Table 1 (default: config/sweep.yaml)",
    )
    parser.add_argument(
        "--late-fraction",
        type=fraction,
        help="probability per tick that the new command is late and the plant applies the previous"
        " one (default: config/sweep.yaml)",
    )
    parser.add_argument(
        "--chunk",
        type=positive_int,
        help="plants run at once; bounds the memory whatever N (default: config/sweep.yaml)",
    )
    add_loop_arguments(parser, changes=False)
    parser.add_argument("--out", metavar="DIR", help="write sweep.md, sweep.json and sweep.png")


def summary_rows(result: SweepResult) -> list[list[Any]]:
    """Rows ``metric, unit, then p50/p95/max of every controller`` for the summary table."""
    rows = []
    laws = {name: metric_units(name) for name in result.runs}
    for metric in SWEEP_METRICS:
        units = {law[metric] for law in laws.values()}
        mixed = len(units) > 1  # a gain of laws whose K differ in unit: the unit in each cell
        row: list[Any] = [metric, "in each cell" if mixed else units.pop()]
        for name, run in result.runs.items():
            stats = run.summary[metric]
            unit = laws[name][metric]
            row += [with_unit(stats[s], unit) if mixed else stats[s] for s in STATISTICS]
        rows.append(row)
    return rows


def undefined_lines(result: SweepResult) -> list[str]:
    """One line per metric a controller leaves undefined on some plants (never reached)."""
    return [
        f"- {name}: {metric} undefined (never reached for good) on"
        f" {run.summary[metric]['undefined']} plants; percentiles are over the others."
        for name, run in result.runs.items()
        for metric in SWEEP_METRICS
        if run.summary[metric]["undefined"]
    ]


def box_centre(loop: LoopSpec) -> str:
    """What the box is centred on: ``Table 1`` (nominal), ``Table 2`` (perturbed), with the
    plant values that ``--set`` changed."""
    table = {"nominal": "Table 1", "perturbed": "Table 2"}.get(loop.case, loop.case)
    changed = [d.label for d in loop.differences if d.group == PLANT]
    return table + (f" with {', '.join(changed)}" if changed else "")


def format_summary(result: SweepResult, centre: str = "Table 1") -> str:
    """Heading lines and the Markdown table of a sweep (its box centred on ``centre``)."""
    names = list(result.runs)
    header = ["metric", "unit"] + [f"{n} {s}" for n in names for s in STATISTICS]
    sim = result.simulation
    lines = [
        f"Sweep of {plant_count(result.plants)} plants (seed {int(result.settings.seed)},"
        f" every parameter within +-{100 * result.settings.spread:g} % of {centre}),"
        f" Ts = {sim.control_period:g} s, h = {sim.substep:g} s, {result.duration:g} s each,"
        f" late-command fraction {result.settings.late_fraction:g}.",
        "",
        markdown_table(header, summary_rows(result)),
        "",
        *undefined_lines(result),
    ]
    for name, run in result.runs.items():
        worst = result.worst_plant(name)
        params = ", ".join(
            f"{k} = {format_value(float(getattr(result.plants, k)[worst]))}" for k in result.box
        )
        error = float(run.metrics["max_abs_position_error"][worst])
        lines.append(
            f"- {name}: worst max|e1| {format_value(error)} rad on plant {worst} ({params});"
            f" {run.elapsed:.2f} s for the vectorised run."
        )
    return "\n".join(lines)


def draw_distribution(ax: Any, values: Any, **style: Any) -> None:
    """The empirical distribution over the plants of ``values`` (NaN, no figure, left out)."""
    import numpy as np

    finite = np.sort(np.asarray(values, dtype=float))
    finite = finite[np.isfinite(finite)]
    ax.step(finite, np.arange(1, len(finite) + 1) / max(1, len(finite)), where="post", **style)


def finish_distribution(
    ax: Any, xlabel: str, log_scale: bool, limit: float | None = None, text: str = ""
) -> None:
    """Scale, labels and grid of a distribution panel, and a dotted line at ``limit`` (a bound
    or constraint) named ``text`` beside it, on its left near the right edge."""
    if log_scale:
        ax.set_xscale("log")
    if limit is not None:
        ax.axvline(limit, color="k", linestyle=":", linewidth=0.9)
        where = ax.transAxes.inverted().transform(ax.transData.transform((limit, 0.0)))[0]
        ax.text(
            limit,
            0.02,
            "\n".join(f" {line} " for line in text.split("\n")),
            transform=ax.get_xaxis_transform(),
            fontsize=7,
            ha="right" if where > 0.75 else "left",
            va="bottom",
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of plants")
    ax.grid(True, which="both", alpha=0.3)


def save_distributions(fig: Any, title: str, path: Path) -> None:
    """The curves' legend in one row below the panels (inside, it would hide some curve), the
    title, and the figure written."""
    import matplotlib.pyplot as plt

    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.06, 1.0, 1.0))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_plot(result: SweepResult, path: Path, centre: str = "Table 1") -> None:
    """Empirical distribution over the plants of max|e1|, rms torque and torque variation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    claims = load_claims()
    bound = claims.position_error_bound
    fig, axes = plt.subplots(1, len(PLOTTED), figsize=(5.0 * len(PLOTTED), 4.0))
    for ax, (metric, label, log_scale) in zip(axes, PLOTTED, strict=True):
        for name, run in result.runs.items():
            kind = CONTROLLERS[name]
            draw_distribution(ax, run.metrics[metric], label=kind.title, color=kind.color)
        xlabel = label.format(start=claims.metrics_start)
        if metric == "max_abs_position_error":
            finish_distribution(ax, xlabel, log_scale, bound, f"paper's bound\n{bound:g} rad")
        else:
            finish_distribution(ax, xlabel, log_scale)
    title = (
        f"{plant_count(result.plants)} plants within"
        f" +-{100 * result.settings.spread:g} % of {centre},"
        f" Ts = {result.simulation.control_period * 1e3:g} ms"
    )
    save_distributions(fig, title, path)


def check_memory(samples: int | None, controllers: int) -> None:
    """Refuse a sweep whose results alone would not fit in the memory this machine has free (the
    run itself works in chunks of plants: its memory does not grow with N)."""
    n = samples if samples is not None else int(load_sweep_settings().samples)
    require_memory(
        sweep_memory_bytes(n, controllers),
        f"the results of {n} plants x {controllers} controller(s)",
        "use fewer --samples",
    )


def run(args: argparse.Namespace) -> int:
    """Run the sweep, print the table, and write the files when ``--out`` is given.

    ``--out`` is checked before the work; a stop signal (Ctrl-C, SIGTERM) ends the sweep after
    the controllers already finished, which are printed and written as a partial sweep.
    """
    controllers = args.controller or list(CONTROLLERS)
    check_memory(args.samples, len(controllers))
    loop = loop_from_args(args, controllers)
    out = check_writable(Path(args.out), "--out") if args.out else None
    start = time.perf_counter()
    result: SweepResult | None = None
    stopped: StopRequestedError | None = None
    with WorkSignals() as signals:
        try:
            for name in controllers:  # one at a time: what finished is kept on a stop
                part = run_sweep(
                    [name],
                    samples=args.samples,
                    seed=args.seed,
                    spread=args.spread,
                    late_fraction=args.late_fraction,
                    progress=lambda name: progress_printer(f"sweep {name}"),
                    chunk=args.chunk,
                    loop=loop,
                )
                runs = part.runs if result is None else {**result.runs, **part.runs}
                result = dataclasses.replace(part, runs=runs)
        except StopRequestedError as stop:
            stopped = stop
        signals.writing()
        finished = list(result.runs) if result is not None else []
        left = [name for name in controllers if name not in finished]
        if stopped is not None:
            kept = f"kept: {', '.join(finished)}" if finished else "nothing finished to keep"
            print(
                f"sweep: stopped by {signal_name(stopped.signum)} during {left[0]}"
                f" ({len(finished)} of {len(controllers)} controllers finished; {kept})",
                file=sys.stderr,
                flush=True,
            )
        if result is None:
            return stopped.status if stopped is not None else 0
        text = format_summary(result, box_centre(loop))
        if stopped is not None:
            text = (
                f"Partial sweep, stopped by {signal_name(stopped.signum)}: {', '.join(finished)}"
                f" finished, {', '.join(left)} not run.\n\n{text}"
            )
        print(text)
        print(f"total {time.perf_counter() - start:.2f} s (draw, runs and metrics)")
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "sweep.md").write_text(f"# Robustness sweep\n\n{text}\n")
            document = {**result.to_json(), "partial": stopped is not None}
            (out / "sweep.json").write_text(json.dumps(document, indent=1) + "\n")
            write_plot(result, out / "sweep.png", box_centre(loop))
            print(f"written: {out / 'sweep.md'}, {out / 'sweep.json'}, {out / 'sweep.png'}")
        sys.stdout.flush()
    return signals.status or 0
