"""``servo-sil bench``: speed and timing of the core and the SIL graph, in one run, as a table.

See :mod:`servo_sil.bench` for what each figure is and how it is measured.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from servo_sil.cli.arguments import add_set_argument, positive_float, positive_int
from servo_sil.cli.stopping import (
    StopRequestedError,
    WorkSignals,
    check_writable,
    signal_name,
)
from servo_sil.graph.processes import exported_domain_id
from servo_sil.interfaces import LAYOUTS

#: The benchmark's sections in the order they run (``servo_sil.bench.run_benchmark``).
SECTIONS = (
    "core", "sweep", "sweep-large", "tune", "floors", "lockstep", "requests", "realtime-idle",
    "realtime-loaded", "live", "recorder", "replay", "startup", "network", "soak",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench``."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help="short runs (100 plants, 0.5 s lockstep, 1 s real time, one repetition): a smoke"
        " test of the benchmark, not figures to quote",
    )
    parser.add_argument("--json", type=Path, metavar="PATH", help="write every figure as JSON")
    parser.add_argument("--md", type=Path, metavar="PATH", help="write the Markdown table")
    parser.add_argument(
        "--repeat",
        type=positive_int,
        metavar="N",
        help="repetitions of the core, lockstep and startup figures (default 3, --quick 1)",
    )
    parser.add_argument(
        "--layout",
        nargs="+",
        choices=LAYOUTS,
        help="process layouts to measure (default: both)",
    )
    parser.add_argument(
        "--quality-repeat",
        type=positive_int,
        metavar="N",
        help="real-time runs of each law, case and layout (default 1; 3 for the three-run"
        " evidence of the control-quality targets, about three times as long)",
    )
    add_set_argument(
        parser,
        "parameter override of every graph run, as in servo-sil run --set (e.g. to measure"
        " the graph with clock_divider=10)",
    )
    parser.add_argument(
        "--network",
        action="store_true",
        help="add the two-host section: controller and graph in two network namespaces, link"
        " delays 0.1/0.3/0.5 ms (needs root; servo_sil.bench.network)",
    )
    parser.add_argument("--network-only", action="store_true", help="only the two-host section")
    parser.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        metavar="SECTION",
        help="measure only these sections (" + ", ".join(SECTIONS) + "; recorder and replay"
        " use the runs of lockstep and real time); default: all but network and soak (the"
        " memory of every process over a real-time and a lockstep run of --soak-duration)",
    )
    parser.add_argument(
        "--soak-duration",
        type=positive_float,
        metavar="S",
        help="length of each soak run, s (default 300; --quick 20)",
    )
    parser.add_argument(
        "--work-dir",
        type=Path,
        metavar="DIR",
        help="keep the runs, bags and logs here (default: a temporary folder, deleted after a"
        " successful benchmark)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print progress (stderr) and the table (stdout), write the files."""
    from servo_sil.bench import (
        BenchError,
        BenchOptions,
        BenchStoppedError,
        json_ready,
        markdown_report,
        run_benchmark,
    )
    from servo_sil.graph.overrides import parse_overrides

    if args.network_only:
        # The two-host section always measures DSMC with the default parameters (its links are
        # compared with one another); options of the other sections would be silently ignored.
        given = (
            ("--set", args.set),
            ("--layout", args.layout),
            ("--quality-repeat", args.quality_repeat),
            ("--only", args.only),
        )
        ignored = [name for name, value in given if value]
        if ignored:
            raise BenchError(
                f"--network-only measures the two-host section only, with the default parameters"
                f" and layouts: {', '.join(ignored)} would not apply (leave out --network-only to"
                " measure the other sections with them)"
            )
    overrides = parse_overrides(args.set)

    for option, path in (("--json", args.json), ("--md", args.md)):
        if path is not None and not path.parent.exists():
            raise BenchError(f"cannot write {path}: folder {path.parent} does not exist")
        if path is not None:
            check_writable(path.parent, option)
    keep = args.work_dir is not None
    if keep:
        if args.work_dir.exists() and any(args.work_dir.iterdir()):
            raise BenchError(f"--work-dir {args.work_dir} is not empty: give a new or empty folder")
        args.work_dir.mkdir(parents=True, exist_ok=True)
        work = args.work_dir
    else:
        work = Path(tempfile.mkdtemp(prefix="servo-sil-bench-"))
    options = BenchOptions(
        quick=args.quick,
        repeat=args.repeat,
        work_dir=work,
        overrides=overrides,
        layouts=tuple(dict.fromkeys(args.layout or LAYOUTS)),
        quality_repeat=args.quality_repeat or 1,
        network=args.network or args.network_only or "network" in (args.only or ()),
        only=tuple(dict.fromkeys(args.only or ())),
        domain_id=exported_domain_id(),
        soak_seconds=args.soak_duration,
    )

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    stopped: BenchStoppedError | None = None
    with WorkSignals() as signals:
        try:
            if args.network_only:
                from servo_sil.bench.network import run_network_benchmark

                result = run_network_benchmark(options, say)
            else:
                result = run_benchmark(options, say)
        except BenchStoppedError as stop:
            signals.writing()
            stopped, result = stop, {**stop.result, "partial": True}
            done = ", ".join(result["sections_done"]) or "none"
            say(
                f"benchmark stopped by {signal_name(stop.signum)} during {stop.section};"
                f" sections finished and kept: {done}; runs and logs kept in {work}"
            )
        except StopRequestedError as stop:  # the two-host section alone: nothing to keep
            signals.writing()
            say(f"benchmark stopped by {signal_name(stop.signum)}; runs and logs kept in {work}")
            return stop.status
        except BaseException:
            say(f"benchmark stopped; runs and logs kept in {work}")
            raise
        signals.writing()
        text = markdown_report(result)
        if stopped is not None:
            text = f"Partial benchmark (stopped during {stopped.section}).\n\n{text}"
        print(text)
        if args.json is not None:
            args.json.write_text(json.dumps(json_ready(result), indent=2) + "\n")
            say(f"written: {args.json}")
        if args.md is not None:
            args.md.write_text(text + "\n")
            say(f"written: {args.md}")
    if keep or stopped is not None:
        say(f"runs, bags and logs: {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return signals.status or 0
