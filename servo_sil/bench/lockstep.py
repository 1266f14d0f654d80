"""The lockstep suite: real-time factor and time per step, per layout, beside the floors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from servo_sil.bench.figures import Figures, figure
from servo_sil.bench.harness import GraphSuite, describe, graph_run, stats_of
from servo_sil.bench.options import BenchOptions, Say
from servo_sil.bench.round_trip import LAYOUT_FLOOR

#: Lockstep real-time factor with recording, per layout.
LOCKSTEP_TARGET: dict[str, float] = {"separate": 4.0, "composed": 10.0}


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
) -> GraphSuite:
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
    what = f"lockstep {duration:g} s"
    figures: Figures = {}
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
            f"{what}, {name}: CPU time per step of the simulator's process",
            "us",
            cpu_us.get(tag, []),
        )
        if floor:
            figures[f"{key}.step_over_round_trip_{suffix}"] = figure(
                f"{name}: step / bare round trip p50 ({floor_key.replace('_', ', ')},"
                f" {floor:.0f} us)",
                "x",
                [v / floor for v in step_us[tag]],
            )
    stats = [stats_of(r) for r in runs]
    figures["lockstep.watchdog_steps"] = figure(
        "lockstep steps without a command in time (all runs)",
        "steps",
        [sum(s.mux.watchdog_steps for s in stats)],
        "0",
        lambda v: v == 0,
    )
    figures["lockstep.commands_missing"] = figure(
        "lockstep commands missing (all runs)",
        "commands",
        [sum(s.mux.commands_missing for s in stats)],
        "0",
        lambda v: v == 0,
    )
    return {"figures": figures, "runs": runs}
