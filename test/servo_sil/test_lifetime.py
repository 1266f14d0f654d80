"""Nothing outlives its run: nodes die with the launcher, stop signals keep the order, a stopped
run keeps what it measured, a domain is never shared, a live recorder's bag is not repaired."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from servo_sil.bag.reader import read_information
from servo_sil.bag.repair import BagRepairError, repair_bag
from servo_sil.bag.writer import BagWriter
from servo_sil.errors import SilError
from servo_sil.graph.processes import domain_id_range, reserve_domain
from servo_sil.interfaces import read_publish_counts
from servo_sil.locks import DomainInUseError, DomainLock, domain_is_free, locked_by

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_events import events_of, progress_at


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose (its parent, killed, can no longer reap it).
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].startswith("Z"):
            return False
    return True


class Launcher:
    """``servo-sil run`` in its own process group, with the run folder in tmp_path."""

    def __init__(self, tmp_path: Path, name: str, *args: str) -> None:
        self.run_dir = tmp_path / "runs" / name
        self.bag_dir = tmp_path / "bags" / name
        env = os.environ | {
            "SERVO_SIL_RUNS_ROOT": str(tmp_path / "runs"),
            "SERVO_SIL_BAGS_ROOT": str(tmp_path / "bags"),
        }
        self.popen = subprocess.Popen(
            # One process per node: every node's own death is what these tests watch.
            [
                sys.executable,
                "-m",
                "servo_sil",
                "run",
                "--name",
                name,
                "--layout",
                "separate",
                *args,
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )

    def node_pids(self) -> dict[str, int]:
        path = self.run_dir / "pids.json"
        return json.loads(path.read_text()) if path.exists() else {}

    def wait_started(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(progress_at(10)(event) for event in events_of(self.run_dir)):
                return
            assert self.popen.poll() is None, self.popen.communicate()[0]
            time.sleep(0.1)
        raise AssertionError("the graph did not start")

    def wait_nodes_gone(self, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            left = [name for name, pid in self.node_pids().items() if alive(pid)]
            if not left:
                return []
            time.sleep(0.1)
        return left

    def cleanup(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signal.SIGKILL)
        for pid in self.node_pids().values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.communicate(timeout=10)


@pytest.fixture
def launcher(tmp_path: Path) -> Iterator[type[Launcher]]:
    started: list[Launcher] = []

    def make(name: str, *args: str) -> Launcher:
        started.append(Launcher(tmp_path, name, *args))
        return started[-1]

    try:
        yield make  # type: ignore[misc]
    finally:
        for one in started:
            one.cleanup()


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_nodes_die_with_a_killed_launcher_and_the_bag_is_finalised(launcher) -> None:
    run = launcher("killed", "--duration", "60", "--clock", "realtime")
    run.wait_started()
    os.killpg(run.popen.pid, signal.SIGKILL)  # the launcher and its whole process group
    run.popen.wait(timeout=10)
    assert run.wait_nodes_gone(30.0) == []
    assert (run.bag_dir / "metadata.yaml").is_file()
    assert "the launcher is gone" in (run.run_dir / "logs" / "bag_recorder.log").read_text()
    stats = json.loads((run.run_dir / "simulator_stats.json").read_text())
    assert 0 < stats["stopped_at"] < 60.0 and stats["steps"] > 0
    with np.load(run.run_dir / "trace.npz") as trace:
        assert len(trace["t"]) == stats["steps"] == len(trace["source"])


@pytest.mark.ros
@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("signals", "forced"),
    [
        ((signal.SIGHUP, signal.SIGINT), False),
        ((signal.SIGINT, signal.SIGTERM, signal.SIGINT), True),
    ],
    ids=["twice-in-order", "three-times-forced"],
)
def test_repeated_stop_signals(launcher, signals: tuple[int, ...], forced: bool) -> None:
    run = launcher("signals", "--duration", "60", "--clock", "realtime")
    run.wait_started()
    for sig in signals:
        os.kill(run.popen.pid, sig)
        time.sleep(0.15)
    out = run.popen.communicate(timeout=60)[0]
    assert "Traceback" not in out
    assert run.wait_nodes_gone(10.0) == []
    assert "already stopping the graph in order" in out
    if forced:
        assert "forcing the stop" in out and "forced stop: killed" in out
        # SIGKILLed nodes leave their Fast DDS shared memory behind: the launcher removed it.
        segments = json.loads((run.run_dir / "shm.json").read_text())
        assert segments and not [s for s in segments if Path("/dev/shm", s).exists()]
        return
    assert run.popen.returncode == 128 + signals[0]
    assert (run.bag_dir / "metadata.yaml").is_file()
    # The summary shows what was measured up to the stop, and which signal stopped it (the
    # launcher's; the simulator itself was stopped with SIGINT, as every node is).
    assert f"s ({signal.Signals(signals[0]).name}): figures up to there" in out
    stats = json.loads((run.run_dir / "simulator_stats.json").read_text())
    assert stats["stopped_by"] == "SIGINT" and stats["steps"] > 0


@pytest.mark.ros
@pytest.mark.timeout(180)
@pytest.mark.parametrize("layout", ["separate", "composed"])
def test_a_recorder_that_falls_behind_loses_nothing(launcher, layout: str) -> None:
    """A recorder process starved of CPU (here: stopped for 4 s while the run ends) still gets
    every message: each node process waits for its acknowledgements before it exits, the
    recorder drains its queues. (A composed lockstep run records in the composed process, so the
    composed case runs in real time, where the recorder has a process of its own.)"""
    clock = "realtime" if layout == "composed" else "lockstep"
    run = launcher(
        "starved", "--duration", "3", "--controller", "dsmc", "--layout", layout, "--clock", clock
    )
    run.wait_started()
    recorder = run.node_pids()["bag_recorder"]
    os.kill(recorder, signal.SIGSTOP)
    try:
        time.sleep(4.0)
    finally:
        os.kill(recorder, signal.SIGCONT)
    out = run.popen.communicate(timeout=150)[0]
    assert run.popen.returncode == 0, out
    published = read_publish_counts(run.run_dir / "published")
    recorded = {
        entry["topic_metadata"]["name"]: entry["message_count"]
        for entry in read_information(run.bag_dir)["topics_with_message_count"]
    }
    assert published["/joint_states"] == 3001
    assert {t: recorded.get(t, 0) for t in published} == published, out


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_second_run_on_a_live_domain_is_refused(launcher, tmp_path: Path) -> None:
    with DomainLock(0, tmp_path / "locks").acquire("probe"):
        pass  # the folder works
    first = launcher("first", "--duration", "60", "--clock", "realtime", "--no-bag")
    first.wait_started()
    domain = json.loads((first.run_dir / "settings.json").read_text())["ros_domain_id"]
    second = launcher("second", "--no-bag", "--domain-id", str(domain))
    out = second.popen.communicate(timeout=60)[0]
    assert second.popen.returncode == 2
    assert f"ROS_DOMAIN_ID={domain} is in use by run first" in out
    assert "leave --domain-id out and unset ROS_DOMAIN_ID to get a free one" in out
    assert not (second.run_dir / "logs").exists()  # refused before any node started
    # Default ids avoid the domain in use.
    lock = reserve_domain(None, "third")
    try:
        assert lock.domain_id != domain
    finally:
        lock.release()


def test_domain_locks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "locks"
    held = DomainLock(5, folder).acquire("run-a")
    with pytest.raises(DomainInUseError) as caught:
        DomainLock(5, folder).acquire("run-b")
    assert caught.value.owner["run"] == "run-a" and caught.value.owner["pid"] == os.getpid()
    held.release()
    DomainLock(5, folder).acquire("run-b").release()  # free again once released
    # Two neighbouring ids nobody holds now (a test run before may still be stopping its nodes).
    low, high = domain_id_range()
    lo = next(d for d in range(low, high) if domain_is_free(d) and domain_is_free(d + 1))
    monkeypatch.setenv("SIL_DOMAIN_IDS", f"{lo}-{lo + 1}")
    a = reserve_domain(None, "a")
    b = reserve_domain(None, "b")
    try:
        assert {a.domain_id, b.domain_id} == {lo, lo + 1}
        with pytest.raises(SilError, match=f"every ROS_DOMAIN_ID of {lo}-{lo + 1} is in use"):
            reserve_domain(None, "c")
        with pytest.raises(SilError, match=f"ROS_DOMAIN_ID={a.domain_id} is in use by run a"):
            reserve_domain(a.domain_id, "c")
    finally:
        a.release()
        b.release()


def test_repair_refuses_a_bag_whose_recorder_is_alive(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "bag")
    writer.open()
    try:
        assert locked_by(writer.mcap_path) == os.getpid()
        with pytest.raises(BagRepairError, match=f"still being written by process {os.getpid()}"):
            repair_bag(tmp_path / "bag")
        assert not list((tmp_path / "bag").glob("*.damaged"))
    finally:
        writer.close()
    assert locked_by(writer.mcap_path) is None


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_foreign_graph_on_the_domain_is_refused_before_t0(processes, ros_env, tmp_path) -> None:
    """A graph that no servo-sil run started (no domain lock): found by its endpoints."""
    from servo_sil.graph.launch import launch
    from servo_sil.graph.spec import GraphRun

    publisher = Path(__file__).with_name("topic_publisher.py")
    processes.start(
        "foreign", [sys.executable, str(publisher), "--rate", "100", "--duration", "60"]
    )
    domain = int(ros_env["ROS_DOMAIN_ID"])
    run = GraphRun(
        duration=0.5,
        record=False,
        domain_id=domain,
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
    )
    outcome = launch(run, say=print)
    assert outcome.status != 0 and outcome.stats is None
    text = "\n".join(outcome.failures)
    assert f"another graph is live on ROS_DOMAIN_ID={domain}" in text
    assert "/joint_states has 2 publishers (this run has 1)" in text


def test_more_recorded_than_published_is_an_error(tmp_path: Path) -> None:
    from servo_sil.cli.run import summary_table
    from servo_sil.graph.collect import RunOutcome

    outcome = RunOutcome(
        0,
        {},
        tmp_path,
        tmp_path,
        [],
        [],
        recording={"/joint_states": (2001, 4002), "/clock": (201, 201)},
    )
    assert outcome.messages_lost == 0 and outcome.messages_foreign == 2001
    assert "| messages recorded but not published: ERROR | 2001" in summary_table(outcome)


def test_shared_memory_cleanup_spares_live_and_foreign_segments(tmp_path: Path) -> None:
    import fcntl

    from servo_sil.network import shm

    folder = tmp_path / "shm"
    folder.mkdir()
    for name in (
        "fastrtps_00000000000000aa",
        "fastrtps_00000000000000bb",
        "fastrtps_00000000000000cc",
        f"fastrtps_port{shm.domain_ports(3)[11]}",
        f"fastrtps_port{shm.domain_ports(4)[11]}",
    ):
        (folder / name).write_bytes(b"x")
        (folder / f"{name}_el").write_bytes(b"")
    live = os.open(folder / "fastrtps_00000000000000bb_el", os.O_RDWR)
    fcntl.flock(live, fcntl.LOCK_EX)  # a live participant holds its lock
    try:
        assert shm.segments_held_by([os.getpid()], folder) == {"fastrtps_00000000000000bb"}
        removed = shm.clean(["fastrtps_00000000000000aa", "fastrtps_00000000000000bb"], 3, folder)
    finally:
        os.close(live)
    assert sorted(removed) == [
        "fastrtps_00000000000000aa",
        f"fastrtps_port{shm.domain_ports(3)[11]}",
    ]
    left = sorted(p.name for p in folder.iterdir())
    assert "fastrtps_00000000000000bb" in left  # alive
    assert "fastrtps_00000000000000cc" in left  # not this run's
    assert f"fastrtps_port{shm.domain_ports(4)[11]}" in left  # another domain
    assert "fastrtps_00000000000000aa_el" not in left
