"""Processes of a run (servo_sil.graph.processes): domain ids, environment, commands, the group."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from servo_sil.errors import SilError
from servo_sil.graph import processes


def test_domain_id_range(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(processes.DOMAIN_ID_RANGE_ENV, raising=False)
    assert processes.domain_id_range() == processes.DOMAIN_ID_RANGE
    monkeypatch.setenv(processes.DOMAIN_ID_RANGE_ENV, "21-23")
    assert processes.domain_id_range() == (21, 23)
    assert all(21 <= processes.fresh_domain_id() <= 23 for _ in range(20))
    for bad in ("x", "30-20", "0-5", "100-200"):
        monkeypatch.setenv(processes.DOMAIN_ID_RANGE_ENV, bad)
        with pytest.raises(SilError, match=processes.DOMAIN_ID_RANGE_ENV):
            processes.domain_id_range()


def test_reserved_domain_is_refused_while_held(monkeypatch: pytest.MonkeyPatch) -> None:
    low, high = processes.domain_id_range()  # an id of this test run's range that is free now
    free = next(d for d in range(low, high + 1) if processes.domain_is_free(d))
    monkeypatch.setenv(processes.DOMAIN_ID_RANGE_ENV, f"{free}-{free}")
    held = processes.reserve_domain(None, "first")
    try:
        assert held.domain_id == free
        with pytest.raises(SilError, match="in use by run first"):
            processes.reserve_domain(free, "second")
        with pytest.raises(SilError, match=f"every ROS_DOMAIN_ID of {free}-{free} is in use"):
            processes.reserve_domain(None, "third")
    finally:
        held.release()
    processes.reserve_domain(free, "again").release()


def test_ros_environment(tmp_path: Path) -> None:
    env = processes.ros_environment(7, tmp_path / "log", base={"PATH": "/bin"})
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_LOG_DIR"] == str(tmp_path / "log")
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["PATH"] == "/bin"
    assert (tmp_path / "log").is_dir() and env["PYTHONUNBUFFERED"] == "1"


def test_node_command() -> None:
    assert processes.node_command("m") == [sys.executable, "-m", "m"]
    assert processes.node_command("m", ["-p", "a:=1"], python="py") == [
        "py",
        "-m",
        "m",
        "--ros-args",
        "-p",
        "a:=1",
    ]


def test_describe_owner() -> None:
    assert processes.describe_owner({}) == "another servo-sil run"
    assert processes.describe_owner({"run": "x", "pid": 5}).startswith("run x (pid 5")


def test_group_logs_and_stops_its_children(tmp_path: Path) -> None:
    group = processes.ProcessGroup(
        processes.ros_environment(log_dir=tmp_path / "ros"), log_dir=tmp_path / "logs"
    )
    with group:
        done = group.start("done", [sys.executable, "-c", "print('hello')"])
        assert done.popen.wait(timeout=30) == 0
        sleeper = group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
        assert sleeper.alive()
    assert not sleeper.alive()
    assert "hello" in done.log_tail() and done.log_path == tmp_path / "logs" / "done.log"
