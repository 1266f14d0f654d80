"""Every suite of the benchmark in one go, on one machine."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from servo_sil.bench.figures import Figures
from servo_sil.bench.lockstep import measure_lockstep, measure_requests
from servo_sil.bench.machine import load_average, machine_info
from servo_sil.bench.offline import measure_core, measure_sweep, measure_sweep_large, measure_tune
from servo_sil.bench.options import BenchError, BenchOptions, Say, command_line
from servo_sil.bench.realtime import measure_realtime
from servo_sil.bench.recorder import recorder_figures
from servo_sil.bench.replay import measure_replay
from servo_sil.bench.round_trip import measure_round_trip
from servo_sil.bench.soak import measure_soak
from servo_sil.bench.startup import measure_startup
from servo_sil.graph.processes import StopRequestedError

#: Sections measured only when asked for (``--only``): the soak takes 2 x 300 s.
OPT_IN_SECTIONS = ("soak",)


def run_benchmark(options: BenchOptions, say: Say = print) -> dict[str, Any]:
    """Every measurement, in one go; returns machine, settings, figures and the graph runs."""
    from servo_sil.bench.live import measure_live
    from servo_sil.live import live_extra_problem

    started = time.monotonic()
    machine = machine_info()
    figures: Figures = {}
    runs: list[dict[str, Any]] = []
    sections: dict[str, tuple[str, Callable[[], Mapping[str, Any]]]] = {
        "core": ("offline core", lambda: measure_core(options, say)),
        "sweep": ("sweep", lambda: measure_sweep(options, say)),
        "sweep-large": ("sweep, 100,000 plants", lambda: measure_sweep_large(options, say)),
        "tune": ("tune", lambda: measure_tune(options, say)),
        "floors": ("rclpy round trips (the floors)", lambda: measure_round_trip(options, say)),
        "lockstep": ("lockstep", lambda: measure_lockstep(options, figures, say)),
        "requests": ("parameter requests", lambda: measure_requests(options, say)),
        "realtime-idle": ("real time, idle", lambda: measure_realtime(options, False, say)),
        "realtime-loaded": ("real time, loaded", lambda: measure_realtime(options, True, say)),
        "live": ("live view", lambda: measure_live(options, say)),
        "recorder": ("recorder", lambda: recorder_figures(runs)),
        "replay": ("replay", lambda: measure_replay(options, _replay_bag(runs), say)),
        "startup": ("startup", lambda: measure_startup(options, say)),
    }
    sections["soak"] = ("soak: memory of a long run", lambda: measure_soak(options, say))
    if options.network:
        from servo_sil.bench.network import measure_network

        sections["network"] = (
            "two hosts (network namespaces)",
            lambda: measure_network(options, say),
        )
    if unknown := sorted(set(options.only) - set(sections)):
        raise BenchError(f"no benchmark section {', '.join(unknown)}; known: {', '.join(sections)}")
    chosen = [
        key
        for key in sections
        if key in options.only or (not options.only and key not in OPT_IN_SECTIONS)
    ]
    if "live" in chosen and (problem := live_extra_problem("the live view section")):
        if options.only:
            raise BenchError(problem)
        say(f"live view: skipped ({problem})")
        chosen.remove("live")
    steps = [sections[key] for key in chosen]
    done: list[str] = []

    def report() -> dict[str, Any]:
        return {
            "machine": machine,
            "settings": options.to_json(),
            "command": command_line(options),
            "elapsed_s": time.monotonic() - started,
            "load_average_at_end": load_average(),
            "figures": figures,
            "runs": runs,
            "sections_done": list(done),
        }

    for index, (title, step) in enumerate(steps, 1):
        try:
            if title in ("recorder", "replay") and not runs:
                say(f"[{index}/{len(steps)}] {title}: skipped (no graph runs in this benchmark)")
                continue
            say(f"[{index}/{len(steps)}] {title} ({time.monotonic() - started:.0f} s so far)")
            result = step()
        except StopRequestedError as stop:
            raise BenchStoppedError(stop.signum, title, report()) from None
        if "figures" in result:
            figures.update(result["figures"])
            runs.extend(result["runs"])
        else:
            figures.update(result)
        done.append(title)
    return report()


class BenchStoppedError(StopRequestedError):
    """A stop signal ended the benchmark during ``section``; ``result`` holds the sections
    that finished (``sections_done``), as :func:`run_benchmark` returns them."""

    def __init__(self, signum: int, section: str, result: dict[str, Any]) -> None:
        super().__init__(signum)
        self.section = section
        self.result = result


def _replay_bag(runs: Sequence[Mapping[str, Any]]) -> Path:
    for run in runs:
        if run["clock_mode"] == "realtime" and run.get("bag") and "_idle_" in run["name"]:
            return Path(run["bag"])
    raise BenchError("no real-time bag to replay")
