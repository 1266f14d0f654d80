"""The lockstep suite: real-time factor and time per step, per layout, beside the ceiling and the
floors measured in the same run, the per-step budget of each, and parameter requests answered
while the loop runs.

The ceiling of the composed layout is :mod:`servo_sil.bench.ceiling` (the graph's messages in
one thread and nothing else); the separate layout's is 1 ms over the two-process round trip of
the floors section. Every repetition runs the ceiling and the project's configurations back to
back, so a slow spell of a shared machine hits them alike, and each ratio is taken within one
repetition.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.harness import GraphSuite, describe, environ, graph_run, stats_of
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.bench.round_trip import LAYOUT_FLOOR
from servo_sil.graph.run_folder import RunFolder
from servo_sil.ros.budget import BUDGET_ENV, CATEGORIES

#: A floor for the composed layout with recording: the issue's 10x, besides the share below.
COMPOSED_RECORDING_RTF = 10.0
#: Share of the ceiling (composed) or of the round-trip ceiling (separate) each layout must reach.
CEILING_SHARE = 0.7
#: Parameter requests: p99 of the answer time, ms, and the loop's speed with requests over
#: without them.
REQUEST_P99_MS = 20.0
REQUEST_SPEED_SHARE = 0.9
#: What the budget tables show per step, in order.
BUDGET_ROWS = (*CATEGORIES, "rest", "step")


# -- the runs -------------------------------------------------------------------------------
def lockstep_configs(layouts: Sequence[str]) -> list[tuple[str, str, bool, bool | None]]:
    """(tag, layout, recording, recorder joins the composed process) of the lockstep runs: the
    default of each layout (composed: the recorder joins in lockstep) first."""
    configs: list[tuple[str, str, bool, bool | None]] = []
    for layout in layouts:
        if layout == "composed":
            configs.append(("composed.recording_joined", layout, True, True))
            configs.append(("composed.recording", layout, True, False))
        else:
            configs.append((f"{layout}.recording", layout, True, None))
        configs.append((f"{layout}.no_recording", layout, False, None))
    return configs


#: The two ceilings (servo_sil.bench.ceiling --exchange): the issue's reference probe's exchange,
#: which the targets are set against, and this graph's own messages with nothing else.
EXCHANGES = ("probe", "graph")
TARGET_EXCHANGE = "probe"
EXCHANGE_NAMES = {
    "probe": "the reference probe's exchange",
    "graph": "this graph's messages and nothing else",
}


def ceiling_runs(composed: bool) -> list[tuple[str, str]]:
    """(exchange, recorder) of the ceiling runs: none without the composed layout."""
    if not composed:
        return []
    return [(exchange, recorder) for exchange in EXCHANGES for recorder in ("none", "joined")]


def ceiling(
    options: BenchOptions, steps: int, recorder: str, budget: bool, exchange: str = "graph"
) -> dict[str, Any]:
    """One run of :mod:`servo_sil.bench.ceiling` (its JSON line)."""
    from servo_sil.graph.processes import fresh_domain_id, ros_environment

    env = ros_environment(fresh_domain_id(), options.work_dir / "ceiling" / "ros_log")
    command = [
        sys.executable,
        "-m",
        "servo_sil.bench.ceiling",
        "--steps",
        str(steps),
        "--recorder",
        recorder,
        "--exchange",
        exchange,
        *(["--budget"] if budget else []),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise BenchError(f"the ceiling run failed: {done.stderr.strip()[-400:]}")
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def budget_of_run(run: Mapping[str, Any], path: Path) -> dict[str, float]:
    """The per-step budget a graph run wrote (``$SERVO_SIL_BUDGET``: one file per process, the
    one of the process that stepped)."""
    for candidate in sorted(path.parent.glob(path.name + ".*")):
        data = json.loads(candidate.read_text())
        if data.get("steps"):
            return {k: float(v) for k, v in data["us"].items()}
    raise BenchError(f"graph run {run['name']} wrote no step budget ({path}.*)")


def budget_run(
    options: BenchOptions, name: str, layout: str, record: bool, joins: bool | None, say: Say
) -> dict[str, float]:
    """A lockstep run of the project with its step budget on."""
    folder = Path(tempfile.mkdtemp(prefix="budget-", dir=options.work_dir))
    path = folder / "budget"
    with environ({BUDGET_ENV: str(path)}):
        run = graph_run(
            options,
            name,
            "lockstep",
            options.lockstep_duration,
            record,
            layout,
            say,
            recorder_joins=joins,
        )
    return budget_of_run(run, path)


# -- the suite ------------------------------------------------------------------------------
def measure_lockstep(
    options: BenchOptions, floors: Mapping[str, Any], say: Say = print
) -> GraphSuite:
    """Real-time factor, wall and CPU time per step of every configuration and of the ceiling,
    each repetition back to back; then the step budgets; then parameter requests."""
    duration = options.lockstep_duration
    steps = round(duration * 1000)
    configs = lockstep_configs(options.layouts)
    composed = "composed" in options.layouts
    runs: list[dict[str, Any]] = []
    rtf: dict[str, list[float]] = {}
    step_us: dict[str, list[float]] = {}
    cpu_us: dict[str, list[float]] = {}
    for i in range(options.repetitions):
        for exchange, recorder in ceiling_runs(composed):
            say(
                f"  lockstep {i + 1}/{options.repetitions}: ceiling {exchange}, recorder {recorder}"
            )
            result = ceiling(options, steps, recorder, False, exchange)
            tag = f"ceiling.{exchange}.{recorder}"
            rtf.setdefault(tag, []).append(float(result["rtf"]))
            step_us.setdefault(tag, []).append(float(result["us_per_step"]))
            cpu_us.setdefault(tag, []).append(float(result["cpu_us_per_step"]))
        for tag, layout, record, joins in configs:
            what = tag.replace(".", ", ").replace("_", " ")
            say(f"  lockstep {i + 1}/{options.repetitions}: {what}")
            run = graph_run(
                options,
                f"lockstep_{tag.replace('.', '_')}_{i + 1}",
                "lockstep",
                duration,
                record,
                layout,
                say,
                recorder_joins=joins,
            )
            say(f"    {describe(run)}")
            runs.append(run)
            s = stats_of(run)
            rtf.setdefault(tag, []).append(float(s.real_time_factor or 0.0))
            step_us.setdefault(tag, []).append(1e6 * s.wall_seconds / s.steps)
            if s.cpu_seconds is not None:
                cpu_us.setdefault(tag, []).append(1e6 * s.cpu_seconds / s.steps)
    figures = speed_figures(configs, composed, rtf, step_us, cpu_us, floors, duration)
    figures |= budget_figures(options, configs, composed, steps, say)
    figures |= command_figures(runs)
    return {"figures": figures, "runs": runs}


def speed_figures(
    configs: Sequence[tuple[str, str, bool, bool | None]],
    composed: bool,
    rtf: Mapping[str, list[float]],
    step_us: Mapping[str, list[float]],
    cpu_us: Mapping[str, list[float]],
    floors: Mapping[str, Any],
    duration: float,
) -> Figures:
    """Speed per configuration, the ceiling's, and each against its ceiling."""
    what = f"lockstep {duration:g} s"
    figures: Figures = {}
    for exchange, recorder in ceiling_runs(composed):
        name = f"ceiling, {EXCHANGE_NAMES[exchange]}, recorder {recorder}"
        tag = f"ceiling.{exchange}.{recorder}"
        key = f"lockstep.{tag}"
        figures[f"{key}.rtf"] = figure(f"{what}, {name}: real-time factor", "x", rtf[tag])
        figures[f"{key}.step_us"] = figure(
            f"{what}, {name}: wall time per step", "us", step_us[tag]
        )
        figures[f"{key}.cpu_us"] = figure(f"{what}, {name}: CPU time per step", "us", cpu_us[tag])
    for tag, layout, record, joins in configs:
        name = f"{layout}, recording {'on' if record else 'off'}" + (
            ", recorder in the composed process" if joins else ""
        )
        suffix = tag.partition(".")[2]
        key = f"lockstep.{layout}"
        target, meets = None, None
        if tag == "composed.recording_joined":
            target = f">= {COMPOSED_RECORDING_RTF:g}"
            meets = lambda v: v >= COMPOSED_RECORDING_RTF  # noqa: E731
        figures[f"{key}.rtf_{suffix}"] = figure(
            f"{what}, {name}: real-time factor", "x", rtf[tag], target, meets
        )
        figures[f"{key}.step_us_{suffix}"] = figure(
            f"{what}, {name}: wall time per step", "us", step_us[tag]
        )
        figures[f"{key}.cpu_us_{suffix}"] = figure(
            f"{what}, {name}: CPU time per step of the simulator's process",
            "us",
            cpu_us.get(tag, []),
        )
        for exchange in EXCHANGES if layout == "composed" else ("round_trip",):
            share = ceiling_share(tag, layout, record, rtf, floors, exchange)
            if share is None:
                continue
            label, values = share
            judged = exchange in (TARGET_EXCHANGE, "round_trip")
            figures[f"{key}.of_ceiling_{exchange}_{suffix}"] = figure(
                f"{name}: real-time factor / {label}",
                "x",
                values,
                f">= {CEILING_SHARE:g}" if judged else None,
                (lambda v: v >= CEILING_SHARE) if judged else None,
            )
    return figures


def ceiling_share(
    tag: str,
    layout: str,
    record: bool,
    rtf: Mapping[str, list[float]],
    floors: Mapping[str, Any],
    exchange: str,
) -> tuple[str, list[float]] | None:
    """What a configuration's real-time factor is measured against, and the ratios (None for
    the configurations without a target: the composed recorder in its own process)."""
    if layout == "composed":
        if tag == "composed.recording":
            return None
        recorder = "joined" if record else "none"
        ceilings = rtf.get(f"ceiling.{exchange}.{recorder}", [])
        ratios = [v / c for v, c in zip(rtf[tag], ceilings, strict=False) if c]
        label = f"the ceiling's ({EXCHANGE_NAMES[exchange]}, recorder {recorder}, same repetition)"
        return label, ratios
    floor_key = LAYOUT_FLOOR[layout]
    floor = floors.get(f"round_trip.{floor_key}.p50_us", {}).get("value")
    if not floor or not record:
        return None
    return (
        f"1 ms / two-process round trip p50 ({floor:.0f} us: {1e3 / floor:.2f}x)",
        [v * floor / 1e3 for v in rtf[tag]],
    )


def budget_figures(
    options: BenchOptions,
    configs: Sequence[tuple[str, str, bool, bool | None]],
    composed: bool,
    steps: int,
    say: Say,
) -> Figures:
    """Microseconds per step of each category, for the default configuration of each layout,
    the composed one without recording, and the ceiling with and without its recorder (one
    run each with the budget's timers on: the timers cost about 0.5 us per timed call, so
    these steps are longer than the untimed ones above)."""
    tables: dict[str, dict[str, float]] = {}
    for exchange, recorder in ceiling_runs(composed):
        say(f"  step budget: ceiling {exchange}, recorder {recorder}")
        result = ceiling(options, steps, recorder, True, exchange)
        tables[f"ceiling_{exchange}_{recorder}"] = result["budget_us"]
    for tag, layout, record, joins in configs:
        if tag == "composed.recording":
            continue
        say(f"  step budget: {tag.replace('.', ', ').replace('_', ' ')}")
        name = f"budget_{tag.replace('.', '_')}"
        tables[tag.replace(".", "_")] = budget_run(options, name, layout, record, joins, say)
    figures: Figures = {}
    for table, values in tables.items():
        for row in BUDGET_ROWS:
            figures[f"lockstep.budget.{table}.{row}"] = figure(
                f"step budget, {table.replace('_', ' ')}: {row}", "us", [values.get(row)]
            )
    return figures


def command_figures(runs: Sequence[Mapping[str, Any]]) -> Figures:
    """Steps without a command in time and commands missing, over every lockstep run."""
    stats = [stats_of(r) for r in runs]
    counts = {
        "watchdog_steps": ("lockstep steps without a command in time (all runs)", "steps"),
        "commands_missing": ("lockstep commands missing (all runs)", "commands"),
    }
    return {
        f"lockstep.{name}": figure(
            label, unit, [sum(getattr(s.mux, name) for s in stats)], "0", lambda v: v == 0
        )
        for name, (label, unit) in counts.items()
    }


# -- parameter requests during a run --------------------------------------------------------
def measure_requests(options: BenchOptions, say: Say = print) -> GraphSuite:
    """Parameter requests (``get``/``set``, :mod:`servo_sil.bench.requests`) answered by the
    simulator during a composed lockstep run, and the run's speed beside the same run without
    them (back to back, per repetition)."""
    from servo_sil.graph.processes import fresh_domain_id, ros_environment

    count = 20 if options.quick else 40
    duration = 30.0 if options.quick else 150.0
    answers: list[float | None] = []
    with_rtf: list[float] = []
    live_answers: list[float] = []
    without_rtf: list[float] = []
    runs: list[dict[str, Any]] = []
    for i in range(options.repetitions):
        say(f"  requests {i + 1}/{options.repetitions}: without requests")
        quiet = graph_run(
            options, f"requests_none_{i + 1}", "lockstep", duration, True, "composed", say
        )
        without_rtf.append(float(stats_of(quiet).real_time_factor or 0.0))
        domain = fresh_domain_id()
        env = ros_environment(domain, options.work_dir / "requests" / "ros_log")
        name = f"requests_{i + 1}"
        ready = RunFolder(options.work_dir / "runs" / name).ready  # requests once it steps
        client = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "servo_sil.bench.requests",
                "--count",
                str(count),
                "--after",
                str(ready),
            ],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        say(f"  requests {i + 1}/{options.repetitions}: {count} requests during the run")
        try:
            run = graph_run(
                options,
                name,
                "lockstep",
                duration,
                True,
                "composed",
                say,
                domain_id=domain,
            )
            out, _ = client.communicate(timeout=120)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait()
        result = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        if "answer_ms" not in result:
            raise BenchError(f"the request client said: {result.get('error', out.strip())}")
        answers += result["answer_ms"]
        with_rtf.append(float(stats_of(run).real_time_factor or 0.0))
        runs += [quiet, run]
        live_answers += live_requests(options, i, count, duration, say, runs)
    figures = request_figures(answers, with_rtf, without_rtf, duration)
    figures |= live_request_figures(live_answers, count * options.repetitions, duration)
    return {"figures": figures, "runs": runs}


def live_requests(
    options: BenchOptions, i: int, count: int, duration: float, say: Say, runs: list[Any]
) -> list[float]:
    """``getParameters`` / ``setParameters`` through the live bridge (a Foxglove client) during
    a composed lockstep run with ``--live``; the answer times (none without the live extra)."""
    from servo_sil.bench.live import watching
    from servo_sil.graph.spec import LiveOptions
    from servo_sil.live import live_extra_problem

    if (problem := live_extra_problem("the live requests")) is not None:
        say(f"  requests through the live bridge: skipped ({problem})")
        return []
    name = f"requests_live_{i + 1}"
    say(f"  requests {i + 1}/{options.repetitions}: {count} through the live bridge")
    with watching(options.work_dir / "runs" / name, [options.controller], ask=count) as client:
        run = graph_run(
            options, name, "lockstep", duration, True, "composed", say, live=LiveOptions(port=0)
        )
    runs.append(run)
    if client.get("error"):
        raise BenchError(f"the live client said: {client['error']}")
    return list(client.get("answer_ms", []))


def live_request_figures(answers: Sequence[float], asked: int, duration: float) -> Figures:
    """Answer times of the requests through the live bridge."""
    import numpy as np

    what = f"requests through the live bridge (Foxglove protocol), lockstep run of {duration:g} s"
    p99 = float(np.percentile(answers, 99)) if answers else None
    return {
        "requests.live_count": figure(
            f"{what}: requests answered",
            "requests",
            [len(answers)],
            f"of {asked}",
            lambda v: v == asked,
        ),
        "requests.live_answer_p50_ms": figure(
            f"{what}: answer time p50", "ms", [float(np.median(answers)) if answers else None]
        ),
        "requests.live_answer_p99_ms": figure(
            f"{what}: answer time p99",
            "ms",
            [p99],
            f"<= {REQUEST_P99_MS:g}",
            lambda v: v <= REQUEST_P99_MS,
        ),
    }


def request_figures(
    answers: Sequence[float | None],
    with_rtf: Sequence[float],
    without_rtf: Sequence[float],
    duration: float,
) -> Figures:
    """Answer times and the loop's speed with requests against without."""
    import numpy as np

    got = [a for a in answers if a is not None]
    what = f"parameter requests during a composed lockstep run of {duration:g} s"
    p50, p99 = (float(np.percentile(got, q)) for q in (50, 99)) if got else (None, None)
    return {
        "requests.count": figure(
            f"{what}: requests answered",
            "requests",
            [len(got)],
            f"of {len(answers)}",
            lambda v: v == len(answers),
        ),
        "requests.answer_p50_ms": figure(f"{what}: answer time p50", "ms", [p50]),
        "requests.answer_p99_ms": figure(
            f"{what}: answer time p99 (over >= 20 requests)",
            "ms",
            [p99],
            f"<= {REQUEST_P99_MS:g}",
            lambda v: v <= REQUEST_P99_MS,
        ),
        "requests.answer_max_ms": figure(
            f"{what}: answer time max", "ms", [max(got) if got else None]
        ),
        "requests.speed_share": figure(
            f"{what}: real-time factor with requests / without",
            "x",
            [w / o for w, o in zip(with_rtf, without_rtf, strict=True) if o],
            f">= {REQUEST_SPEED_SHARE:g}",
            lambda v: v >= REQUEST_SPEED_SHARE,
        ),
    }
