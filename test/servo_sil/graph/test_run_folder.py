"""The run folder's layout (servo_sil.graph.run_folder) and the simulator's start signal in it."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from servo_sil.graph.launch import launch
from servo_sil.graph.run_folder import RunFolder
from servo_sil.graph.spec import GraphRun


def test_every_file_is_inside_the_folder(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "runs" / "x")
    files = [
        getattr(folder, name)
        for name in (
            "settings",
            "launch_params",
            "params_file",
            "composed",
            "stats",
            "ready",
            "trace",
            "published",
            "logs",
            "ros_log",
            "live_ready",
            "pids",
            "shm",
            "lock",
        )
    ]
    assert all(path.parent == folder.path for path in files)
    assert len(set(files)) == len(files)
    assert folder.log("servo_simulator") == folder.logs / "servo_simulator.log"


def test_nothing_written_yet(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path)
    assert folder.read_stats() is None and not folder.started()
    folder.stats.write_text(json.dumps({"steps": 3}))
    folder.settings.write_text(json.dumps({"duration": 0.5}))
    assert folder.read_stats() == {"steps": 3} and folder.read_settings() == {"duration": 0.5}


def test_a_graph_run_is_a_run_folder(tmp_path: Path) -> None:
    run = GraphRun(name="n", runs_root=tmp_path / "runs", bags_root=tmp_path / "bags")
    assert run.folder == RunFolder(tmp_path / "runs" / "n") and run.folder.path == run.run_dir


@pytest.mark.ros
@pytest.mark.timeout(240)
@pytest.mark.parametrize("layout", ["separate", "composed"])
def test_the_simulator_signals_its_start(tmp_path: Path, layout: str) -> None:
    """The launcher takes the start from the ready file, which a stale one cannot fake (a run
    that replaces an earlier one of its name starts from an empty folder)."""
    run = GraphRun(
        duration=0.2,
        record=False,
        layout=layout,
        name="start",
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
        overwrite=True,
    )
    run.folder.path.mkdir(parents=True)
    run.folder.ready.write_text(json.dumps({"wall_time": 0.0}))  # left by an earlier run
    before = time.time()
    outcome = launch(run, say=lambda _line: None)
    assert outcome.status == 0, outcome.failures
    ready = json.loads(run.folder.ready.read_text())["wall_time"]
    # Seen when the simulator wrote it (the launcher's clock starts after its own set-up,
    # which takes a fraction of the nodes' start), not at once from the stale file.
    assert outcome.startup_seconds is not None
    assert outcome.startup_seconds > (ready - before) / 2
    stats = run.folder.read_stats()
    assert stats is not None
    assert 0 < ready <= stats["first_step_wall_time"] < ready + 5.0
