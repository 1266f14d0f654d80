"""Test-wide setup: DDS on loopback, one ROS_DOMAIN_ID per test run (per xdist worker, each with
its own share of the default ids), child processes cleaned up."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def worker_domain_ids() -> tuple[int, int] | None:
    """The share of the default domain ids (``SIL_DOMAIN_IDS``, else all) of this pytest-xdist
    worker (``gw0``, ``gw1``, ...), so that parallel workers never draw the same id; None
    outside xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw"):
        return None
    from servo_sil.graph.processes import domain_id_range

    index, count = int(worker[2:]), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    low, high = domain_id_range()
    size = (high - low + 1) // count
    if size < 3:
        raise pytest.UsageError(f"{count} workers: too few domain ids in {low}-{high}")
    return low + index * size, low + (index + 1) * size - 1


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if (share := worker_domain_ids()) is not None:
    # Each worker: its own slice of ids for the runs it starts, and one of them exported.
    os.environ["SIL_DOMAIN_IDS"] = f"{share[0]}-{share[1]}"
    os.environ["ROS_DOMAIN_ID"] = str(
        share[0] + int.from_bytes(os.urandom(1), "big") % (share[1] - share[0] + 1)
    )
else:
    os.environ.setdefault("ROS_DOMAIN_ID", str(int.from_bytes(os.urandom(1), "big") % 100 + 1))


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
