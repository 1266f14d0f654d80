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

import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch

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
