"""Test helper: stop a live run in order once what a test waits for has happened (import with
this folder on ``sys.path``).

:class:`StopWhen` runs :func:`servo_sil.graph.launch.launch` and, from a thread, sends this process
SIGTERM once ``condition()`` holds (and ``settle`` seconds more): the launcher's own
``StopSignals`` then stop the graph in order, as for a user's signal, and the run's statistics are
written up to the last step. A run can then be given a long ``duration`` (room for a loaded
machine) and still last only as long as the test needs. The signal is only sent while
``launch()`` runs, so it can never reach the test process itself.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun

#: Exit status of a run stopped by the helper's SIGTERM.
STOPPED_STATUS = 128 + signal.SIGTERM


class StopWhen:
    """Launch a run and stop it once ``condition()`` is true (polled every 10 ms)."""

    def __init__(
        self, condition: Callable[[], bool], settle: float = 0.3, limit: float = 240.0
    ) -> None:
        self.condition = condition
        self.settle = settle
        self.limit = limit
        self.stopped_at: float | None = None
        self._running = threading.Event()
        self._lock = threading.Lock()

    def _watch(self) -> None:
        deadline = time.monotonic() + self.limit
        while self._running.is_set() and time.monotonic() < deadline:
            if self.condition():
                time.sleep(self.settle)
                with self._lock:
                    if self._running.is_set():
                        self.stopped_at = time.monotonic()
                        os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.01)

    def launch(self, run: Any, **options: Any) -> RunOutcome:
        """:func:`launch` with the watcher running; ``stopped_at`` is set if it stopped the run."""
        self._running.set()
        threading.Thread(target=self._watch, daemon=True).start()
        try:
            return launch(run, **options)
        finally:
            with self._lock:
                self._running.clear()


def inspected_run(tmp_path: Path, layout: str, **spec: Any) -> GraphRun:
    """An ASMC run in real time without a bag, for commands run against the live graph: 300 s,
    room for them on a loaded machine; :class:`StopWhen` ends it once they are done."""
    return GraphRun(
        controller="asmc",
        duration=300.0,
        clock_mode="realtime",
        record=False,
        layout=layout,
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
        **spec,
    )


def run_domain(run: GraphRun) -> int:
    """The ROS domain a started run is on (its ``settings.json``)."""
    return int(json.loads((run.run_dir / "settings.json").read_text())["ros_domain_id"])


def servo_sil(argv: Sequence[str], env: Mapping[str, str]) -> subprocess.CompletedProcess[str]:
    """``servo-sil ARGV`` in a process of its own; one that takes over 120 s ends as status -1."""
    command = [sys.executable, "-m", "servo_sil", *argv]
    try:
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired as error:
        return subprocess.CompletedProcess(command, -1, "", f"timed out: {error}")
