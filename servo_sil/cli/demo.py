"""``servo-sil demo``: the main job. SIL runs of every controller on both parameter sets, each
recorded to a bag, then the paper-style figures and one summary table."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.analysis.progress import format_value, markdown_table
from servo_sil.cli.arguments import positive_float
from servo_sil.cli.run import (
    add_domain_arguments,
    add_layout_argument,
    percentiles_ms,
    run_domain_id,
    summary_table,
)
from servo_sil.cli.stopping import (
    StopRequestedError,
    WorkSignals,
    check_writable,
    signal_name,
    stop_signal_of,
)
from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun, default_root, resolve
from servo_sim.parameters import CASES

DEMO_NAME = "demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``demo``."""
    parser.add_argument(
        "--controllers",
        nargs="+",
        choices=sorted(CONTROLLERS),
        default=list(CONTROLLERS),
        help="controllers (default: all)",
    )
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    parser.add_argument(
        "--duration", type=positive_float, help="simulated time per run, s (config: 2 s)"
    )
    parser.add_argument("--clock", choices=interfaces.CLOCK_MODES, default="lockstep")
    add_layout_argument(parser)
    add_domain_arguments(parser)
    parser.add_argument(
        "--name", default=DEMO_NAME, help="bags go to bags/NAME/, figures and logs to runs/NAME/"
    )


def run(args: argparse.Namespace) -> int:
    """Run, record, plot and summarise.

    Every run's options are checked before the first starts. A stop signal (Ctrl-C, SIGTERM)
    stops the run under way (its bag finalised) and no other starts; the finished runs are kept
    and their figures and table written, and the demo exits with 128 + the signal number.
    """
    bags = default_root("bags") / args.name
    runs_root = default_root("runs") / args.name
    domain = run_domain_id(args)
    planned = [  # resolved (checked) before the first run starts
        resolve(
            GraphRun(
                controller=controller,
                case=case,
                duration=args.duration,
                clock_mode=args.clock,
                name=f"{controller}_{case}",
                layout=args.layout,
                domain_id=domain,
                namespace=args.namespace,
                runs_root=runs_root,
                bags_root=bags,
                overwrite=True,  # the demo replaces its own earlier runs (it says so below)
            )
        )
        for case in args.cases
        for controller in args.controllers
    ]
    for folder in (bags, runs_root):
        if folder.exists():
            print(f"replacing the previous {folder}")
            shutil.rmtree(folder)
    check_writable(runs_root / "figures", "--name")
    outcomes: list[tuple[str, str, RunOutcome]] = []
    stopped: int | None = None
    with WorkSignals() as signals:
        try:
            for run_spec in planned:
                print(f"\n== {run_spec.controller} on {run_spec.case} parameters ==")
                outcome = launch(run_spec)
                print(summary_table(outcome))
                for failure in outcome.failures:
                    print(f"FAILED: {failure}")
                outcomes.append((run_spec.controller, run_spec.case, outcome))
                if (signum := stop_signal_of(outcome.status)) is not None:
                    raise StopRequestedError(signum)
        except StopRequestedError as stop:
            stopped = stop.signum
        signals.writing()
        finished = [(c, k, o) for c, k, o in outcomes if o.status == 0]
        if stopped is not None:
            left = len(planned) - len(finished)
            names = ", ".join(f"{c} {k}" for c, k, _ in finished) or "none"
            print(
                f"\ndemo: stopped by {signal_name(stopped)}: {len(finished)} of {len(planned)}"
                f" runs finished and kept ({names}); {left} not finished"
            )
        recorded = [o.bag for _, _, o in finished if o.bag is not None]
        metrics = figures_and_metrics(recorded, runs_root / "figures")
        print("\n" + demo_table(outcomes, metrics))
        print(f"\nbags: {bags}/   figures and metrics: {runs_root / 'figures'}/")
    if stopped is not None or signals.status is not None:
        return 128 + (stopped or signals.first or 0)
    failed = [f"{c} {k}" for c, k, o in outcomes if o.status != 0 or o.messages_lost]
    if failed:
        print(f"FAILED runs: {', '.join(failed)}")
        return 1
    return 0


def figures_and_metrics(bags: list[Path], out: Path) -> dict[Path, dict[str, Any]]:
    """Plot the recorded runs per case and write metrics.md/json; metrics by bag."""
    if not bags:
        return {}
    from servo_sil.analysis.plots import plot_runs
    from servo_sil.analysis.report import run_metrics_of, write_metrics
    from servo_sil.analysis.runs import load_run

    runs = [load_run(bag) for bag in bags]
    figures = plot_runs(runs, out)
    write_metrics(runs, out)
    print(f"{len(figures)} figures written to {out}/")
    return {bag: run_metrics_of(loaded) for bag, loaded in zip(bags, runs, strict=True)}


def demo_table(
    outcomes: list[tuple[str, str, RunOutcome]], metrics: dict[Path, dict[str, Any]]
) -> str:
    """One row per run: speed and timing of the graph, recording, and the control metrics."""
    rows = []
    for controller, case, outcome in outcomes:
        stats = outcome.statistics
        m = metrics.get(outcome.bag, {}) if outcome.bag is not None else {}
        share = None if stats is None else stats.on_time_share
        rows.append(
            (
                controller,
                case,
                "ok" if outcome.status == 0 else f"status {outcome.status}",
                None if stats is None else stats.real_time_factor,
                None if share is None else f"{100.0 * share:.1f} %",
                percentiles_ms(None if stats is None else stats.command_latency),
                outcome.messages_lost,
                m.get("max_abs_position_error"),
                m.get("rms_torque"),
                m.get("torque_variation"),
                m.get("time_to_band"),
            )
        )
    header = (
        "controller",
        "case",
        "run",
        "RTF (x)",
        "commands on time",
        "latency p50/p99/max (ms)",
        "msgs lost",
        "max abs e1 (rad)",
        "rms torque (N m)",
        "torque variation (N m/s)",
        "time to band (s)",
    )
    return markdown_table(header, [[format_value(v) for v in row] for row in rows])
