"""``servo-sil simulate``: the pure core's closed loop, offline, with CSV/JSON output."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from servo_control.registry import CONTROLLERS
from servo_sil.analysis.progress import markdown_table, progress_printer
from servo_sil.analysis.report import changes_report, changes_table
from servo_sil.cli.arguments import add_loop_arguments, loop_from_args
from servo_sil.memory import require_memory
from servo_sim.metrics import gain_unit, metric_units, run_metrics
from servo_sim.parameters import CASES, load_simulation
from servo_sim.schedule import active_at_end
from servo_sim.simulation import simulate, write_csv


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``simulate``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="asmc")
    add_loop_arguments(parser)
    parser.add_argument("--csv", metavar="PATH", help="write one row per control sample")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    parser.add_argument(
        "--paper",
        action="store_true",
        help="run both controllers on both parameter sets at the paper's fine step and at 1 kHz,"
        " and print each claim of the paper beside what the model gives",
    )
    parser.add_argument("--out", metavar="DIR", help="with --paper: where the table and plots go")


def check_log_memory(duration: float, control_period: float, runs: int = 1) -> None:
    """Refuse a run whose in-memory log (one row of ``RUN_COLUMNS`` per sample) would not fit."""
    from servo_sim.simulation import RUN_COLUMNS

    samples = duration / control_period + 1
    require_memory(
        runs * samples * len(RUN_COLUMNS) * 8.0,
        f"{samples:.3g} samples ({duration:g} s at Ts = {control_period:g} s)"
        + (f" for each of {runs} runs" if runs > 1 else ""),
        "shorten --duration or lengthen --control-period",
    )


def run_paper(args: argparse.Namespace) -> int:
    """``simulate --paper [--out DIR] [--duration S] [--json]``: claims table, metrics, and with
    ``--out`` the data and the paper's figures (every controller on the same axes) per rate."""
    from servo_sim.paper import (
        comparison_document,
        format_paper_table,
        paper_comparison,
        write_paper_outputs,
    )

    ignored = [
        opt
        for opt, value in (
            ("--control-period", args.control_period),
            ("--substep", args.substep),
            ("--csv", args.csv),
            ("--set-at", args.set_at or None),
            ("--switch-at", args.switch_at),
            ("--standby", args.standby or None),
            ("--params-file", args.params_file),
            ("--set", args.set or None),
        )
        if value is not None
    ]
    if ignored:
        print(
            f"simulate --paper: {', '.join(ignored)} ignored (the paper mode runs both rates of"
            " config/simulation.yaml)",
            file=sys.stderr,
        )
    fine = load_simulation().paper_step
    check_log_memory(
        args.duration or load_simulation().duration, fine, runs=len(CASES) * len(CONTROLLERS)
    )
    result = paper_comparison(
        duration=args.duration, progress=lambda label: progress_printer(label, sys.stderr)
    )
    if args.json:
        json.dump(comparison_document(result), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_paper_table(result))
    if args.out:
        from servo_sil.analysis.plots import plot_runs
        from servo_sil.analysis.runs import loaded_from_log

        out = Path(args.out)
        written = write_paper_outputs(result, out)
        for rate in {run.rate.key for run in result.runs.values()}:
            runs = [
                loaded_from_log(run.log, run.controller, run.case, out / f"{run.file_stem}.csv.gz")
                for run in result.runs.values()
                if run.rate.key == rate
            ]
            print(f"simulate --paper: plotting the {rate} runs", file=sys.stderr)
            written += plot_runs(runs, out / "figures" / rate)
        print(f"simulate --paper: wrote {len(written)} files to {out}/", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run one offline simulation (or the paper comparison) and report it."""
    if args.paper:
        return run_paper(args)
    loop = loop_from_args(args, [args.controller, *args.standby])
    settings = loop.settings
    check_log_memory(settings.duration, settings.control_period)
    controllers = loop.make_controllers()
    log = simulate(
        controllers[0], loop.plant, settings, schedule=loop.schedule, standby=controllers[1:]
    )
    if args.csv:
        write_csv(log, args.csv)
    metrics = run_metrics(log)
    changes = changes_report(log, log.changes)
    law = active_at_end(args.controller, log.changes)
    if args.json:
        document = {
            "controller": args.controller,
            "case": args.case,
            **metrics,
            "final_gain_unit": gain_unit(law),
        }
        if changes:
            document["changes"] = changes
        json.dump(document, sys.stdout)
        sys.stdout.write("\n")
    else:
        title = f"{args.controller} on {args.case} parameters, Ts = {settings.control_period:g} s,"
        print(f"{title} h = {settings.substep:g} s, {log.duration:g} s simulated")
        for difference in loop.differences:
            print(f"differs from config/: {difference.label}")
        units = metric_units(law)
        rows = [(k, v, units.get(k, "")) for k, v in metrics.items()]
        print(markdown_table(("metric", "value", "unit"), rows))
        if changes:
            print("\nparameter changes (recovery: back within the paper's |e1| bound):")
            print(changes_table(changes))
        if args.csv:
            print(f"samples written to {args.csv}")
    return 0
