"""Runtime parameter changes of a node: live ones through ``set_parameters``, scheduled ones at
their step, each published on ``/servo/parameter_changes`` when it takes effect.

The rule (``servo_sim.schedule``): a change acts from the next sample the node processes; a
scheduled change at T acts at the sample ``effect_step(T, Ts)`` exactly. Scheduled changes go
through the node's own ``set_parameters``, so they are validated like a live change (ranges,
cross rules, read-only) and show in ``/parameter_events`` and ``get_parameters`` as well.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from servo_sil.interfaces import PARAMETER_CHANGES_TOPIC
from servo_sil.ros.node_support import CountedPublisher, NodeStartupError
from servo_sil.ros.qos import Match, keep_last
from servo_sim.parameters import ParameterError
from servo_sim.schedule import (
    LIVE,
    SCHEDULED,
    AppliedChange,
    Schedule,
    ScheduleCursor,
    coerce,
)

#: Parameter changes: reliable and kept for late joiners (a recorder, Foxglove, a plot tool).
CHANGES_QOS = keep_last(Match(reliable=True, latched=True), 1000)

SCHEDULE_PARAMETER = "schedule"
_NOTHING: list[tuple[str, Any, str]] = []


def change_message(change: AppliedChange) -> String:
    """The recorded form of a change: JSON of its fields (node, name, old, new, step, t, source)."""
    return String(data=json.dumps(change.to_dict()))


def change_of_message(data: str) -> AppliedChange:
    """Inverse of :func:`change_message` (``data`` of the String)."""
    return AppliedChange.from_dict(json.loads(data))


class RuntimeChanges:
    """Accepted changes of ``names`` wait here until the node's next sample (see module doc).

    Parameters
    ----------
    node : Node
        The node; it declares the read-only ``schedule`` parameter (JSON list of changes).
    control_period : float
        Ts, to put each scheduled change on its step.
    names : iterable of str
        The node's parameters that may change while it runs.
    """

    def __init__(self, node: Node, control_period: float, names: Iterable[str]) -> None:
        self._node = node
        self.names = set(names)
        #: Accepted changes waiting for the node's next sample.
        self.pending: list[tuple[str, Any, str]] = []
        #: True while the node sets a scheduled change (its set_parameters callbacks run at once,
        #: in the loop's thread, as do those of a request served by the loop).
        self._scheduling = False
        text = node.declare_parameter(
            SCHEDULE_PARAMETER,
            "",
            ParameterDescriptor(
                description="scheduled changes of this node: JSON list of {time, node, name,"
                " value} (servo-sil run --set-at)",
                read_only=True,
                additional_constraints="read-only: the schedule is fixed at start-up",
            ),
        ).value
        try:
            schedule = Schedule.from_json(text).for_node(node.get_name())
        except ParameterError as error:
            raise NodeStartupError(f"{node.get_name()}: {error}") from None
        self._cursor = ScheduleCursor(schedule, control_period)
        #: The step of the next scheduled change (``sys.maxsize``: none).
        self.next_scheduled = self._next_scheduled()
        self._publisher = CountedPublisher(node, String, PARAMETER_CHANGES_TOPIC, CHANGES_QOS)
        #: Every change that took effect, in order.
        self.applied: list[AppliedChange] = []
        #: Scheduled changes the node refused when their step came (with the reason).
        self.refused: list[str] = []
        node.add_post_set_parameters_callback(self._after_set)

    def _after_set(self, parameters: list[Parameter]) -> None:
        source = SCHEDULED if self._scheduling else LIVE
        self.pending.extend((p.name, p.value, source) for p in parameters if p.name in self.names)

    def due(self, step: int) -> list[tuple[str, Any, str]]:
        """Set the changes scheduled for ``step``, then hand out every accepted change that waits
        for this step: ``(name, value, source)`` in the order they were accepted."""
        if step >= self.next_scheduled:
            for change in self._cursor.due(step):
                self._set_scheduled(change.name, coerce(change.value), change.text)
            self.next_scheduled = self._next_scheduled()
        if not self.pending:
            return _NOTHING
        pending, self.pending = self.pending, []
        return pending

    def waiting(self, step: int) -> bool:
        """Whether :meth:`due` has anything for ``step`` (the node's loop inlines this test:
        ``changes.pending or step >= changes.next_scheduled``)."""
        return bool(self.pending) or step >= self.next_scheduled

    def _next_scheduled(self) -> int:
        step = self._cursor.next_step
        return sys.maxsize if step is None else step

    def _set_scheduled(self, name: str, value: Any, text: str) -> None:
        self._scheduling = True
        try:
            (result,) = self._node.set_parameters([Parameter(name, value=value)])
            ok, reason = result.successful, result.reason
        except Exception as error:  # rclpy raises for undeclared names and wrong types
            ok, reason = False, str(error)
        finally:
            self._scheduling = False
        if not ok:
            self.refused.append(f"{text}: {reason}")
            self._node.get_logger().error(f"scheduled change {text} refused: {reason}")

    def took_effect(self, change: AppliedChange) -> None:
        """Record and publish a change at the step it acted from."""
        self.applied.append(change)
        self._publisher.publish(change_message(change))
        self._node.get_logger().info(
            f"{change.name}: {change.old} -> {change.new} from step {change.step}"
            f" (t = {change.t:.6f} s, {change.source})"
        )
