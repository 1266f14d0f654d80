"""``/diagnostics`` of a graph node: one ``diagnostic_msgs/DiagnosticArray`` about once a second.

What ``diagnostic_updater`` publishes and rqt_robot_monitor, ``diagnostic_aggregator`` and
Foxglove's diagnostics panels read: on the global ``/diagnostics``, one ``DiagnosticStatus`` per
message with a level (OK, WARN, ERROR), a one-line message, ``name`` = ``"<node>: <what>"``
(``<node>`` with its namespace, so the statuses of two graphs on one domain stay apart:
``robot1/servo_simulator: loop``), ``hardware_id`` = ``servo_sil`` plus the namespace, and the
figures as key/value strings.

Off the 1 kHz path: :meth:`NodeDiagnostics.bind` asks the process's HotLoop to look every
``period`` s of wall time (``HotLoop.every``) and only then queues the report and its publish as
deferred work (``HotLoop.defer``: in the simulator's process after the command of the step is
in). The report reads counters the node keeps anyway; nothing is built per step.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_sil.interfaces import DIAGNOSTICS_TOPIC
from servo_sil.ros.hot_loop import HotLoop
from servo_sil.ros.stamps import split_ns

#: Wall seconds between two reports.
PERIOD = 1.0
#: The levels of ``diagnostic_msgs/DiagnosticStatus``.
OK, WARN, ERROR = 0, 1, 2
#: Reliable (a monitor that subscribes gets every report), volatile, a few deep.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


@dataclass(frozen=True)
class Health:
    """One report: a level, its one-line message and the figures (key, value) in order."""

    level: int
    message: str
    values: Sequence[tuple[str, str]] = field(default_factory=tuple)


def status_name(node: Node, what: str) -> str:
    """``"<node>: <what>"`` with the node's namespace (``robot1/servo_simulator: loop``)."""
    return f"{node.get_fully_qualified_name().lstrip('/')}: {what}"


def hardware_id(node: Node) -> str:
    """``servo_sil``, or ``servo_sil/robot1`` for a graph under ``/robot1``."""
    return "servo_sil" + node.get_namespace().rstrip("/")


class NodeDiagnostics:
    """The ``/diagnostics`` publisher of one node, reporting ``report()`` (see the module doc).

    Parameters
    ----------
    node : Node
        The node whose health it reports (its name and namespace name the status).
    what : str
        What is reported (``loop``, ``recording``).
    report : callable
        ``report() -> Health``, called about every :data:`PERIOD` s, off the hot path.
    """

    def __init__(self, node: Node, what: str, report: Callable[[], Health]) -> None:
        self._publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.name = status_name(node, what)
        self.hardware_id = hardware_id(node)
        self.report = report
        self.published = 0
        self._queued = False
        self._defer: Callable[[Callable[[], object]], None] = _at_once

    def bind(self, loop: HotLoop, period: float = PERIOD) -> None:
        """Report every ``period`` s of wall time from ``loop``, as deferred work."""
        self._defer = loop.defer
        loop.every(period, self._due)

    def _due(self) -> None:
        if not self._queued:  # one report in the queue at most
            self._queued = True
            self._defer(self.publish)

    def message(self, health: Health) -> DiagnosticArray:
        """The DiagnosticArray of one report, stamped with the wall clock."""
        array = DiagnosticArray()
        array.header.stamp.sec, array.header.stamp.nanosec = split_ns(time.time_ns())
        array.status = [
            DiagnosticStatus(
                level=bytes([health.level]),
                name=self.name,
                message=health.message,
                hardware_id=self.hardware_id,
                values=[KeyValue(key=key, value=value) for key, value in health.values],
            )
        ]
        return array

    def publish(self, health: Health | None = None) -> None:
        """Publish ``health`` (default: ``report()``); nothing once the context is gone."""
        self._queued = False
        with contextlib.suppress(RuntimeError, InvalidHandle):  # the process is stopping
            self._publisher.publish(self.message(health or self.report()))
            self.published += 1

    def wait_for_acknowledgements(self, timeout: float = 1.0) -> None:
        """Let the subscribers take the last report before the process exits."""
        with contextlib.suppress(RuntimeError, InvalidHandle):
            if self._publisher.get_subscription_count():
                self._publisher.wait_for_all_acked(Duration(seconds=timeout))


def _at_once(task: Callable[[], object]) -> None:
    task()


def p99(values: Sequence[float]) -> float | None:
    """The 99th percentile of ``values`` (as the run's statistics compute it); None if empty."""
    return float(np.percentile(np.asarray(values, dtype=float), 99)) if len(values) else None


def milliseconds(seconds: float | None) -> str:
    """``0.612`` (ms, three decimals) of a time in s, ``-`` for none."""
    return "-" if seconds is None else f"{1e3 * seconds:.3f}"
