"""What ``run_nodes`` reports of a node that fails (servo_sil.ros.node_support): a NodeFailed
event naming the node, whether it was starting, and the OS error behind it."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from servo_sil import events
from servo_sil.bag.errors import BagWriterError
from servo_sil.events import NodeFailed, read_events
from servo_sil.ros.node_support import NodeStartupError, os_error_name, report_failure


def full_disk() -> BagWriterError:
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as error:
            raise BagWriterError(f"cannot write bag bags/x: {error}") from None
    except BagWriterError as wrapped:
        return wrapped


def test_the_os_error_behind_an_error_is_named() -> None:
    assert os_error_name(full_disk()) == "ENOSPC"  # raised "from None": still its context
    assert os_error_name(OSError(errno.EACCES, "denied")) == "EACCES"
    assert os_error_name(ValueError("no")) is None


@pytest.fixture
def event_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(events.EVENTS_DIR_ENV, str(tmp_path))
    monkeypatch.setattr(events, "_LOG", {})
    return tmp_path


class Named:
    """A stand-in for a built node."""

    def __init__(self, name: str) -> None:
        self.name = name

    def get_name(self) -> str:
        return self.name


def test_a_node_that_refuses_to_start_is_named_from_its_factory(event_dir: Path) -> None:
    def factory() -> None: ...

    factory.node_name = "servo_simulator"  # type: ignore[attr-defined]
    error = NodeStartupError("servo_simulator: inertia must be > 0 kg m^2, got -0.2")
    report_failure(error, factory, [Named("reference_generator")], "servo_graph")
    (event,) = read_events(event_dir)
    assert event == NodeFailed(
        "servo_simulator",
        pid=event.pid,
        wall_time=event.wall_time,
        process="servo_graph",
        starting=True,
        error="servo_simulator: inertia must be > 0 kg m^2, got -0.2",
        errno=None,
    )
    assert event.describe().startswith("servo_simulator refused to start: servo_simulator:")


def test_a_node_that_fails_while_it_runs(event_dir: Path) -> None:
    report_failure(full_disk(), None, [Named("bag_recorder")], None)
    (event,) = read_events(event_dir)
    assert isinstance(event, NodeFailed)
    assert (event.node, event.starting, event.errno) == ("bag_recorder", False, "ENOSPC")
    assert event.describe() == (
        "bag_recorder failed: cannot write bag bags/x: [Errno 28] No space left on device (ENOSPC)"
    )
    named = NodeStartupError("the graph did not connect", node="servo_simulator")
    report_failure(named, None, [Named("a"), Named("b")], "servo_graph")
    assert read_events(event_dir)[-1].node == "servo_simulator"  # type: ignore[union-attr]
