"""The offline suites: the closed-loop core at Ts = h, the vectorised sweep, and the large
sweep and the tuner as subprocesses."""

from __future__ import annotations

import json
import time

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.harness import timed_command
from servo_sil.bench.options import BenchOptions, Say

SWEEP_TARGET_S = 10.0
CORE_TARGET_S = 5.0
TUNE_TARGET_S = 300.0
LARGE_SWEEP_SAMPLES = 100_000


# -- offline core -----------------------------------------------------------------------------
def measure_core(options: BenchOptions, say: Say = print) -> Figures:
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
def measure_sweep(options: BenchOptions, say: Say = print) -> Figures:
    """Wall time of the vectorised sweep of every registered controller."""
    from servo_control.registry import CONTROLLERS
    from servo_sim.sweep import run_sweep

    controllers = list(CONTROLLERS)
    n = options.sweep_samples
    start = time.perf_counter()
    result = run_sweep(controllers, samples=n, duration=options.sweep_duration)
    total = time.perf_counter() - start
    figures: Figures = {}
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


def measure_sweep_large(options: BenchOptions, say: Say = print) -> Figures:
    """``servo-sil sweep`` of the DSMC over 100,000 plants (quick: 5,000): time, peak memory."""
    n = 5000 if options.quick else LARGE_SWEEP_SAMPLES
    wall, peak = timed_command(
        ["sweep", "--controller", "dsmc", "--samples", str(n)], options.work_dir / "sweep_large.log"
    )
    say(f"  sweep dsmc: {n} plants in {wall:.1f} s, peak memory {peak:.0f} MB")
    label = f"servo-sil sweep --controller dsmc --samples {n} (2 s at 1 ms, chunks of plants)"
    return {
        "sweep_large.wall_s": figure(f"{label}: wall time", "s", [wall]),
        "sweep_large.peak_memory_mb": figure(f"{label}: peak resident memory", "MB", [peak]),
    }


def measure_tune(options: BenchOptions, say: Say = print) -> Figures:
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
            f"{label}: wall time (optimiser, judging, report)",
            "s",
            [wall],
            None if options.quick else f"<= {TUNE_TARGET_S:g} (about 5 min)",
            None if options.quick else (lambda v: v <= TUNE_TARGET_S),
        ),
        "tune.dsmc_peak_memory_mb": figure(f"{label}: peak resident memory", "MB", [peak]),
        "tune.dsmc_worst_fresh_rad": figure(
            f"tuned dsmc: worst max|e1| after 0.5 s, fresh draw of"
            f" {int(data['settings']['check_samples'])} plants",
            "rad",
            [worst],
        ),
    }
