"""``servo-sil plot``: the paper's figures (Figs. 2-15) and a metrics table for recorded runs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from servo_sil.errors import SilError

FORMATS = ("png", "pdf", "svg")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``plot``."""
    parser.add_argument(
        "runs",
        nargs="+",
        metavar="RUN",
        help="a bag folder (bags/<run-name>/) or a CSV of `servo-sil simulate --csv`;"
        " runs of the same case share the axes, each case gets its own figure set",
    )
    parser.add_argument("--out", metavar="DIR", default="plots", help="output folder (plots/)")
    parser.add_argument("--format", choices=FORMATS, default="png", help="image format (png)")
    parser.add_argument("--title", help="prefix of every figure title")
    parser.add_argument(
        "--label",
        action="append",
        metavar="TEXT",
        help="legend name of a run, once per RUN in order (default: controller and case)",
    )
    parser.add_argument(
        "--strict",
        action="store_true",
        help="fail (exit 2, nothing written) when a run is damaged or misses samples; by default"
        " damaged chunks are skipped, the gaps are shaded in the figures and listed in metrics.md",
    )


def run(args: argparse.Namespace) -> int:
    """Load the runs, write the figures and metrics, print the table."""
    from servo_sil.analysis.runs import load_run

    labels = args.label or []
    if len(labels) > len(args.runs):
        raise SilError(
            f"{len(labels)} --label options for {len(args.runs)} run(s); give one per run"
        )
    labels += [None] * (len(args.runs) - len(labels))
    runs = [load_run(path, label) for path, label in zip(args.runs, labels, strict=True)]
    for loaded in runs:
        for note in loaded.notes():
            print(f"note: {note}", file=sys.stderr)
    incomplete = [loaded.label for loaded in runs if loaded.notes()]
    if args.strict and incomplete:
        raise SilError(
            f"--strict: {', '.join(incomplete)} {'is' if len(incomplete) == 1 else 'are'} damaged"
            " or missing samples (see the notes above); nothing written"
        )

    from servo_sil.analysis.plots import plot_runs
    from servo_sil.analysis.report import write_metrics

    out = Path(args.out)
    figures = plot_runs(runs, out, args.format, args.title)
    table, tables = write_metrics(runs, out)
    print(table)
    print(f"{len(figures)} figures and {', '.join(p.name for p in tables)} written to {out}/")
    return 0
