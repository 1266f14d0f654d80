"""Test-wide setup: DDS on loopback, one ROS_DOMAIN_ID per test run (per xdist worker, each with
its own share of the default ids; the runs' fresh ids never that one), child processes cleaned
up."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def worker_domain_ids() -> tuple[int, int]:
    """The default domain ids (``SIL_DOMAIN_IDS``, else all) of this test process: for a
    pytest-xdist worker (``gw0``, ``gw1``, ...) its own share of them, so that parallel workers
    never draw the same id."""
    from servo_sil.graph.processes import domain_id_range

    low, high = domain_id_range()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw"):
        return low, high
    index, count = int(worker[2:]), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    size = (high - low + 1) // count
    if size < 4:
        raise pytest.UsageError(f"{count} workers: too few domain ids in {low}-{high}")
    return low + index * size, low + (index + 1) * size - 1


def exported_and_fresh(low: int, high: int) -> tuple[int, tuple[int, int]]:
    """A random exported ``ROS_DOMAIN_ID`` in ``low``-``high`` and the larger part of the range
    beside it for the fresh ids of the runs: a run never draws the id that the tests' own nodes
    (and the commands that use the exported id) are on."""
    exported = low + int.from_bytes(os.urandom(1), "big") % (high - low + 1)
    if exported - low > high - exported:
        return exported, (low, exported - 1)
    return exported, (exported + 1, high)


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_exported, _fresh = exported_and_fresh(*worker_domain_ids())
os.environ["ROS_DOMAIN_ID"] = str(_exported)
os.environ["SIL_DOMAIN_IDS"] = f"{_fresh[0]}-{_fresh[1]}"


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
