"""Test helper: wait for what the nodes of a run report (``servo_sil.events``), from a thread of
a test that drives a live run (import with this folder on sys.path)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from servo_sil.events import Event, Progress, SimulationStarted, read_events
from servo_sil.graph.run_folder import RunFolder


def events_of(run_dir: Path) -> list[Event]:
    """Every event the run's processes reported so far."""
    return read_events(RunFolder(run_dir).events)


def wait_for_event(
    run_dir: Path, wanted: Callable[[Event], bool], timeout: float = 60.0, poll: float = 0.01
) -> Event | None:
    """The first event ``wanted`` accepts, waiting up to ``timeout`` s (None: none came)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = next((event for event in events_of(run_dir) if wanted(event)), None)
        if found is not None:
            return found
        time.sleep(poll)
    return None


def started(event: Event) -> bool:
    """The simulator starts stepping."""
    return isinstance(event, SimulationStarted)


def progress_at(percent: int) -> Callable[[Event], bool]:
    """The simulator's progress reached ``percent``."""
    return lambda event: isinstance(event, Progress) and event.percent >= percent
