"""``servo-sil bench``: every figure present, with its unit, and sane (speeds are not asserted)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from servo_control.registry import CONTROLLERS
from servo_sil.bench import (
    BenchError,
    BenchOptions,
    figure,
    figure_rows,
    loss_accounting,
    markdown_report,
    run_benchmark,
    section_of,
)

LAYOUTS = ("separate", "composed")
TIMING = {
    "samples_published": "samples",
    "samples_expected": "samples",
    "samples_share": "%",
    "samples_recorded_share": "%",
    "messages_lost": "msg",
    "commands_on_time_share": "%",
    "tick_floor": "%",
    "on_time_below_floor": "points",
    "commands_late": "commands",
    "commands_missing": "commands",
    **{f"{name}_{stat}": "ms" for name in ("command_latency", "publish_lateness")
       for stat in ("p50", "p99", "max")},
}  # fmt: skip

#: Every figure of the benchmark and its unit (``--quick``: DSMC nominal in real time).
UNITS: dict[str, str] = {
    "core.closed_loop_wall_s": "s",
    "core.closed_loop_substeps_per_s": "substeps/s",
    "core.plant_substeps_per_s": "substeps/s",
    **{f"sweep.{name}.wall_s": "s" for name in CONTROLLERS},
    "sweep.total_wall_s": "s",
    "sweep_large.wall_s": "s",
    "sweep_large.peak_memory_mb": "MB",
    "tune.dsmc_wall_s": "s",
    "tune.dsmc_peak_memory_mb": "MB",
    "tune.dsmc_worst_fresh_rad": "rad",
    **{
        f"round_trip.{p}_{m}.{stat}_us": "us"
        for p in ("one", "two")
        for m in ("msg", "raw")
        for stat in ("p50", "p99")
    },
    **{f"round_trip.{layout}_rtf_ceiling": "x" for layout in LAYOUTS},
    **{
        f"lockstep.{layout}.{name}_{tag}": unit
        for layout in LAYOUTS
        for name, unit in (("rtf", "x"), ("step_us", "us"), ("cpu_us", "us"))
        for tag in ("recording", "no_recording", *(("recording_joined",) * (layout == "composed")))
    },
    **{
        f"lockstep.composed.of_ceiling_{exchange}_{tag}": "x"
        for exchange in ("probe", "graph")
        for tag in ("recording_joined", "no_recording")
    },
    "lockstep.separate.of_ceiling_round_trip_recording": "x",
    **{
        f"lockstep.ceiling.{exchange}.{recorder}.{name}": unit
        for exchange in ("probe", "graph")
        for recorder in ("none", "joined")
        for name, unit in (("rtf", "x"), ("step_us", "us"), ("cpu_us", "us"))
    },
    **{
        f"lockstep.budget.{table}.{row}": "us"
        for table in (
            "ceiling_probe_none",
            "ceiling_probe_joined",
            "ceiling_graph_none",
            "ceiling_graph_joined",
            "composed_recording_joined",
            "composed_no_recording",
            "separate_recording",
            "separate_no_recording",
        )
        for row in ("wait", "take", "publish", "law", "plant", "recorder", "services", "step")
    },
    "requests.count": "requests",
    "requests.answer_p50_ms": "ms",
    "requests.answer_p99_ms": "ms",
    "requests.answer_max_ms": "ms",
    "requests.speed_share": "x",
    "requests.live_count": "requests",
    "requests.live_answer_p50_ms": "ms",
    "requests.live_answer_p99_ms": "ms",
    "lockstep.watchdog_steps": "steps",
    "lockstep.commands_missing": "commands",
    **{
        f"realtime.{load}.{layout}.{name}": unit
        for load in ("idle", "loaded")
        for layout in LAYOUTS
        for name, unit in TIMING.items()
    },
    **{
        f"quality.{load}.{layout}.dsmc.nominal.{name}": unit
        for load in ("idle", "loaded")
        for layout in LAYOUTS
        for name, unit in (("max_e1", "rad"), ("over_lockstep", "x"))
    },
    "recorder.messages_per_s_lockstep": "msg/s",
    "recorder.messages_per_s_realtime": "msg/s",
    "recorder.messages_recorded": "msg",
    "recorder.messages_lost": "msg",
    "replay.messages": "msg",
    "replay.timing_error_p50": "ms",
    "replay.timing_error_p99": "ms",
    "replay.timing_error_max": "ms",
    "replay.received_error_p50": "ms",
    "replay.received_error_p99": "ms",
    "replay.messages_lost": "msg",
    "startup.to_first_step_s": "s",
    "startup.to_clean_exit_s": "s",
    "startup.shutdown_s": "s",
    "live.lockstep_rtf_off": "x",
    "live.lockstep_rtf_live": "x",
    "live.lockstep_rtf_live_all": "x",
    "live.lockstep_live_over_off": "x",
    "live.lockstep_live_all_over_off": "x",
    "live.client_joint_states": "msg",
    "live.client_joint_states_all": "msg",
    **{
        f"live.realtime_{tag}.{name}": unit
        for tag in ("off", "live")
        for name, unit in {
            "commands_on_time_share": "%",
            "command_latency_p99": "ms",
            "publish_lateness_p99": "ms",
        }.items()
    },
}

#: Figures that must be strictly positive (speeds, durations, counts of work done).
POSITIVE = {
    key
    for key, unit in UNITS.items()
    if unit in ("s", "substeps/s", "x", "msg/s")
    or key.endswith(("samples_published", "samples_expected", "messages_recorded", "max_e1"))
    or key == "replay.messages"
}


# -- pure helpers -------------------------------------------------------------------------------
def test_figure_median_and_range() -> None:
    f = figure("rtf", "x", [3.0, 1.0, 2.0], ">= 5", lambda v: v >= 5)
    assert (f["value"], f["min"], f["median"], f["max"], f["repetitions"]) == (
        2.0,
        1.0,
        2.0,
        3.0,
        3,
    )
    assert f["meets"] is False
    single = figure("lost", "msg", [0], "0", lambda v: v == 0)
    assert single["value"] == 0 and single["min"] is None and single["meets"] is True
    empty = figure("none", "ms", [None])
    assert empty["value"] is None and empty["repetitions"] == 0 and empty["meets"] is None


def test_loss_accounting_per_topic() -> None:
    loss = loss_accounting({"/a": 10, "/b": 5}, {"/a": 8, "/b": 5, "/c": 1})
    assert loss["lost"] == 2 and loss["extra"] == 1
    assert loss["topics"]["/a"] == {"published": 10, "recorded": 8}


def test_report_orders_sections_and_marks_targets() -> None:
    figures = {
        "startup.to_first_step_s": figure("startup", "s", [1.0]),
        "realtime.idle.samples_share": figure("samples", "%", [100.0], "100", lambda v: v >= 100),
        "core.closed_loop_wall_s": figure("core", "s", [2.0, 3.0], "<= 5", lambda v: v <= 5),
    }
    assert section_of("realtime.loaded.samples_share") == "realtime loaded"
    rows = figure_rows(figures)
    assert [r[0] for r in rows] == ["core", "samples", "startup"]
    assert rows[0][-1] == "<= 5 (met)" and rows[0][3] == "2"
    machine = dict.fromkeys(
        ("cores", "cpu", "os", "python", "rclpy", "numpy", "rmw", "git_revision", "date"), "x"
    )
    text = markdown_report(
        {
            "machine": {**machine, "load_average_at_start": None},
            "command": "servo-sil bench",
            "elapsed_s": 1.0,
            "figures": figures,
        }
    )
    assert "| figure" in text and "servo-sil bench" in text and "Missed" not in text


# -- the command ----------------------------------------------------------------------------------
Test = TypeVar("Test", bound=Callable[..., None])


def on_the_quick_bench(test: Test) -> Test:
    """The marks of a test that reads :func:`quick_bench`: ROS, slow, time for the bench run."""
    return pytest.mark.ros(pytest.mark.slow(pytest.mark.timeout(1000)(test)))


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``servo-sil bench --quick`` once for the module: its JSON, Markdown and stdout."""
    folder = tmp_path_factory.mktemp("bench")
    command = [
        sys.executable,
        "-m",
        "servo_sil",
        "bench",
        "--quick",
        "--json",
        str(folder / "bench.json"),
        "--md",
        str(folder / "bench.md"),
        "--work-dir",
        str(folder / "work"),
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return {
        "json": json.loads((folder / "bench.json").read_text()),
        "md": (folder / "bench.md").read_text(),
        "stdout": done.stdout,
        "stderr": done.stderr,
    }


@on_the_quick_bench
def test_every_figure_present_with_its_unit(quick_bench: dict[str, Any]) -> None:
    figures = quick_bench["json"]["figures"]
    assert set(UNITS) <= set(figures), f"missing: {sorted(set(UNITS) - set(figures))}"
    for key, unit in UNITS.items():
        f = figures[key]
        assert f["unit"] == unit, key
        assert f["label"], key
        assert f["repetitions"] >= 1, key
        assert isinstance(f["value"], int | float) and math.isfinite(f["value"]), key
        if f["repetitions"] > 1:
            assert f["min"] <= f["median"] <= f["max"], key
        if key in POSITIVE:
            assert f["value"] > 0, key
        else:
            assert f["value"] >= 0, key
        if unit == "%":
            assert f["value"] <= 100.0, key
        if unit in ("msg", "samples", "commands", "steps"):
            assert f["value"] == int(f["value"]), key


@on_the_quick_bench
def test_accounting_is_exact(quick_bench: dict[str, Any]) -> None:
    result = quick_bench["json"]
    figures = result["figures"]
    value = {key: f["value"] for key, f in figures.items()}
    for load in ("idle", "loaded"):
        for layout in LAYOUTS:
            key = f"realtime.{load}.{layout}"
            # The simulator catches up missed ticks, it never drops one.
            assert value[f"{key}.samples_published"] == value[f"{key}.samples_expected"]
            assert figures[f"{key}.samples_share"]["meets"] is True
    for layout in LAYOUTS:
        assert value[f"realtime.idle.{layout}.samples_recorded_share"] == 100.0
        assert value[f"realtime.idle.{layout}.messages_lost"] == 0
        # Every run's statistics are the typed record: the on-time share adds up.
        runs = [r for r in result["runs"] if r.get("layout") == layout]
        assert runs and all(r["stats"]["layout"] == layout for r in runs)
    # Nothing is lost by the recorder in lockstep or idle real time, nor by the replay. (With every
    # core busy, a starved graph may drop samples: that is a benchmark figure, not asserted.)
    calm = [
        r for r in result["runs"] if r.get("loss") and not r["name"].startswith("realtime_loaded")
    ]
    assert {r["layout"] for r in calm} == set(LAYOUTS)
    assert calm and all(r["loss"]["lost"] == 0 for r in calm), [r["loss"] for r in calm]
    assert value["replay.messages_lost"] == 0
    recorded = sum(r["loss"]["recorded"] for r in result["runs"] if r.get("loss"))
    assert value["recorder.messages_recorded"] == recorded
    assert value["lockstep.commands_missing"] == 0


@on_the_quick_bench
def test_report_names_the_machine_and_every_figure(quick_bench: dict[str, Any]) -> None:
    result = quick_bench["json"]
    machine = result["machine"]
    assert machine["cores"] >= 1 and machine["python"] and machine["numpy"]
    assert machine["rclpy"], "rclpy version not found (ros-jazzy-rclpy or ros-rclpy)"
    assert result["settings"]["quick"] is True
    assert result["settings"]["repetitions"] == 1
    md = quick_bench["md"]
    assert md.strip() in quick_bench["stdout"]
    for f in result["figures"].values():
        assert f["label"] in md
    assert "rclpy " + machine["rclpy"] in md


@pytest.mark.timeout(120)
def test_only_some_sections(tmp_path: Path) -> None:
    options = BenchOptions(quick=True, work_dir=tmp_path, only=("core", "recorder"))
    lines: list[str] = []
    result = run_benchmark(options, say=lines.append)
    assert result["figures"] and all(key.startswith("core.") for key in result["figures"])
    assert any("recorder: skipped (no graph runs" in line for line in lines)
    with pytest.raises(BenchError, match="no benchmark section nope"):
        run_benchmark(BenchOptions(quick=True, work_dir=tmp_path, only=("nope",)))
