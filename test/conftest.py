"""Test-wide setup: DDS on loopback, one ROS_DOMAIN_ID per test run, child processes cleaned up."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(int.from_bytes(os.urandom(1), "big") % 100 + 1))

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


@pytest.fixture
def ros_env(tmp_path: Path) -> dict[str, str]:
    """Environment for a multi-process test: loopback only, a fresh domain id, logs in tmp_path."""
    from servo_sil.graph.processes import ros_environment

    return ros_environment(log_dir=tmp_path / "ros_log")


@pytest.fixture
def processes(ros_env: dict[str, str], tmp_path: Path) -> Iterator[object]:
    """A ProcessGroup whose children are stopped at teardown, even when the test fails."""
    from servo_sil.graph.processes import ProcessGroup

    group = ProcessGroup(ros_env, log_dir=tmp_path / "logs")
    try:
        yield group
    finally:
        group.stop_all(grace=3.0)
