"""``servo-sil simulate``: the pure core's closed loop, offline, with CSV/JSON output."""

from __future__ import annotations

import argparse
import json
import sys

from servo_control.registry import CONTROLLERS, make_controller
from servo_sil.progress import markdown_table
from servo_sim.metrics import METRIC_UNITS, run_metrics
from servo_sim.parameters import CASES, load_plant, load_simulation
from servo_sim.simulation import simulate, write_csv


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``simulate``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="asmc")
    parser.add_argument("--case", choices=sorted(CASES), default="nominal")
    parser.add_argument("--duration", type=float, help="simulated time, s (config: 2 s)")
    parser.add_argument("--control-period", type=float, help="Ts, s (config: 1e-3)")
    parser.add_argument("--substep", type=float, help="RK4 step h, s; Ts/h integer (default: Ts)")
    parser.add_argument("--csv", metavar="PATH", help="write one row per control sample")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    parser.add_argument(
        "--paper",
        action="store_true",
        help="run both controllers on both parameter sets at the paper's fine step and at 1 kHz,"
        " and print each claim of the paper beside what the model gives",
    )
    parser.add_argument("--out", metavar="DIR", help="with --paper: where the table and plots go")


def settings_from_args(args: argparse.Namespace):  # -> SimulationSettings
    """Simulation settings of config/simulation.yaml with the command-line overrides."""
    overrides: dict[str, float] = {}
    if args.duration is not None:
        overrides["duration"] = args.duration
    if args.control_period is not None:
        overrides["control_period"] = args.control_period
        overrides.setdefault("substep", args.control_period)
    if args.substep is not None:
        overrides["substep"] = args.substep
    return load_simulation(overrides)


def run(args: argparse.Namespace) -> int:
    """Run one offline simulation (or the paper comparison) and report it."""
    if args.paper:
        from servo_sim.paper import run_paper_command

        return run_paper_command(args)
    settings = settings_from_args(args)
    controller = make_controller(args.controller, settings.control_period)
    log = simulate(controller, load_plant(args.case), settings)
    if args.csv:
        write_csv(log, args.csv)
    metrics = run_metrics(log)
    if args.json:
        json.dump({"controller": args.controller, "case": args.case, **metrics}, sys.stdout)
        sys.stdout.write("\n")
    else:
        title = f"{args.controller} on {args.case} parameters, Ts = {settings.control_period:g} s,"
        print(f"{title} h = {settings.substep:g} s, {log.duration:g} s simulated")
        rows = [(k, v, METRIC_UNITS.get(k, "")) for k, v in metrics.items()]
        print(markdown_table(("metric", "value", "unit"), rows))
        if args.csv:
            print(f"samples written to {args.csv}")
    return 0
