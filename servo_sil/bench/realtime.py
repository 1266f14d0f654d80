"""The real-time suites: timing and control quality of recorded runs, idle and loaded."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.harness import (
    GraphSuite,
    cpu_load,
    graph_run,
    max_error_after,
    run_error,
    sample_stamps,
    stats_of,
)
from servo_sil.bench.options import BenchOptions, Say
from servo_sil.graph.collect import published_counts
from servo_sil.graph.run_folder import RunFolder

SAMPLES_TARGET = 100.0
#: The on-time share may fall this many points below the run's tick floor (issue 20).
FLOOR_MARGIN = 0.3
#: Commands applied before the next tick, %, per layout.
ON_TIME_TARGET: dict[str, float] = {"separate": 99.0, "composed": 99.9}
#: Real-time max |e1| after 0.5 s over the lockstep figure, per law (and DSMC's absolute bound).
QUALITY_RATIO: dict[str, float] = {"dsmc": 2.0, "smc": 1.5, "asmc": 1.5}
DSMC_BOUND_RAD = 5e-4


def lockstep_errors(matrix: Sequence[tuple[str, str]], duration: float) -> dict[str, float]:
    """max |e1| after 0.5 s of each (law, case) in lockstep: the offline run, which equals the
    lockstep graph bit for bit (test/servo_sil/test_graph.py)."""
    from servo_sim.loop_spec import resolve_loop
    from servo_sim.simulation import simulate

    errors = {}
    for law, case in dict.fromkeys(matrix):
        loop = resolve_loop(case, [law], {"duration": duration})  # as the graph run's spec
        log = simulate(loop.controller(law), loop.plant, loop.settings)
        errors[f"{law}.{case}"] = max_error_after(log["t"], log["x"])
    return errors


def timing_figures(runs: Sequence[Mapping[str, Any]], load: str, layout: str) -> Figures:
    """Samples, commands on time, latency and lateness of the real-time runs of one layout and
    load (every value one run; targets must hold in every run)."""
    from servo_sil.interfaces import GraphNames
    from servo_sim.simulation import sample_count

    published, expected, recorded, lost, shares, on_time = [], [], [], [], [], []
    late, missing = [], []
    floor: list[float | None] = []
    latency: dict[str, list[float | None]] = {"p50": [], "p99": [], "max": []}
    lateness: dict[str, list[float | None]] = {"p50": [], "p99": [], "max": []}
    for run in runs:
        s = stats_of(run)
        settings = RunFolder(Path(run["run_dir"])).read_settings()
        period = float(settings["control_period"])
        want = sample_count(float(settings["duration"]), period)
        # The simulator's own count, checked against what its publisher counted (which also
        # holds the final state published after the last step).
        count = s.samples_published
        counted = published_counts(Path(run["run_dir"])).get(GraphNames().joint_states)
        if counted is not None:
            count = min(count, counted)
        published.append(count)
        expected.append(want)
        shares.append(100.0 * count / want)
        if run.get("bag"):
            got = sample_stamps(Path(run["bag"]), GraphNames().joint_states, period, want)
            recorded.append(100.0 * got["samples"] / want)
        if run.get("loss"):
            lost.append(run["loss"]["lost"])
        on_time.append(100.0 * s.mux.commands_on_time / s.steps)
        floor.append(None if s.tick_floor is None else 100.0 * s.tick_floor)
        late.append(s.mux.commands_late)
        missing.append(s.mux.commands_missing)
        for summary, out in ((s.command_latency, latency), (s.publish_lateness, lateness)):
            for key in out:
                out[key].append(None if summary is None else 1e3 * getattr(summary, key))
    target = ON_TIME_TARGET[layout]
    key = f"realtime.{load}.{layout}"
    what = f"real time {runs[0]['duration_s']:g} s, {load}, {layout}"
    figures = {
        f"{key}.samples_published": figure(
            f"{what}: samples published on /joint_states", "samples", published, judge="min"
        ),
        f"{key}.samples_expected": figure(
            f"{what}: samples expected (duration / Ts)", "samples", expected
        ),
        f"{key}.samples_share": figure(
            f"{what}: samples published / expected",
            "%",
            shares,
            f"{SAMPLES_TARGET:g}",
            lambda v: v >= SAMPLES_TARGET,
            "min",
        ),
        f"{key}.samples_recorded_share": figure(
            f"{what}: samples in the bag (distinct stamps k Ts) / expected",
            "%",
            recorded,
            f"{SAMPLES_TARGET:g}",
            lambda v: v >= SAMPLES_TARGET,
            "min",
        ),
        f"{key}.messages_lost": figure(
            f"{what}: messages lost by the recording (every topic, per run)",
            "msg",
            lost,
            "0",
            lambda v: v == 0,
            "max",
        ),
        f"{key}.commands_on_time_share": figure(
            f"{what}: commands applied before the next tick",
            "%",
            on_time,
            f">= {target:g}",
            lambda v, t=target: v >= t,  # type: ignore[misc]
            "min",
        ),
        f"{key}.tick_floor": figure(
            f"{what}: tick floor (ticks less than one period late: the best on-time share the"
            " run's own ticks allowed)",
            "%",
            floor,
        ),
        f"{key}.on_time_below_floor": figure(
            f"{what}: tick floor - commands applied before the next tick (per run)",
            "points",
            # a run at or above the on-time target meets it whatever its floor (0 points)
            [
                (max(0.0, f - o) if o < target else 0.0)
                for f, o in zip(floor, on_time, strict=True)
                if f is not None
            ],
            f"<= {FLOOR_MARGIN:g} (or on time >= {target:g} %)",
            lambda v: v <= FLOOR_MARGIN,
            "max",
        ),
        f"{key}.commands_late": figure(f"{what}: commands late", "commands", late),
        f"{key}.commands_missing": figure(f"{what}: commands missing", "commands", missing),
    }
    for name, series in (("command_latency", latency), ("publish_lateness", lateness)):
        for stat, values in series.items():
            figures[f"{key}.{name}_{stat}"] = figure(
                f"{what}: {name.replace('_', ' ')} {stat}", "ms", values
            )
    return figures


def quality_figures(
    runs: Sequence[Mapping[str, Any]], load: str, layout: str, lockstep: Mapping[str, float]
) -> Figures:
    """Real-time max |e1| after 0.5 s per law and case, and its ratio to the lockstep figure."""
    figures: Figures = {}
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for run in runs:
        groups.setdefault(f"{run['controller']}.{run['case']}", []).append(run)
    for item, group in groups.items():
        law, case = item.split(".")
        errors = [run_error(r) for r in group]
        reference = lockstep[item]
        limit = QUALITY_RATIO[law]
        key = f"quality.{load}.{layout}.{item}"
        what = f"real time, {load}, {layout}, {law.upper()} {case}"
        bound = f" and <= {DSMC_BOUND_RAD:g}" if law == "dsmc" else ""
        figures[f"{key}.max_e1"] = figure(
            f"{what}: max |e1| after 0.5 s (lockstep {reference:.3g})",
            "rad",
            errors,
            f"<= {limit:g} x lockstep{bound}",
            lambda v, r=reference, x=limit, law=law: (
                v <= x * r  # type: ignore[misc]
                and (law != "dsmc" or v <= DSMC_BOUND_RAD)
            ),
            "max",
        )
        figures[f"{key}.over_lockstep"] = figure(
            f"{what}: max |e1| / lockstep",
            "x",
            [e / reference for e in errors],
            f"<= {limit:g}",
            lambda v, x=limit: v <= x,  # type: ignore[misc]
            "max",
        )
    return figures


def measure_realtime(options: BenchOptions, loaded: bool, say: Say = print) -> GraphSuite:
    """Recorded real-time runs of every law and case of the quality matrix, per layout, idle or
    with every core busy with a CPU-bound process; timing and control-quality figures."""
    load = "loaded" if loaded else "idle"
    duration = options.realtime_duration
    matrix = options.quality_matrix(loaded)
    lockstep = lockstep_errors(matrix, duration)
    cores = os.cpu_count() or 1
    runs: list[dict[str, Any]] = []
    total = len(matrix) * len(options.layouts) * options.quality_repeat
    with contextlib.ExitStack() as stack:
        if loaded:
            limit = total * (duration + 30) + 120
            pids = stack.enter_context(cpu_load(cores, limit_s=limit))
            say(f"  {cores} CPU-bound processes running (pids {', '.join(map(str, pids))})")
        index = 0
        for repeat in range(options.quality_repeat):
            for law, case in matrix:
                for layout in options.layouts:
                    index += 1
                    name = f"realtime_{load}_{layout}_{law}_{case}_{repeat + 1}"
                    say(
                        f"  real time {duration:g} s, {load} ({index}/{total}): {layout},"
                        f" {law} {case}"
                    )
                    run = graph_run(
                        options,
                        name,
                        "realtime",
                        duration,
                        True,
                        layout,
                        say,
                        controller=law,
                        case=case,
                    )
                    s = stats_of(run)
                    say(
                        f"    {s.mux.commands_on_time}/{s.steps} commands on time, max |e1|"
                        f" {run_error(run):.3g} rad (lockstep {lockstep[f'{law}.{case}']:.3g}),"
                        f" {run.get('loss', {}).get('lost')} messages lost"
                    )
                    runs.append(run)
    figures: Figures = {}
    for layout in options.layouts:
        mine = [r for r in runs if r["layout"] == layout]
        figures.update(timing_figures(mine, load, layout))
        figures.update(quality_figures(mine, load, layout, lockstep))
    return {"figures": figures, "runs": runs}
