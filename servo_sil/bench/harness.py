"""The benchmark's run harness: timed subprocesses, SIL graph runs through the launcher, bag
accounting, CPU load and the control error of a run."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from servo_sil import exit_status
from servo_sil.bench.figures import Figures
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.graph.processes import StopRequestedError, StopSignals
from servo_sil.graph.run_folder import RunFolder
from servo_sil.ros.stamps import NANOSECONDS, header_stamp_ns
from servo_sim.run_statistics import RunStatistics


class GraphSuite(TypedDict):
    """What a suite of graph runs returns: its figures and the runs (statistics, bag, loss)."""

    figures: Figures
    runs: list[dict[str, Any]]


def timed_command(arguments: Sequence[str], log: Path) -> tuple[float, float]:
    """Wall time (s) and peak resident memory (MB) of ``python -m servo_sil ARGUMENTS``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with log.open("w") as out:
        child = subprocess.Popen(
            [sys.executable, "-m", "servo_sil", *arguments], stdout=out, stderr=subprocess.STDOUT
        )
        _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - start
    if child.returncode != 0:
        raise BenchError(
            f"servo-sil {' '.join(arguments)} failed (status {child.returncode}): see {log}"
        )
    return wall, usage.ru_maxrss / 1024.0  # Linux: kB


def set_environ(values: Mapping[str, str | None]) -> None:
    """Set environment variables; a None value removes the variable."""
    for name, value in values.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@contextlib.contextmanager
def environ(values: Mapping[str, str | None]) -> Iterator[None]:
    """Set (or with None remove) environment variables for the duration of the block."""
    saved = {name: os.environ.get(name) for name in values}
    try:
        set_environ(values)
        yield
    finally:
        set_environ(saved)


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

    period_ns = round(period * NANOSECONDS)
    seen: set[int] = set()
    off_grid = 0
    with BagReader(bag) as reader:
        for _topic, _t, msg in reader.decoded([topic]):
            stamp = header_stamp_ns(msg)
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
    domain_id: int | None = None,
) -> dict[str, Any]:
    """One SIL run through :func:`servo_sil.graph.launch.launch`; its statistics and bag accounting.

    ``overrides`` are added to ``options.overrides`` (parameters of every node).

    Raises :class:`BenchError` naming the run and its log folder when the run fails.
    """
    from servo_sil.graph.launch import launch
    from servo_sil.graph.spec import GraphRun

    run = GraphRun(
        controller=controller or options.controller,
        case=case,
        duration=duration,
        clock_mode=clock_mode,
        record=record,
        name=name,
        layout=layout,
        recorder_joins=recorder_joins,
        domain_id=options.domain_id if domain_id is None else domain_id,
        runs_root=options.work_dir / "runs",
        bags_root=options.work_dir / "bags",
        overrides={**options.overrides, **(overrides or {})},
        live=live,
    )

    def quiet(line: str) -> None:
        if not line.lstrip().startswith("progress"):
            say("    " + line)

    outcome = launch(run, say=quiet)
    if outcome.status - 128 in {int(s) for s in StopSignals.SIGNALS}:
        raise StopRequestedError(outcome.status - 128)  # the run was stopped: stop the bench
    # A loop beyond its health limits (exit status 3) is a measurement here, not a failure.
    if outcome.status not in (exit_status.OK, exit_status.LOOP_HEALTH) or outcome.stats is None:
        details = "; ".join(outcome.failures) or f"status {outcome.status}, no statistics"
        logs = RunFolder(outcome.run_dir).logs
        raise BenchError(f"graph run {name} failed: {details} (logs: {logs})")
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


def stats_of(run: Mapping[str, Any]) -> RunStatistics:
    """The typed statistics record of a benchmark run."""
    return RunStatistics.from_json(run["stats"])


def describe(run: Mapping[str, Any]) -> str:
    s = stats_of(run)
    text = f"real-time factor {s.real_time_factor:.3g} ({s.wall_seconds:.2f} s stepping)"
    if run.get("loss"):
        text += f", {run['loss']['recorded']} messages recorded, {run['loss']['lost']} lost"
    return text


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


def run_error(run: Mapping[str, Any]) -> float:
    """max |e1| after 0.5 s of a graph run, from its trace."""
    with np.load(RunFolder(Path(run["run_dir"])).trace) as data:
        return max_error_after(data["t"], data["x"])
