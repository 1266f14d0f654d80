"""The soak section: the memory of every process of a long run (``servo-sil bench --only soak``).

A run of ``--soak-duration`` s (300 s by default) in real time in each layout measured
(``--layout``), and one as long in lockstep (composed; recording on), with the resident memory
(``VmRSS``) of every process of the run sampled every second from ``/proc``, and the step the
simulator is at (its publish ledger). The growth of each process is its RSS at the last sample
taken while the simulator stepped minus its RSS :data:`WARM_UP` s of simulated time into the run
(start-up, the first chunks and caches, the streams' 10 s histories); per step, over the steps
between those samples. The target: at most
5 MB, or at most 64 B per step where a per-step trace is kept (the simulator's latency and
lateness samples, 16 B per step, are the trace's).

Not part of the default benchmark (it takes the duration once per layout, and more): ask for
it with ``--only soak``.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_sil import exit_status, interfaces
from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.graph.run_folder import RunFolder

#: Seconds of the run after which the baseline is taken.
WARM_UP = 10.0
#: Seconds between two samples.
SAMPLE_INTERVAL = 1.0
#: The targets: growth after the warm-up, bytes; per step where a trace is kept.
GROWTH_LIMIT = 5 * 2**20
BYTES_PER_STEP_LIMIT = 64


def rss_bytes(pid: int) -> int | None:
    """Resident memory of ``pid`` (``VmRSS``), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        return None
    return None


@dataclass
class Sample:
    """One look: seconds since the first step, the simulator's step, RSS per process."""

    t: float
    step: int
    rss: dict[str, int]


@dataclass
class MemorySampler:
    """Samples a run's processes (``pids.json``) from a thread while the simulator steps."""

    folder: RunFolder
    interval: float = SAMPLE_INTERVAL
    samples: list[Sample] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self, _processes: object = None) -> None:
        """Start sampling (a ``launch`` ``on_started`` hook)."""
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def step(self) -> int:
        """The simulator's step now (states it published)."""
        return self.folder.states_published(interfaces.GraphNames()) or 0

    def _run(self) -> None:
        while not self._stop.is_set() and not self.folder.started():
            time.sleep(0.05)
        started = time.monotonic()
        last_step = -1
        while not self._stop.wait(self.interval if self.samples else 0.0):
            try:
                pids = json.loads(self.folder.pids.read_text())
            except (OSError, ValueError):
                continue
            step = self.step()
            if step == last_step:  # not stepping (yet, or any more)
                continue
            last_step = step
            rss = {name: value for name, pid in pids.items() if (value := rss_bytes(pid))}
            self.samples.append(Sample(time.monotonic() - started, step, rss))


def growth(
    samples: list[Sample],
    warm_up: float = WARM_UP,
    period: float = 1e-3,
    steps: int | None = None,
) -> dict[str, dict[str, float]]:
    """Per process: RSS once the run is ``warm_up`` s of simulated time in (steps of
    ``period``) and at its last sample while it stepped (up to step ``steps``: the final state
    and the end figures, computed from the trace's arrays, are after), growth (bytes), steps
    and bytes per step between."""
    if steps is not None:
        samples = [s for s in samples if s.step <= steps]
    first = next((s for s in samples if s.step * period >= warm_up), None)
    if first is None:
        return {}
    found = {}
    for name, start in first.rss.items():
        end = next((s for s in reversed(samples) if name in s.rss), first)
        steps = end.step - first.step
        if steps <= 0:
            continue
        grown = end.rss[name] - start
        found[name] = {
            "baseline_bytes": start,
            "end_bytes": end.rss[name],
            "growth_bytes": grown,
            "seconds": end.t - first.t,
            "steps": steps,
            "bytes_per_step": grown / steps,
        }
    return found


def soak_run(
    options: BenchOptions,
    clock_mode: str,
    duration: float,
    say: Say,
    warm_up: float = WARM_UP,
    interval: float = SAMPLE_INTERVAL,
    layout: str = "composed",
) -> dict[str, Any]:
    """One long run, sampled every ``interval`` s; its statistics, samples and the growth of
    each process after ``warm_up`` s."""
    from servo_sil.graph.launch import launch
    from servo_sil.graph.spec import GraphRun

    run = GraphRun(
        controller=options.controller,
        clock_mode=clock_mode,
        duration=duration,
        layout=layout,
        name=f"soak_{clock_mode}_{layout}",
        runs_root=options.work_dir / "runs",
        bags_root=options.work_dir / "bags",
        overrides=dict(options.overrides),
    )
    sampler = MemorySampler(run.folder, interval)

    def quiet(line: str) -> None:
        if not line.lstrip().startswith("progress"):
            say("    " + line)

    try:
        outcome = launch(run, say=quiet, on_started=sampler.start)
    finally:
        sampler.stop()
    if outcome.status not in (exit_status.OK, exit_status.LOOP_HEALTH) or outcome.stats is None:
        details = "; ".join(outcome.failures) or f"status {outcome.status}"
        raise BenchError(f"soak run {run.name} failed: {details} (logs: {run.folder.logs})")
    period = float(outcome.stats["simulated_seconds"]) / max(1, int(outcome.stats["steps"]))
    found = growth(sampler.samples, warm_up, period, int(outcome.stats["steps"]))
    for name, g in found.items():
        say(
            f"    {name}: {g['baseline_bytes'] / 2**20:.1f} -> {g['end_bytes'] / 2**20:.1f} MB"
            f" over {g['steps']} steps, {g['seconds']:.0f} s ({g['bytes_per_step']:.1f} B per"
            " step)"
        )
    return {
        "name": run.name,
        "clock_mode": clock_mode,
        "layout": layout,
        "duration_s": duration,
        "stats": outcome.stats,
        "samples": [[s.t, s.step, s.rss] for s in sampler.samples],
        "growth": found,
    }


def within_target(g: Mapping[str, float]) -> bool:
    """At most 5 MB of growth, or at most 64 B per step."""
    return g["growth_bytes"] <= GROWTH_LIMIT or g["bytes_per_step"] <= BYTES_PER_STEP_LIMIT


def measure_soak(options: BenchOptions, say: Say) -> dict[str, Any]:
    """The soak section's figures (growth of every process of each run) and its runs: a
    real-time run in each layout measured, and a lockstep run (composed when measured)."""
    figures: Figures = {}
    runs = []
    lockstep = "composed" if "composed" in options.layouts else options.layouts[0]
    plan = [("realtime", layout) for layout in options.layouts] + [("lockstep", lockstep)]
    for clock, layout in plan:
        result = soak_run(options, clock, options.soak_duration, say, layout=layout)
        runs.append(result)
        for name, g in result["growth"].items():
            record = figure(
                f"soak, {clock} {layout} {options.soak_duration:g} s: RSS growth of {name} after"
                f" {WARM_UP:g} s ({g['bytes_per_step']:.1f} B per step)",
                "MB",
                [g["growth_bytes"] / 2**20],
                "<= 5 MB or <= 64 B/step",
            )
            record["meets"] = within_target(g)
            figures[f"soak.{clock}.{layout}.{name}.growth_MB"] = record
    return {"figures": figures, "runs": runs}
