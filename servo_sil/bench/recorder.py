"""The recorder suite: recording rate and messages lost over every recorded run."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from servo_sil.bench.figures import Figures, figure


def recorder_figures(runs: Sequence[Mapping[str, Any]]) -> Figures:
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
