"""ControllerNode: the one shell every control law runs in.

It subscribes to ``/joint_states`` and ``/servo/reference``, pairs each state sample with the
reference sample of the same stamp, calls the law's ``compute`` once per sample in order, and
publishes the torque command (stamped with the state's stamp, ``frame_id`` = controller name) and
the law's internals. Every controller runs all the time; the simulator applies only the active
one's commands (a standby controller keeps its state warm on the measured signals).

Every constant of the law that is not read-only can be set while the node runs (the standard
``set_parameters`` service, ``servo-sil param set``, Foxglove, or a ``schedule``): validated as at
start-up, it takes effect from the next sample, and the law's state carries on
(``update_parameters``); each change is published on ``/servo/parameter_changes``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from rclpy.exceptions import InvalidHandle
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from servo_control.base import INTERNAL_SIGNALS
from servo_control.registry import controller_kind, controller_parameter_values
from servo_sil import interfaces
from servo_sil.events import FirstCommand, NodeReady, emit
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.graph_settings import NODE_SETTINGS
from servo_sil.ros.hot_loop import HotInput, HotLoop
from servo_sil.ros.messages import (
    STREAM_QOS,
    ChunkedStream,
    SampleClock,
    effort_codec,
    reference_layout,
    reference_of_bytes,
    reference_reader_qos,
    state_of_bytes,
    state_qos,
)
from servo_sil.ros.node_support import (
    CountedPublisher,
    ParameterGuard,
    declare_control_period,
    declare_graph_settings,
    declare_parameter_set,
    run_nodes,
)
from servo_sil.ros.tuning import RuntimeChanges
from servo_sim.parameters import replaced
from servo_sim.plant import ServoState
from servo_sim.reference import ReferenceSample
from servo_sim.schedule import AppliedChange, writable_specs
from servo_sim.simulation import sample_time


class ControllerNode(GraphNode):
    """Runs controller ``name`` of the registry on the graph's state and reference streams."""

    def __init__(self, name: str, **options: Any) -> None:
        super().__init__(interfaces.controller_node_name(name), **options)
        kind = controller_kind(name)
        guard = ParameterGuard(self)
        control_period = declare_control_period(self, guard)
        params: Any = declare_parameter_set(
            self,
            guard,
            kind.parameter_class,
            controller_parameter_values(name),
            ", ".join(f"config/{f}.yaml" for f in kind.parameter_files),
        )
        self.name = name
        graph = declare_graph_settings(self, guard, *NODE_SETTINGS["controller"])
        depth: int = graph["state_queue_depth"]
        #: Depth 1 (real time): a controller that fell behind, or (re)started and waits for its
        #: reference, answers the newest state only, never a backlog of stale ones.
        self.newest_only = depth == 1
        self.law = kind.factory(params, control_period)
        self.control_period = control_period
        self.changes = RuntimeChanges(self, control_period, writable_specs(kind.parameter_class))
        self.clock = SampleClock(control_period)
        #: The layout of a full reference chunk (read in one unpack; others field by field).
        self._reference_layout = reference_layout(graph["chunk"], self.clock.period_ns)
        self.references: dict[int, ReferenceSample] = {}
        self.pending: dict[int, tuple[int, ServoState]] = {}
        self.last_step = -1
        self.command_pub = CountedPublisher(
            self, JointState, interfaces.command_topic(name), STREAM_QOS
        )
        self._encode_command = effort_codec(name)[0]
        self.internals_pub = CountedPublisher(
            self, JointTrajectory, interfaces.internals_topic(name), STREAM_QOS
        )
        #: The internals leave the critical path: one message every ``stream_chunk`` samples.
        self.internals = ChunkedStream(
            self.internals_pub.publish, INTERNAL_SIGNALS, self.clock.period_ns,
            graph["stream_chunk"], "positions",
        )  # fmt: skip
        #: Served by the process's HotLoop: the state and the reference as raw CDR.
        self.hot_inputs = [
            HotInput(self, JointState, interfaces.JOINT_STATE_TOPIC, state_qos(depth),
                     self._on_state),
            HotInput(self, JointTrajectory, interfaces.REFERENCE_TOPIC,
                     reference_reader_qos(graph["lookahead"], graph["chunk"]),
                     self._on_reference),
        ]  # fmt: skip
        self.get_logger().info(f"{kind.title} ready: {params}")
        emit(NodeReady(self.get_name()))
        self._ready_at = time.monotonic()
        self._first_state_at: float | None = None
        self._first_state_step = self._newest_step = -1
        self._set_time: Callable[[int], None] = _no_time

    def bind_loop(self, loop: HotLoop) -> None:
        """Publish full internals chunks when the loop runs its deferred tasks (HotLoop.defer:
        after the command is in), off the critical path; the node's time follows the states."""
        self.internals.defer = loop.defer
        self._set_time = loop.time.set
        if loop.budget is not None:
            self.law.compute = loop.budget.wrap("law", self.law.compute)  # type: ignore[method-assign]

    def flush_streams(self) -> None:
        """Publish the internals collected since the last chunk (the process is stopping)."""
        with contextlib.suppress(RuntimeError, InvalidHandle):  # the context is already gone
            self.internals.flush()

    def _on_reference(self, data: bytes) -> None:
        for stamp, sample in reference_of_bytes(data, self._reference_layout, self.clock.period_ns):
            step = self.clock.step_of(stamp)
            if step > self.last_step:
                self.references[step] = sample
            if step in self.pending:
                self._answer(step, *self.pending.pop(step))

    def _on_state(self, data: bytes) -> None:
        stamp, position, velocity, effort = state_of_bytes(data)
        self._set_time(stamp)
        step = self.clock.step_of(stamp)
        if step <= self.last_step:
            return  # a duplicate or an old sample: the law must see each sample once, in order
        if self._first_state_at is None:
            self._first_state_at = time.monotonic()
            self._first_state_step = step
        self._newest_step = step
        state = ServoState(position, velocity)
        if step > 0 and math.isfinite(effort):
            # effort = the torque that acted over the period ending now (any controller's, or
            # the watchdog's): laws with a disturbance estimate need it, not their own command.
            self.law.observe_applied_torque(effort)
        if step in self.references:
            self._answer(step, stamp, state)
        else:
            if self.newest_only:
                self.pending.clear()  # waiting for its reference: answer only the newest state
            self.pending[step] = (stamp, state)

    def _answer(self, step: int, stamp: int, state: ServoState) -> None:
        if step <= self.last_step:
            return
        skipped = self.last_step < 0 or step > self.last_step + 1
        if self.last_step >= 0 and skipped:
            self.law.note_gap(step - self.last_step - 1)
        changes = self.changes
        if changes.pending or step >= changes.next_scheduled:
            self._apply_changes(step)
        out = self.law.compute(state, self.references.pop(step))
        if self.last_step < 0:
            now = time.monotonic()
            first_state_at = self._first_state_at or now  # set by the state that got here
            first = FirstCommand(
                self.get_name(),
                step=step,
                newest_state_step=self._newest_step,
                first_state_step=self._first_state_step,
                after_first_state=now - first_state_at,
            )
            emit(first)  # servo_sil.graph.respawn: a restarted controller answers the newest state
            self.get_logger().info(
                f"first command: step {step}, newest state received: step {self._newest_step};"
                f" {1e3 * (now - self._ready_at):.1f} ms after start-up"
            )
        self.last_step = step
        self.command_pub.publish(self._encode_command(stamp, out[0]))
        self.internals.add(stamp, self.name, out[1:])  # the internals: every field after u
        if self.pending:
            for old in [k for k in self.pending if k <= step]:
                del self.pending[old]
        if skipped:  # references of the steps skipped (or from before the first answer)
            for old in [k for k in self.references if k <= step]:
                del self.references[old]

    def _apply_changes(self, step: int) -> None:
        """Put the changes accepted since the last sample (and those scheduled for ``step``) in
        force for this sample, keeping the law's state."""
        pending = self.changes.due(step)
        if not pending:
            return
        params = self.law.params
        t = sample_time(step, self.control_period)
        for name, value, source in pending:
            # Each was validated on the whole set when it was accepted (ParameterGuard).
            updated = replaced(params, {name: value}, self.get_name())
            self.changes.took_effect(AppliedChange(
                step, t, self.get_name(), name, getattr(params, name), getattr(updated, name),
                source,
            ))  # fmt: skip
            params = updated
        self.law.update_parameters(params)


def _no_time(_stamp_ns: int) -> None:
    """No loop sets the node's time (yet)."""


def controller_main(name: str, args: list[str] | None = None) -> int:
    """``main()`` of the executable of controller ``name``."""
    return run_nodes([lambda: ControllerNode(name)], args)
