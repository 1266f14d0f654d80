"""Benchmark measurements of the core and the SIL graph (``servo-sil bench``).

Every ``measure_*`` function runs one part of the benchmark and returns plain data: a dict of
*figures*, each ``{"label", "unit", "value", "repetitions", "min", "median", "max", "target",
"meets"}`` (``value`` is the median where a figure is repeated; ``min``/``max`` are None for a
single measurement; ``target``/``meets`` are None where the project sets no target). The graph
measurements also return the runs they made (statistics, bag, loss accounting) so that the
recorder figures can be computed over all of them. :func:`run_benchmark` runs everything in one
go on one machine and :func:`markdown_report` formats the result.

What is measured and how:

- offline core: :func:`servo_sim.simulation.simulate` at Ts = h = 1e-5 s for 2 s (one scalar run,
  controller included) and :func:`servo_sim.plant.advance` alone over the same number of RK4
  sub-steps;
- sweep: :func:`servo_sim.sweep.run_sweep` of every registered controller over N plants x 2 s at
  Ts = 1 ms (the elapsed time of each controller's vectorised run, and the whole call);
- sweep_large, tune: ``servo-sil sweep --samples 100000`` and ``servo-sil tune --controller dsmc``
  (1,000 plants) as subprocesses: wall time and peak resident memory (``wait4``);
- floors: the bare round trip of one JointState out and back (:mod:`servo_sil.pingpong`, a
  WaitSet and take as in the graph), between two processes and between two nodes of one process,
  as message objects and as raw CDR bytes; each layout's figures are printed beside the floor of
  its own transport (``LAYOUT_FLOOR``), with the ratio graph step / bare round trip;
- lockstep, per layout (``--layout``): real-time factor, wall and CPU time per step, recording on
  and the composed layout with the recorder in its process (repeated), recording off (once);
  interleaved;
- real time, per layout, idle and with every core loaded by CPU-bound processes started and
  stopped here: every law on both parameter sets idle, on the nominal set loaded
  (``--quality-repeat`` runs each): samples published and in the bag vs ``duration / Ts``,
  publish lateness, commands applied before the next tick (in every run), command latency, and
  the control quality: max |e1| after 0.5 s against the lockstep figure of the same law and case
  (the offline run, equal to lockstep bit for bit);
- recorder: bag messages / wall s of the lockstep runs; messages lost = published (counted by
  every node) - recorded, per topic, over every recorded run;
- replay: the player's publish time minus the bag schedule, and the same stream as received by a
  recorder subscribed to every topic;
- startup: ``python -m servo_sil run`` as a subprocess, from its start to the simulator's first
  step (``first_step_wall_time`` of its statistics) and to its exit with status 0.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from servo_sil.errors import SilError
from servo_sil.interfaces import COMPOSED_PROCESS, SIMULATOR_NODE
from servo_sil.launch import published_counts
from servo_sil.progress import format_value, markdown_table
from servo_sil.stats import summarize
from servo_sim.run_statistics import RunStatistics

Say = Callable[[str], None]

#: Section order of the report.
SECTIONS: tuple[str, ...] = (
    "core",
    "sweep",
    "sweep_large",
    "tune",
    "round_trip",
    "lockstep",
    "realtime idle",
    "realtime loaded",
    "quality idle",
    "quality loaded",
    "recorder",
    "replay",
    "startup",
    "network",
)

LAYOUTS: tuple[str, ...] = ("separate", "composed")
#: Lockstep real-time factor with recording, per layout.
LOCKSTEP_TARGET: dict[str, float] = {"separate": 4.0, "composed": 10.0}
SAMPLES_TARGET = 100.0
#: Commands applied before the next tick, %, per layout.
ON_TIME_TARGET: dict[str, float] = {"separate": 99.0, "composed": 99.9}
#: Real-time max |e1| after 0.5 s over the lockstep figure, per law (and DSMC's absolute bound).
QUALITY_RATIO: dict[str, float] = {"dsmc": 2.0, "smc": 1.5, "asmc": 1.5}
DSMC_BOUND_RAD = 5e-4
#: The floors: (processes, payload) of the bare round trip (servo_sil.pingpong).
ROUND_TRIPS: tuple[tuple[str, str], ...] = (
    ("two", "msg"), ("two", "raw"), ("one", "msg"), ("one", "raw")
)  # fmt: skip
#: The floor of each layout's step: its transport, raw bytes.
LAYOUT_FLOOR: dict[str, str] = {"separate": "two_raw", "composed": "one_raw"}
SWEEP_TARGET_S = 10.0
CORE_TARGET_S = 5.0
TUNE_TARGET_S = 300.0
LARGE_SWEEP_SAMPLES = 100_000


class BenchError(SilError):
    """A benchmark step failed; the message says which and where its logs are."""


@dataclass(frozen=True)
class BenchOptions:
    """What to measure and how long (the ``servo-sil bench`` options).

    Parameters
    ----------
    quick : bool
        Short runs for a smoke test: fewer plants, shorter graph runs, one repetition.
    repeat : int, optional
        Repetitions of the repeated figures (core, lockstep, startup); 3, or 1 with ``quick``.
    work_dir : Path
        Where the runs, bags and logs go.
    controller : str
        Controller of the graph runs.
    overrides : dict
        Parameter overrides of every graph run (``servo-sil run --set``).
    """

    quick: bool = False
    repeat: int | None = None
    work_dir: Path = field(default_factory=lambda: Path("bench"))
    controller: str = "asmc"
    overrides: dict[str, Any] = field(default_factory=dict)
    layouts: tuple[str, ...] = LAYOUTS
    quality_repeat: int = 1
    #: Add the two-host section (servo_sil.bench_network; needs root for network namespaces).
    network: bool = False
    #: Only these sections (the keys of :func:`run_benchmark`'s list); empty: all of them.
    only: tuple[str, ...] = ()

    @property
    def repetitions(self) -> int:
        return self.repeat if self.repeat is not None else (1 if self.quick else 3)

    @property
    def core_duration(self) -> float:
        return 2.0

    @property
    def core_step(self) -> float:
        return 1e-5

    @property
    def sweep_samples(self) -> int:
        return 100 if self.quick else 1000

    @property
    def sweep_duration(self) -> float:
        return 2.0

    @property
    def lockstep_duration(self) -> float:
        return 0.5 if self.quick else 10.0

    @property
    def live_lockstep_duration(self) -> float:
        """Lockstep runs of the live-view suite (:mod:`servo_sil.live.bench`)."""
        return 0.5 if self.quick else 2.0

    @property
    def realtime_duration(self) -> float:
        return 1.0 if self.quick else 10.0

    @property
    def round_trip_count(self) -> int:
        return 300 if self.quick else 3000

    def quality_matrix(self, loaded: bool) -> list[tuple[str, str]]:
        """(law, case) of the real-time runs: every law on both parameter sets idle, every law
        on the nominal set loaded; DSMC nominal only with ``quick``."""
        from servo_control.registry import CONTROLLERS

        if self.quick:
            return [("dsmc", "nominal")]
        cases = ("nominal",) if loaded else ("nominal", "perturbed")
        return [(law, case) for law in CONTROLLERS for case in cases]

    @property
    def startup_duration(self) -> float:
        return 0.5

    def to_json(self) -> dict[str, Any]:
        return {
            "quick": self.quick,
            "repetitions": self.repetitions,
            "controller": self.controller,
            "overrides": dict(self.overrides),
            "core": {"duration_s": self.core_duration, "step_s": self.core_step},
            "sweep": {"plants": self.sweep_samples, "duration_s": self.sweep_duration},
            "layouts": list(self.layouts),
            "quality_repeat": self.quality_repeat,
            "lockstep_duration_s": self.lockstep_duration,
            "realtime_duration_s": self.realtime_duration,
            "startup_duration_s": self.startup_duration,
            "network": self.network,
            "only": list(self.only),
            "work_dir": str(self.work_dir),
        }


# -- figures --------------------------------------------------------------------------------------
def figure(
    label: str,
    unit: str,
    values: Sequence[float | int | None],
    target: str | None = None,
    meets: Callable[[float], bool] | None = None,
    judge: str = "value",
) -> dict[str, Any]:
    """One figure of the report from its measured values (median of repeated ones).

    Parameters
    ----------
    label, unit : str
        What it is and its unit, as printed.
    values : sequence of float
        One value per repetition (None values are dropped; no value gives ``value`` None).
    target : str, optional
        The project's target, as text (e.g. ``">= 5"``).
    meets : callable, optional
        ``meets(value) -> bool`` checks the target.
    judge : str
        What ``meets`` is applied to: the ``value`` (median), or the worst run, ``min`` or
        ``max`` of the values (targets that must hold in every run).
    """
    data = [v for v in values if v is not None]
    value: float | int | None = None
    low = high = None
    if data:
        value = data[0] if len(data) == 1 else float(np.median(np.asarray(data, dtype=float)))
        if len(data) > 1:
            low, high = min(data), max(data)
    return {
        "label": label,
        "unit": unit,
        "value": value,
        "repetitions": len(data),
        "min": low,
        "median": value if len(data) > 1 else None,
        "max": high,
        "target": target if judge == "value" or target is None else f"{target} in every run",
        "meets": None if meets is None or value is None else bool(meets(
            value if judge == "value" else (min(data) if judge == "min" else max(data))
        )),
    }  # fmt: skip


def _ms(summary: Mapping[str, Any] | None, key: str) -> float | None:
    return None if not summary or summary.get(key) is None else 1e3 * float(summary[key])


# -- machine ----------------------------------------------------------------------------------
def _version(*distributions: str) -> str | None:
    for name in distributions:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return None


def cpu_model() -> str:
    """The CPU model name of /proc/cpuinfo (else ``platform.processor()``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """Cores, CPU, OS, Python, rclpy, numpy, RMW, git revision, load average, date."""
    from servo_sil.launch import git_revision

    return {
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "rclpy": _version("ros-jazzy-rclpy", "ros-rclpy"),
        "numpy": np.__version__,
        "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"),
        "git_revision": git_revision(),
        "load_average_at_start": _load_average(),
        "date": datetime.now().isoformat(timespec="seconds"),
    }


# -- offline core -----------------------------------------------------------------------------
def measure_core(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """Closed-loop scalar run at Ts = h (1e-5 s, 2 s) and the plant's RK4 alone, repeated."""
    from servo_control.registry import make_controller
    from servo_sim.parameters import load_plant, load_simulation
    from servo_sim.plant import advance
    from servo_sim.simulation import initial_state, sample_count, simulate

    step = options.core_step
    duration = options.core_duration
    settings = load_simulation({"control_period": step, "substep": step, "duration": duration})
    plant = load_plant("nominal")
    substeps = sample_count(duration, step)
    walls: list[float] = []
    plant_walls: list[float] = []
    for i in range(options.repetitions):
        controller = make_controller(options.controller, step)
        start = time.perf_counter()
        simulate(controller, plant, settings)
        walls.append(time.perf_counter() - start)
        state = initial_state(settings)
        per_call = 1000
        calls = substeps // per_call
        start = time.perf_counter()
        for k in range(calls):
            state = advance(k * per_call * step, state, 1.0, step, per_call, plant)
        plant_walls.append((time.perf_counter() - start) * substeps / (calls * per_call))
        say(
            f"  core {i + 1}/{options.repetitions}: simulate {duration:g} s at h = {step:g} s in"
            f" {walls[-1]:.2f} s; plant alone {substeps / plant_walls[-1]:,.0f} substeps/s"
        )
    return {
        "core.closed_loop_wall_s": figure(
            f"simulate {options.controller}, {duration:g} s at Ts = h = {step:g} s: wall time",
            "s",
            walls,
            f"<= {CORE_TARGET_S:g} (a few s)",
            lambda v: v <= CORE_TARGET_S,
        ),
        "core.closed_loop_substeps_per_s": figure(
            "closed loop (plant + controller) RK4 sub-steps per second",
            "substeps/s",
            [substeps / w for w in walls],
        ),
        "core.plant_substeps_per_s": figure(
            "plant alone (servo_sim.plant.advance) RK4 sub-steps per second",
            "substeps/s",
            [substeps / w for w in plant_walls],
        ),
    }


# -- sweep ----------------------------------------------------------------------------------
def measure_sweep(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """Wall time of the vectorised sweep of every registered controller."""
    from servo_control.registry import CONTROLLERS
    from servo_sim.sweep import run_sweep

    controllers = list(CONTROLLERS)
    n = options.sweep_samples
    start = time.perf_counter()
    result = run_sweep(controllers, samples=n, duration=options.sweep_duration)
    total = time.perf_counter() - start
    figures: dict[str, Any] = {}
    scale = n / 1000
    for name, run in result.runs.items():
        say(f"  sweep {name}: {n} plants x {options.sweep_duration:g} s in {run.elapsed:.2f} s")
        figures[f"sweep.{name}.wall_s"] = figure(
            f"run_sweep {name}: {n} plants x {options.sweep_duration:g} s at Ts = 1 ms",
            "s",
            [run.elapsed],
            f"<= {SWEEP_TARGET_S * scale:g} (~10 s per 1,000 plants)",
            lambda v: v <= SWEEP_TARGET_S * scale,
        )
    figures["sweep.total_wall_s"] = figure(
        f"run_sweep of {len(controllers)} controllers (draw, runs, metrics)", "s", [total]
    )
    return figures


def timed_command(arguments: Sequence[str], log: Path) -> tuple[float, float]:
    """Wall time (s) and peak resident memory (MB) of ``python -m servo_sil ARGUMENTS``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with log.open("w") as out:
        child = subprocess.Popen([sys.executable, "-m", "servo_sil", *arguments], stdout=out,
                                 stderr=subprocess.STDOUT)  # fmt: skip
        _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - start
    if child.returncode != 0:
        raise BenchError(f"servo-sil {' '.join(arguments)} failed (status {child.returncode}):"
                         f" see {log}")  # fmt: skip
    return wall, usage.ru_maxrss / 1024.0  # Linux: kB


def measure_sweep_large(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """``servo-sil sweep`` of the DSMC over 100,000 plants (quick: 5,000): time, peak memory."""
    n = 5000 if options.quick else LARGE_SWEEP_SAMPLES
    wall, peak = timed_command(["sweep", "--controller", "dsmc", "--samples", str(n)],
                               options.work_dir / "sweep_large.log")  # fmt: skip
    say(f"  sweep dsmc: {n} plants in {wall:.1f} s, peak memory {peak:.0f} MB")
    label = f"servo-sil sweep --controller dsmc --samples {n} (2 s at 1 ms, chunks of plants)"
    return {
        "sweep_large.wall_s": figure(f"{label}: wall time", "s", [wall]),
        "sweep_large.peak_memory_mb": figure(f"{label}: peak resident memory", "MB", [peak]),
    }


def measure_tune(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """``servo-sil tune --controller dsmc`` on 1,000 plants (quick: ``--quick``), wall time."""
    out = options.work_dir / "tune"
    words = [
        "tune",
        "--controller",
        "dsmc",
        "--out",
        str(out),
        *(["--quick"] if options.quick else []),
    ]
    wall, peak = timed_command(words, options.work_dir / "tune.log")
    data = json.loads((out / "tune.json").read_text())
    n = int(data["settings"]["samples"])
    worst = data["figures"]["after"]["fresh"]["max_abs_position_error"]["max"]
    say(f"  tune dsmc: {n} plants, {data['evaluations']} candidates in {wall:.1f} s")
    label = f"servo-sil tune --controller dsmc, {n} plants, {data['evaluations']} candidates"
    return {
        "tune.dsmc_wall_s": figure(
            f"{label}: wall time (optimiser, judging, report)", "s", [wall],
            None if options.quick else f"<= {TUNE_TARGET_S:g} (about 5 min)",
            None if options.quick else (lambda v: v <= TUNE_TARGET_S),
        ),
        "tune.dsmc_peak_memory_mb": figure(f"{label}: peak resident memory", "MB", [peak]),
        "tune.dsmc_worst_fresh_rad": figure(
            f"tuned dsmc: worst max|e1| after 0.5 s, fresh draw of"
            f" {int(data['settings']['check_samples'])} plants", "rad", [worst],
        ),
    }  # fmt: skip


def round_trip_times(options: BenchOptions, processes: str, payload: str) -> list[float]:
    """Round-trip times (s) of one variant of :mod:`servo_sil.pingpong`."""
    from servo_sil.processes import ProcessGroup, fresh_domain_id, node_command, ros_environment

    raw = ["--raw"] if payload == "raw" else []
    count = ["--count", str(options.round_trip_count)]
    folder = options.work_dir / "pingpong" / f"{processes}_{payload}"
    env = ros_environment(fresh_domain_id(), folder / "ros_log")
    ping = [sys.executable, "-m", "servo_sil.pingpong"]
    with ProcessGroup(env, log_dir=folder) as group:
        if processes == "two":
            group.start("bench_echo", [*node_command("servo_sil.pingpong"), "echo", *raw])
            command = [*ping, "ping", *raw, *count]
        else:
            command = [*ping, "one", *raw, *count]
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise BenchError(f"round-trip measurement failed: {done.stderr.strip()[-400:]}")
    return list(json.loads(done.stdout))


def measure_round_trip(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """The floors: one JointState out and back with a WaitSet and take, no executor, between
    two processes and between two nodes of one process, as message objects and as raw bytes."""
    figures: dict[str, Any] = {}
    for processes, payload in ROUND_TRIPS:
        stats = summarize(round_trip_times(options, processes, payload)) or {}
        what = (
            f"round trip, {'two processes' if processes == 'two' else 'one process, two nodes'},"
            f" {'raw CDR bytes' if payload == 'raw' else 'message objects'}"
        )
        key = f"round_trip.{processes}_{payload}"
        say(f"  {what}: p50 {1e6 * stats['p50']:.0f} us, p99 {1e6 * stats['p99']:.0f} us")
        figures[f"{key}.p50_us"] = figure(f"{what}: p50", "us", [1e6 * stats["p50"]])
        figures[f"{key}.p99_us"] = figure(f"{what}: p99", "us", [1e6 * stats["p99"]])
    for layout, floor in LAYOUT_FLOOR.items():
        p50 = figures[f"round_trip.{floor}.p50_us"]["value"]
        figures[f"round_trip.{layout}_rtf_ceiling"] = figure(
            f"{layout}: lockstep ceiling, 1 ms / round-trip p50 ({floor.replace('_', ', ')})",
            "x",
            [1e3 / p50],
        )
    return figures


# -- graph runs -----------------------------------------------------------------------------
@contextlib.contextmanager
def environ(values: Mapping[str, str | None]) -> Iterator[None]:
    """Set (or with None remove) environment variables for the duration of the block."""
    saved = {name: os.environ.get(name) for name in values}
    try:
        for name, value in values.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def bag_counts(bag: Path) -> dict[str, int]:
    """Messages per topic in a bag."""
    from servo_sil.bag.reader import BagReader

    with BagReader(bag) as reader:
        return {name: info.message_count for name, info in reader.topics.items()}


def loss_accounting(published: Mapping[str, int], recorded: Mapping[str, int]) -> dict[str, Any]:
    """Per topic: published, recorded, lost (published - recorded where positive), extra."""
    topics = sorted(set(published) | set(recorded))
    per_topic = {
        t: {"published": published.get(t, 0), "recorded": recorded.get(t, 0)} for t in topics
    }
    lost = sum(max(0, v["published"] - v["recorded"]) for v in per_topic.values())
    extra = sum(max(0, v["recorded"] - v["published"]) for v in per_topic.values())
    return {
        "topics": per_topic,
        "published": sum(published.values()),
        "recorded": sum(recorded.values()),
        "lost": lost,
        "extra": extra,
    }


def sample_stamps(bag: Path, topic: str, period: float, steps: int) -> dict[str, int]:
    """Distinct samples k in [0, steps) with a message stamped exactly k Ts on ``topic``."""
    from servo_sil.bag.reader import BagReader

    period_ns = round(period * 1e9)
    seen: set[int] = set()
    off_grid = 0
    with BagReader(bag) as reader:
        for _topic, _t, msg in reader.decoded([topic]):
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            k, rest = divmod(stamp, period_ns)
            if rest:
                off_grid += 1
            elif k < steps:
                seen.add(k)
    return {"samples": len(seen), "off_grid": off_grid}


def graph_run(
    options: BenchOptions,
    name: str,
    clock_mode: str,
    duration: float,
    record: bool,
    layout: str = "composed",
    say: Say = print,
    overrides: Mapping[str, Any] | None = None,
    controller: str | None = None,
    case: str = "nominal",
    recorder_joins: bool | None = None,
    live: Any = None,
) -> dict[str, Any]:
    """One SIL run through :func:`servo_sil.launch.launch`; its statistics and bag accounting.

    ``overrides`` are added to ``options.overrides`` (parameters of every node).

    Raises :class:`BenchError` naming the run and its log folder when the run fails.
    """
    from servo_sil.launch import GraphRun, launch

    run = GraphRun(
        controller=controller or options.controller,
        case=case,
        duration=duration,
        clock_mode=clock_mode,
        record=record,
        name=name,
        layout=layout,
        recorder_joins=recorder_joins,
        runs_root=options.work_dir / "runs",
        bags_root=options.work_dir / "bags",
        overrides={**options.overrides, **(overrides or {})},
        live=live,
    )

    def quiet(line: str) -> None:
        if not line.lstrip().startswith("progress"):
            say("    " + line)

    outcome = launch(run, say=quiet)
    if outcome.status != 0 or outcome.stats is None:
        details = "; ".join(outcome.failures) or f"status {outcome.status}, no statistics"
        raise BenchError(f"graph run {name} failed: {details} (logs: {outcome.run_dir / 'logs'})")
    result: dict[str, Any] = {
        "name": name,
        "clock_mode": clock_mode,
        "duration_s": duration,
        "record": record,
        "layout": layout,
        "recorder_joins": recorder_joins,
        "controller": run.controller,
        "case": case,
        "overrides": dict(run.overrides),
        "stats": outcome.stats,
        "startup_s": outcome.startup_seconds,
        "total_s": outcome.total_seconds,
        "run_dir": str(outcome.run_dir),
        "bag": str(outcome.bag) if outcome.bag else None,
    }
    if outcome.recording is not None:
        # The launcher already counted published vs recorded per topic; reuse it.
        result["loss"] = loss_accounting(
            {topic: published for topic, (published, _) in outcome.recording.items()},
            {topic: recorded for topic, (_, recorded) in outcome.recording.items()},
        )
    return result


def _settings_text(overrides: Mapping[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in overrides.items())


def stats_of(run: Mapping[str, Any]) -> RunStatistics:
    """The typed statistics record of a benchmark run."""
    return RunStatistics.from_json(run["stats"])


def _describe(run: Mapping[str, Any]) -> str:
    s = stats_of(run)
    text = f"real-time factor {s.real_time_factor:.3g} ({s.wall_seconds:.2f} s stepping)"
    if run.get("loss"):
        text += f", {run['loss']['recorded']} messages recorded, {run['loss']['lost']} lost"
    return text


# -- lockstep -------------------------------------------------------------------------------
#: (tag, layout, recording, recorder joins the composed process) of the lockstep runs.
def lockstep_configs(layouts: Sequence[str]) -> list[tuple[str, str, bool, bool | None]]:
    configs: list[tuple[str, str, bool, bool | None]] = []
    for layout in layouts:
        configs.append((f"{layout}.recording", layout, True, False))
        configs.append((f"{layout}.no_recording", layout, False, None))
        if layout == "composed":
            configs.append(("composed.recording_joined", layout, True, True))
    return configs


def measure_lockstep(
    options: BenchOptions, floors: Mapping[str, Any], say: Say = print
) -> dict[str, Any]:
    """Real-time factor, wall and CPU time per step, per layout, recording on and off (and the
    composed layout with the recorder in its process), each beside its floor. Interleaved in
    each repetition so that a slow spell of a shared machine hits every configuration alike."""
    duration = options.lockstep_duration
    runs: list[dict[str, Any]] = []
    rtf: dict[str, list[float]] = {}
    step_us: dict[str, list[float]] = {}
    cpu_us: dict[str, list[float]] = {}
    configs = lockstep_configs(options.layouts)
    n = options.repetitions
    for i in range(n):
        for tag, layout, record, joins in configs:
            if i > 0 and not record:
                continue  # the figures without recording have no target: measured once
            say(f"  lockstep {i + 1}/{n}: {tag.replace('.', ', ').replace('_', ' ')}")
            run = graph_run(options, f"lockstep_{tag.replace('.', '_')}_{i + 1}", "lockstep",
                            duration, record, layout, say, recorder_joins=joins)  # fmt: skip
            say(f"    {_describe(run)}")
            runs.append(run)
            s = stats_of(run)
            rtf.setdefault(tag, []).append(float(s.real_time_factor or 0.0))
            step_us.setdefault(tag, []).append(1e6 * s.wall_seconds / s.steps)
            if s.cpu_seconds is not None:
                cpu_us.setdefault(tag, []).append(1e6 * s.cpu_seconds / s.steps)
    what = f"lockstep {duration:g} s"
    figures: dict[str, Any] = {}
    for tag, layout, record, joins in configs:
        floor_key = LAYOUT_FLOOR[layout]
        floor = floors.get(f"round_trip.{floor_key}.p50_us", {}).get("value")
        name = f"{layout}, recording {'on' if record else 'off'}" + (
            ", recorder in the composed process" if joins else ""
        )
        target, meets = None, None
        if tag == f"{layout}.recording":
            target, meets = (
                f">= {LOCKSTEP_TARGET[layout]:g}",
                (lambda v, t=LOCKSTEP_TARGET[layout]: v >= t),
            )
        suffix = tag.partition(".")[2]
        key = f"lockstep.{layout}"
        figures[f"{key}.rtf_{suffix}"] = figure(
            f"{what}, {name}: real-time factor", "x", rtf[tag], target, meets
        )
        figures[f"{key}.step_us_{suffix}"] = figure(
            f"{what}, {name}: wall time per step", "us", step_us[tag]
        )
        figures[f"{key}.cpu_us_{suffix}"] = figure(
            f"{what}, {name}: CPU time per step of the simulator's process", "us",
            cpu_us.get(tag, []),
        )  # fmt: skip
        if floor:
            figures[f"{key}.step_over_round_trip_{suffix}"] = figure(
                f"{name}: step / bare round trip p50 ({floor_key.replace('_', ', ')},"
                f" {floor:.0f} us)",
                "x",
                [v / floor for v in step_us[tag]],
            )
    stats = [stats_of(r) for r in runs]
    figures["lockstep.watchdog_steps"] = figure(
        "lockstep steps without a command in time (all runs)", "steps",
        [sum(s.mux.watchdog_steps for s in stats)], "0", lambda v: v == 0,
    )  # fmt: skip
    figures["lockstep.commands_missing"] = figure(
        "lockstep commands missing (all runs)", "commands",
        [sum(s.mux.commands_missing for s in stats)], "0", lambda v: v == 0,
    )  # fmt: skip
    return {"figures": figures, "runs": runs}


# -- real time ------------------------------------------------------------------------------
@contextlib.contextmanager
def cpu_load(processes: int, limit_s: float) -> Iterator[list[int]]:
    """``processes`` CPU-bound busy loops (under ``timeout``), stopped by PID at the end."""
    command = [
        "timeout",
        "-k",
        "5",
        f"{limit_s:.0f}",
        sys.executable,
        "-S",
        "-c",
        "while True: pass",
    ]
    started: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(processes):
            started.append(
                subprocess.Popen(
                    command,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        yield [p.pid for p in started]
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.terminate()
        for proc in started:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


def max_error_after(t: np.ndarray, x: np.ndarray) -> float:
    """max |e1| over t >= metrics_start (0.5 s) of a trajectory."""
    from servo_sim.metrics import load_claims
    from servo_sim.reference import reference

    steady = t >= load_claims().metrics_start
    e1 = x[steady] - np.array([reference(float(tk)).position for tk in t[steady]])
    return float(np.max(np.abs(e1)))


def lockstep_errors(matrix: Sequence[tuple[str, str]], duration: float) -> dict[str, float]:
    """max |e1| after 0.5 s of each (law, case) in lockstep: the offline run, which equals the
    lockstep graph bit for bit (test/servo_sil/test_graph.py)."""
    from servo_control.registry import make_controller
    from servo_sim.parameters import load_plant, load_simulation
    from servo_sim.simulation import simulate

    settings = load_simulation({"duration": duration})
    errors = {}
    for law, case in dict.fromkeys(matrix):
        log = simulate(make_controller(law, settings.control_period), load_plant(case), settings)
        errors[f"{law}.{case}"] = max_error_after(log["t"], log["x"])
    return errors


def run_error(run: Mapping[str, Any]) -> float:
    """max |e1| after 0.5 s of a graph run, from its trace."""
    with np.load(Path(run["run_dir"]) / "trace.npz") as data:
        return max_error_after(data["t"], data["x"])


def timing_figures(runs: Sequence[Mapping[str, Any]], load: str, layout: str) -> dict[str, Any]:
    """Samples, commands on time, latency and lateness of the real-time runs of one layout and
    load (every value one run; targets must hold in every run)."""
    from servo_sil.interfaces import JOINT_STATE_TOPIC
    from servo_sim.simulation import sample_count

    published, expected, recorded, lost, shares, on_time = [], [], [], [], [], []
    late, missing = [], []
    latency: dict[str, list[float | None]] = {"p50": [], "p99": [], "max": []}
    lateness: dict[str, list[float | None]] = {"p50": [], "p99": [], "max": []}
    for run in runs:
        s = stats_of(run)
        settings = json.loads((Path(run["run_dir"]) / "settings.json").read_text())
        period = float(settings["control_period"])
        want = sample_count(float(settings["duration"]), period)
        # The simulator's own count, checked against what its publisher counted (which also
        # holds the final state published after the last step).
        count = s.samples_published
        counted = published_counts(Path(run["run_dir"])).get(JOINT_STATE_TOPIC)
        if counted is not None:
            count = min(count, counted)
        published.append(count)
        expected.append(want)
        shares.append(100.0 * count / want)
        if run.get("bag"):
            got = sample_stamps(Path(run["bag"]), JOINT_STATE_TOPIC, period, want)["samples"]
            recorded.append(100.0 * got / want)
        if run.get("loss"):
            lost.append(run["loss"]["lost"])
        on_time.append(100.0 * s.mux.commands_on_time / s.steps)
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
            lambda v, t=target: v >= t,
            "min",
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
) -> dict[str, Any]:
    """Real-time max |e1| after 0.5 s per law and case, and its ratio to the lockstep figure."""
    figures: dict[str, Any] = {}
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
            f"{what}: max |e1| after 0.5 s (lockstep {reference:.3g})", "rad", errors,
            f"<= {limit:g} x lockstep{bound}",
            lambda v, r=reference, x=limit, law=law: v <= x * r
            and (law != "dsmc" or v <= DSMC_BOUND_RAD),
            "max",
        )  # fmt: skip
        figures[f"{key}.over_lockstep"] = figure(
            f"{what}: max |e1| / lockstep", "x", [e / reference for e in errors],
            f"<= {limit:g}", lambda v, x=limit: v <= x, "max",
        )  # fmt: skip
    return figures


def measure_realtime(options: BenchOptions, loaded: bool, say: Say = print) -> dict[str, Any]:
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
                    say(f"  real time {duration:g} s, {load} ({index}/{total}): {layout},"
                        f" {law} {case}")  # fmt: skip
                    run = graph_run(options, name, "realtime", duration, True, layout, say,
                                    controller=law, case=case)  # fmt: skip
                    s = stats_of(run)
                    say(
                        f"    {s.mux.commands_on_time}/{s.steps} commands on time, max |e1|"
                        f" {run_error(run):.3g} rad (lockstep {lockstep[f'{law}.{case}']:.3g}),"
                        f" {run.get('loss', {}).get('lost')} messages lost"
                    )
                    runs.append(run)
    figures: dict[str, Any] = {}
    for layout in options.layouts:
        mine = [r for r in runs if r["layout"] == layout]
        figures.update(timing_figures(mine, load, layout))
        figures.update(quality_figures(mine, load, layout, lockstep))
    return {"figures": figures, "runs": runs}


# -- recorder -------------------------------------------------------------------------------
def recorder_figures(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Sustained recording rate (lockstep runs) and messages lost over every recorded run."""
    recorded = [r for r in runs if r.get("loss")]
    lockstep = [r for r in recorded if r["clock_mode"] == "lockstep" and not r.get("live_client")]
    rates = [r["loss"]["recorded"] / float(r["stats"]["wall_seconds"]) for r in lockstep]
    realtime = [r for r in recorded if r["clock_mode"] == "realtime"]
    rt_rates = [r["loss"]["recorded"] / float(r["stats"]["wall_seconds"]) for r in realtime]
    return {
        "recorder.messages_per_s_lockstep": figure(
            "recorder, every graph topic, lockstep runs: bag messages / wall s", "msg/s", rates
        ),
        "recorder.messages_per_s_realtime": figure(
            "recorder, every graph topic, real-time runs: bag messages / wall s",
            "msg/s",
            rt_rates,
        ),
        "recorder.messages_recorded": figure(
            f"messages recorded ({len(recorded)} recorded runs)",
            "msg",
            [sum(r["loss"]["recorded"] for r in recorded)],
        ),
        "recorder.messages_lost": figure(
            f"messages lost: published - recorded, per topic ({len(recorded)} runs)",
            "msg",
            [sum(r["loss"]["lost"] for r in recorded)],
            "0",
            lambda v: v == 0,
        ),
    }


# -- replay ---------------------------------------------------------------------------------
def received_errors(original: Path, replayed: Path) -> dict[str, Any]:
    """Timing error of a recorded replay (at rate 1) against the original bag, per message (ms).

    Messages are paired per topic in order; ``d_i`` = replayed log time - original log time.
    Its median is the constant offset (replay start, typical latency); the error of a
    message is ``d_i - median(d)``. Returns the summary of ``|error|`` and the pairing counts.
    """
    from servo_sil.bag.reader import BagReader

    def times(path: Path) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        with BagReader(path) as reader:
            for message in reader.messages():
                out.setdefault(message.topic, []).append(message.log_time_ns)
        return out

    a, b = times(original), times(replayed)
    diffs: list[np.ndarray] = []
    unpaired = 0
    for topic, ta in a.items():
        tb = b.get(topic, [])
        n = min(len(ta), len(tb))
        unpaired += abs(len(ta) - len(tb))
        if n:
            diffs.append(np.asarray(tb[:n], dtype=np.int64) - np.asarray(ta[:n], dtype=np.int64))
    if not diffs:
        return {"summary_ms": None, "unpaired": unpaired}
    d = np.concatenate(diffs).astype(float) / 1e6
    return {"summary_ms": summarize(np.abs(d - np.median(d))), "unpaired": unpaired}


def measure_replay(options: BenchOptions, bag: Path, say: Say = print) -> dict[str, Any]:
    """Replay ``bag`` (in this process) to a recorder subscribed to every topic.

    The player reports each message's publish time minus its schedule; the recorder's bag of
    the replay gives the same stream as a subscriber receives it.
    """
    from servo_sil.bag.player_node import PlayOptions, play_bag
    from servo_sil.bag.reader import BagReader
    from servo_sil.bag.recorder_node import recorder_command, wait_for_recorder
    from servo_sil.processes import ProcessGroup, fresh_domain_id, ros_environment

    with BagReader(bag) as reader:
        topics = list(reader.topics)
        span = reader.duration_ns / 1e9
    folder = options.work_dir / "replay"
    folder.mkdir(parents=True, exist_ok=True)
    output = folder / "replayed_bag"
    ready = folder / "recorder_ready.json"
    domain = fresh_domain_id()
    env = ros_environment(domain, folder / "ros_log")
    say(f"  replay of {bag.name} ({span:.1f} s, {len(topics)} topics) to a recorder")
    group = ProcessGroup(env, log_dir=folder / "logs")
    try:
        recorder = group.start(
            "bag_recorder", recorder_command(output, topics=topics, ready_file=ready)
        )
        play = PlayOptions(wait_for_subscribers=True, wait_timeout=30.0, delay=0.5)
        ros_vars = {k: v for k, v in env.items() if k.startswith("ROS_")}
        messages: list[str] = []
        with environ(ros_vars):
            # The recorder subscribes once it sees the player's publishers; the player waits
            # for a subscriber on every topic, then for the recorder's ready file.
            report = play_bag(bag, play, say=messages.append)
        wait_for_recorder(ready, timeout=5.0, process=recorder)
        if report.interrupted:
            raise BenchError("replay interrupted")
        for line in messages:
            say("    " + line)
    finally:
        group.stop_all()
    if recorder.popen.returncode not in (0, None):
        raise BenchError(
            f"the recorder of the replay exited with status {recorder.popen.returncode}"
            f" (log: {recorder.log_path})"
        )
    errors = np.asarray(report.errors_ns, dtype=float) / 1e6
    played = summarize(errors)
    accounting = loss_accounting(report.published, bag_counts(output))
    received = received_errors(bag, output)
    say(
        f"    {report.message_count} messages in {report.elapsed_s:.2f} s; publish - schedule"
        f" p99 {format_value(played['p99'] if played else None)} ms;"
        f" {accounting['lost']} not received"
    )
    rec = received["summary_ms"] or {}
    return {
        "replay.messages": figure(
            f"replay of a {span:.1f} s real-time bag: messages republished",
            "msg",
            [report.message_count],
        ),
        "replay.timing_error_p50": figure(
            "replay publish time - bag schedule p50", "ms", [played and played["p50"]]
        ),
        "replay.timing_error_p99": figure(
            "replay publish time - bag schedule p99", "ms", [played and played["p99"]]
        ),
        "replay.timing_error_max": figure(
            "replay publish time - bag schedule max", "ms", [played and played["max"]]
        ),
        "replay.received_error_p50": figure(
            "replay as received by a recorder: |timing error| vs the bag p50",
            "ms",
            [rec.get("p50")],
        ),
        "replay.received_error_p99": figure(
            "replay as received by a recorder: |timing error| vs the bag p99",
            "ms",
            [rec.get("p99")],
        ),
        "replay.messages_lost": figure(
            "replay: published - received by the recorder",
            "msg",
            [accounting["lost"]],
            "0",
            lambda v: v == 0,
        ),
    }


# -- startup --------------------------------------------------------------------------------
_STARTING = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*servo_simulator[^\]]*\]: starting:")


def first_step_time(stats: Mapping[str, Any] | None, log: Path) -> float | None:
    """Wall-clock time (s since the epoch) of the first simulated step.

    ``first_step_wall_time`` of the simulator's statistics; else the time stamp of its
    ``starting:`` log line (logged just before step 0).
    """
    if stats and stats.get("first_step_wall_time") is not None:
        return float(stats["first_step_wall_time"])
    if log.exists():
        match = _STARTING.search(log.read_text(errors="replace"))
        if match:
            return float(match.group(1))
    return None


def measure_startup(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """``python -m servo_sil run`` as a user starts it: to the first step and to a clean exit."""
    duration = options.startup_duration
    root = options.work_dir / "startup"
    env = dict(os.environ)
    env.update(
        {
            "SERVO_SIL_RUNS_ROOT": str(root / "runs"),
            "SERVO_SIL_BAGS_ROOT": str(root / "bags"),
            "PYTHONUNBUFFERED": "1",
        }
    )
    env.pop("ROS_DOMAIN_ID", None)
    to_first: list[float] = []
    to_exit: list[float] = []
    shutdown: list[float] = []
    n = options.repetitions
    for i in range(n):
        name = f"startup_{i + 1}"
        command = [
            sys.executable,
            "-m",
            "servo_sil",
            "run",
            "--controller",
            options.controller,
            "--duration",
            f"{duration:g}",
            "--name",
            name,
            "--layout",
            options.layouts[0],
            *(f"--set={k}={v}" for k, v in options.overrides.items()),
        ]
        root.mkdir(parents=True, exist_ok=True)
        output = root / f"{name}.out"
        with open(output, "wb") as out:
            wall0 = time.time()
            mono0 = time.monotonic()
            proc = subprocess.Popen(
                command, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )
            try:
                code = proc.wait(timeout=120 + 30 * duration)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                raise BenchError(
                    f"servo-sil run did not finish in time (output: {output})"
                ) from None
            elapsed = time.monotonic() - mono0
        if code != 0:
            raise BenchError(f"servo-sil run exited with status {code} (output: {output})")
        run_dir = root / "runs" / name
        stats_path = run_dir / "simulator_stats.json"
        stats = json.loads(stats_path.read_text()) if stats_path.exists() else None
        logs = [run_dir / "logs" / f"{n}.log" for n in (SIMULATOR_NODE, COMPOSED_PROCESS)]
        first = first_step_time(stats, next((p for p in logs if p.exists()), logs[0]))
        if first is None:
            raise BenchError(f"no first-step time in {stats_path} or the simulator's log")
        to_first.append(first - wall0)
        to_exit.append(elapsed)
        if stats is not None:
            shutdown.append(elapsed - (first - wall0) - float(stats["wall_seconds"]))
        say(
            f"  startup {i + 1}/{n}: first step after {to_first[-1]:.2f} s, exit 0 after"
            f" {elapsed:.2f} s"
        )
    return {
        "startup.to_first_step_s": figure(
            "servo-sil run (subprocess start) to the first simulated step", "s", to_first
        ),
        "startup.to_clean_exit_s": figure(
            f"servo-sil run --duration {duration:g} (recorded) to exit status 0", "s", to_exit
        ),
        "startup.shutdown_s": figure(
            "last step to exit (drain, stop in order, bag closed)", "s", shutdown
        ),
    }


# -- everything -----------------------------------------------------------------------------
def run_benchmark(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """Every measurement, in one go; returns machine, settings, figures and the graph runs."""
    from servo_sil.live.bench import measure_live

    started = time.monotonic()
    machine = machine_info()
    figures: dict[str, Any] = {}
    runs: list[dict[str, Any]] = []
    sections: dict[str, tuple[str, Callable[[], dict[str, Any]]]] = {
        "core": ("offline core", lambda: measure_core(options, say)),
        "sweep": ("sweep", lambda: measure_sweep(options, say)),
        "sweep-large": ("sweep, 100,000 plants", lambda: measure_sweep_large(options, say)),
        "tune": ("tune", lambda: measure_tune(options, say)),
        "floors": ("rclpy round trips (the floors)", lambda: measure_round_trip(options, say)),
        "lockstep": ("lockstep", lambda: measure_lockstep(options, figures, say)),
        "realtime-idle": ("real time, idle", lambda: measure_realtime(options, False, say)),
        "realtime-loaded": ("real time, loaded", lambda: measure_realtime(options, True, say)),
        "live": ("live view", lambda: measure_live(options, say)),
        "recorder": ("recorder", lambda: recorder_figures(runs)),
        "replay": ("replay", lambda: measure_replay(options, _replay_bag(runs), say)),
        "startup": ("startup", lambda: measure_startup(options, say)),
    }
    if options.network:
        from servo_sil.bench_network import measure_network

        sections["network"] = (
            "two hosts (network namespaces)",
            lambda: measure_network(options, say),
        )
    if unknown := sorted(set(options.only) - set(sections)):
        raise BenchError(f"no benchmark section {', '.join(unknown)}; known: {', '.join(sections)}")
    chosen = [key for key in sections if not options.only or key in options.only]
    steps = [sections[key] for key in chosen]
    for index, (title, step) in enumerate(steps, 1):
        if title in ("recorder", "replay") and not runs:
            say(f"[{index}/{len(steps)}] {title}: skipped (no graph runs in this benchmark)")
            continue
        say(f"[{index}/{len(steps)}] {title} ({time.monotonic() - started:.0f} s so far)")
        result = step()
        if "figures" in result:
            figures.update(result["figures"])
            runs.extend(result["runs"])
        else:
            figures.update(result)
    return {
        "machine": machine,
        "settings": options.to_json(),
        "command": command_line(options),
        "elapsed_s": time.monotonic() - started,
        "load_average_at_end": _load_average(),
        "figures": figures,
        "runs": runs,
    }


def command_line(options: BenchOptions) -> str:
    """The ``servo-sil bench`` command line that gives these options."""
    words = ["servo-sil bench"]
    if options.quick:
        words.append("--quick")
    if options.repeat is not None:
        words.append(f"--repeat {options.repeat}")
    if options.quality_repeat != 1:
        words.append(f"--quality-repeat {options.quality_repeat}")
    if set(options.layouts) != set(LAYOUTS):
        words.append(f"--layout {' '.join(options.layouts)}")
    words += [f"--set {k}={v}" for k, v in options.overrides.items()]
    if options.network:
        words.append("--network")
    return " ".join(words)


def _replay_bag(runs: Sequence[Mapping[str, Any]]) -> Path:
    for run in runs:
        if run["clock_mode"] == "realtime" and run.get("bag") and "_idle_" in run["name"]:
            return Path(run["bag"])
    raise BenchError("no real-time bag to replay")


def section_of(key: str) -> str:
    """Report section of a figure key (``realtime.idle.x`` -> ``realtime idle``)."""
    head, _, rest = key.partition(".")
    if head in ("realtime", "quality"):
        return f"{head} {rest.partition('.')[0]}"
    return head


def _cell(value: Any) -> str:
    if isinstance(value, float) and abs(value) >= 1e4:
        return f"{value:,.0f}"
    return format_value(value)


def figure_rows(figures: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Table rows: figure, value, unit, runs, min, median, max, target."""
    rows = []
    order = {name: i for i, name in enumerate(SECTIONS)}
    keyed = sorted(figures.items(), key=lambda kv: order.get(section_of(kv[0]), len(order)))
    for _key, f in keyed:
        target = f["target"] or ""
        if f["meets"] is not None:
            target = f"{target} ({'met' if f['meets'] else 'MISSED'})"
        rows.append(
            [
                f["label"],
                _cell(f["value"]),
                f["unit"],
                str(f["repetitions"]),
                _cell(f["min"]),
                _cell(f["median"]),
                _cell(f["max"]),
                target,
            ]
        )
    return rows


def markdown_report(result: Mapping[str, Any]) -> str:
    """The machine, the command and the table of every figure, as Markdown."""
    m = result["machine"]
    lines = [
        f"`{result['command']}` on {m['cores']} cores ({m['cpu']}), {m['os']}; Python"
        f" {m['python']}, rclpy {m['rclpy']}, numpy {m['numpy']}, {m['rmw']}; git"
        f" {m['git_revision']}; {m['date']}; {result['elapsed_s']:.0f} s in all; load average"
        f" (1, 5, 15 min) {m['load_average_at_start']} at start,"
        f" {result.get('load_average_at_end')} at the end.",
        "",
        markdown_table(
            ("figure", "value", "unit", "runs", "min", "median", "max", "target"),
            figure_rows(result["figures"]),
        ),
    ]
    missed = [f["label"] for f in result["figures"].values() if f["meets"] is False]
    if missed:
        lines += ["", "Missed targets: " + "; ".join(missed) + "."]
    return "\n".join(lines)


def json_ready(value: Any) -> Any:
    """``value`` with non-finite floats as None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value
