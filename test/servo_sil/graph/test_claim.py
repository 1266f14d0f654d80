"""One run, one folder (servo_sil.graph.claim): a used name is refused, atomically; plain names
only; ``--overwrite`` replaces a finished run whole and refuses a live one."""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from servo_sil.errors import SilError
from servo_sil.graph.claim import LOCK_FILE, claim_run_folder, live_holder
from servo_sil.graph.spec import GraphRun, resolve


def graph_run(tmp_path: Path, **options: object) -> GraphRun:
    return GraphRun(
        duration=0.3, runs_root=tmp_path / "runs", bags_root=tmp_path / "bags", **options
    )


@pytest.mark.parametrize(
    "name", [".", "..", "...", ".hidden", "-x", "--help", "a/b", "../x", "", "a b", "x" * 101]
)
def test_names_are_plain_folder_names(tmp_path: Path, name: str) -> None:
    with pytest.raises(SilError, match="run name"):
        resolve(graph_run(tmp_path, name=name))
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("name", ["a", "_x", "run.2", "smc_nominal-3", "9", "x" * 100])
def test_plain_names_resolve_into_runs_and_bags(tmp_path: Path, name: str) -> None:
    spec = resolve(graph_run(tmp_path, name=name))
    assert spec.run_dir.parent == tmp_path / "runs" and spec.run_dir.name == name
    assert spec.bag_dir is not None and spec.bag_dir.parent == tmp_path / "bags"


def test_a_used_name_is_refused_before_anything_starts(tmp_path: Path) -> None:
    (tmp_path / "runs" / "x").mkdir(parents=True)
    with pytest.raises(SilError, match=r"run name .x. is used already .* --overwrite"):
        resolve(graph_run(tmp_path, name="x"))
    (tmp_path / "bags" / "y").mkdir(parents=True)  # a bag folder alone: used too
    with pytest.raises(SilError, match=r"bag folder .*y exists already"):
        resolve(graph_run(tmp_path, name="y"))
    spec = resolve(graph_run(tmp_path, name="x", overwrite=True))
    assert spec.overwrite and "overwrite" not in spec.to_json()


def test_a_generated_name_takes_a_free_one(tmp_path: Path) -> None:
    first = graph_run(tmp_path, controller="smc")
    (tmp_path / "runs" / str(first.name)).mkdir(parents=True)  # a run of this second
    second = graph_run(tmp_path, controller="smc")
    (tmp_path / "bags" / str(second.name)).mkdir(parents=True)
    third = graph_run(tmp_path, controller="smc")
    names = [str(r.name) for r in (first, second, third)]
    if names[0].split("_")[-1] == names[2].split("_")[-2]:  # the same second: suffixed
        assert names[1:] == [f"{names[0]}_2", f"{names[0]}_3"]
    assert len(set(names)) == 3


def _claim(root: str, barrier: object, results: object) -> None:
    barrier.wait()  # type: ignore[attr-defined]
    try:
        claim = claim_run_folder(Path(root) / "runs" / "same", None)
        results.put(("won", os.getpid()))  # type: ignore[attr-defined]
        time.sleep(0.5)  # hold it while the others try
        claim.release()
    except SilError as error:
        results.put(("refused", str(error)))  # type: ignore[attr-defined]


@pytest.mark.parametrize("overwrite", [False, True])
def test_runs_started_together_with_one_name_one_wins(tmp_path: Path, overwrite: bool) -> None:
    if overwrite:  # an earlier, finished run of the name is there to replace
        (tmp_path / "runs" / "same" / "logs").mkdir(parents=True)
    context = multiprocessing.get_context("fork")
    barrier, results = context.Barrier(6), context.Queue()
    target = _claim_overwrite if overwrite else _claim
    workers = [
        context.Process(target=target, args=(str(tmp_path), barrier, results)) for _ in range(6)
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=30)
    outcomes = [results.get(timeout=5) for _ in workers]
    won = [o for o in outcomes if o[0] == "won"]
    assert len(won) == 1, outcomes
    assert all("used already" in o[1] or "is live" in o[1] for o in outcomes if o[0] != "won")
    folder = tmp_path / "runs" / "same"
    assert json.loads((folder / LOCK_FILE).read_text())["pid"] == won[0][1]
    assert not (folder / "logs").exists()  # the earlier run was replaced whole
    leftovers = [p.name for p in (tmp_path / "runs").iterdir() if p.name != "same"]
    assert leftovers == []  # no staging or removal folder left behind


def _claim_overwrite(root: str, barrier: object, results: object) -> None:
    barrier.wait()  # type: ignore[attr-defined]
    try:
        claim = claim_run_folder(Path(root) / "runs" / "same", Path(root) / "bags" / "same", True)
        results.put(("won", os.getpid()))  # type: ignore[attr-defined]
        time.sleep(0.5)
        claim.release()
    except SilError as error:
        results.put(("refused", str(error)))  # type: ignore[attr-defined]


def test_overwrite_replaces_a_finished_run_and_its_bag(tmp_path: Path) -> None:
    run_dir, bag_dir = tmp_path / "runs" / "x", tmp_path / "bags" / "x"
    claim_run_folder(run_dir, bag_dir).release()
    (run_dir / "published").mkdir()
    (run_dir / "published" / "servo_simulator.1.ledger").write_bytes(b"old")
    bag_dir.mkdir(parents=True)
    (bag_dir / "x_0.mcap").write_bytes(b"old")
    with pytest.raises(SilError, match="used already"):
        claim_run_folder(run_dir, bag_dir)
    claim = claim_run_folder(run_dir, bag_dir, overwrite=True)
    try:
        assert sorted(p.name for p in run_dir.iterdir()) == [LOCK_FILE]  # nothing of the old
        assert not bag_dir.exists()
    finally:
        claim.release()


def test_overwrite_refuses_a_live_run(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "x"
    claim = claim_run_folder(run_dir, None)
    # A node of the run inherits the lock: it holds it after the launcher let go.
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(30)"], pass_fds=(claim.fd,)
    )
    claim.release()
    try:
        assert live_holder(run_dir) == f"pid {os.getpid()}"  # who took it, alive here
        with pytest.raises(SilError, match=r"run 'x' is live \(pid \d+ holds"):
            claim_run_folder(run_dir, None, overwrite=True)
    finally:
        holder.kill()
        holder.wait()
    assert live_holder(run_dir) is None
    claim_run_folder(run_dir, None, overwrite=True).release()


def test_overwrite_refuses_a_run_whose_process_is_alive(tmp_path: Path) -> None:
    """A run of an older version had no lock: a live process of its pids.json that runs its
    files holds it."""
    run_dir = tmp_path / "runs" / "old"
    run_dir.mkdir(parents=True)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)", str(run_dir)])
    command = Path(f"/proc/{sleeper.pid}/cmdline")
    while str(run_dir) not in command.read_bytes().decode(errors="replace"):
        time.sleep(0.01)  # until it has exec'd
    try:
        (run_dir / "pids.json").write_text(json.dumps({"servo_simulator": sleeper.pid}))
        with pytest.raises(SilError, match="its process servo_simulator"):
            claim_run_folder(run_dir, None, overwrite=True)
        (run_dir / "pids.json").write_text(json.dumps({"servo_simulator": os.getpid()}))
        assert live_holder(run_dir) is None  # alive, but not running this run's files
    finally:
        sleeper.kill()
        sleeper.wait()
