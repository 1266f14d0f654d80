"""The startup suite: ``python -m servo_sil run`` to the first step and to a clean exit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.options import BenchError, BenchOptions, Say
from servo_sil.graph.run_folder import RunFolder


def first_step_time(folder: RunFolder) -> float | None:
    """Wall-clock time (s since the epoch) of the first simulated step.

    ``first_step_wall_time`` of the simulator's statistics; else the wall time in its start
    signal (``simulator.ready``, written just before step 0).
    """
    stats = folder.read_stats()
    if stats and stats.get("first_step_wall_time") is not None:
        return float(stats["first_step_wall_time"])
    if folder.started():
        return float(json.loads(folder.ready.read_text())["wall_time"])
    return None


def measure_startup(options: BenchOptions, say: Say = print) -> Figures:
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
        folder = RunFolder(root / "runs" / name)
        stats = folder.read_stats()
        first = first_step_time(folder)
        if first is None:
            raise BenchError(f"no first-step time in {folder.stats} or {folder.ready}")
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
