"""A node spun by an executor of its own in a daemon thread, for a helper node that must answer
while its owner's thread waits (the bag player's pause parameter, the live bridge's parameter
calls)."""

from __future__ import annotations

import threading
from typing import Any


class SpinThread:
    """Spin ``node`` every ``period`` s in thread ``name`` until :meth:`stop` or the context's
    shutdown."""

    def __init__(self, node: Any, context: Any, name: str, period: float = 0.1) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self._node = node
        self._period = period
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=name, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stop.is_set() and self._node.context.ok():
                self._executor.spin_once(timeout_sec=self._period)
        except (ExternalShutdownException, Exception):  # the context went down: stop spinning
            return

    def stop(self, timeout: float) -> None:
        """End the thread (waiting at most ``timeout`` s) and the executor; the node stays.

        The thread is joined before anything goes down: a thread still inside the executor at
        interpreter exit aborts the process (std::terminate, SIGABRT).
        """
        self._stop.set()
        self._thread.join(timeout=timeout)
        self._executor.shutdown(timeout_sec=1.0)
