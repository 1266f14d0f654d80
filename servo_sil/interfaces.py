"""Every topic, message type, node and joint name of the graph, in one place (no rclpy import).

All types are standard ROS 2 messages, so a full Jazzy install's ``ros2 topic``, PlotJuggler and
Foxglove see an ordinary graph.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from servo_sil.ros.ledger import read_ledgers, totals
from servo_sil.ros.stamps import to_ns

# The simulator's and the controllers' names are the core's (parameter changes address them).
from servo_sim.schedule import SIMULATOR_NODE as SIMULATOR_NODE
from servo_sim.schedule import controller_node_name as controller_node_name

JOINT_NAME = "servo_joint"

# Nodes.
REFERENCE_NODE = "reference_generator"
RECORDER_NODE = "bag_recorder"
PLAYER_NODE = "bag_player"
LIVE_NODE = "live_bridge"


# Topics and their types. The graph's topic names are relative: each node resolves them under
# its namespace, as ROS nodes do, so ``--ros-args -r __ns:=/robot1`` (``servo-sil run --namespace
# /robot1``) moves the whole graph (``/robot1/joint_states``, ``/robot1/servo/reference``, ...);
# with no namespace they are ``/joint_states``, ``/servo/reference``, ... Tools that need the
# full names (the recorder's topic list, the bag readers, the start-up checks) use
# :class:`GraphNames`.

#: The ROS clock (rclpy's time source of a ``use_sim_time`` node, ``replay --clock``): global.
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
#: The graph's simulation clock, published by the simulator: relative, so ``/clock`` with no
#: namespace and ``<ns>/clock`` under one (two graphs on a domain have two simulation times).
GRAPH_CLOCK_TOPIC = "clock"

#: Measured state, published by the simulator every control period. ``effort`` is the torque
#: applied over the period that ends at the stamp.
JOINT_STATE_TOPIC = "joint_states"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"

#: Eq. (5) as a JointTrajectory: header stamp = time of the first point, each point's
#: time_from_start = offset of its sample (positions, velocities, accelerations); one point per
#: message by default, ``chunk`` points per message if the reference node is asked to batch.
#: Published ahead of the simulation clock.
REFERENCE_TOPIC = "servo/reference"
REFERENCE_TYPE = "trajectory_msgs/msg/JointTrajectory"

#: Torque applied by the simulator over [t, t + Ts) of each sample t, after clamping, watchdog
#: and multiplexer, in chunks of samples (``stream_chunk``, config/graph.yaml): a JointTrajectory,
#: ``header.stamp`` = the first sample's time, ``frame_id`` = who produced the torque (a
#: controller's name or ``watchdog``; a chunk ends where it changes), ``joint_names`` = the
#: joint, one point per sample with ``effort[0]`` and ``time_from_start`` = its offset. Bags
#: recorded before the chunks hold one JointState per sample (``effort[0]``, same frame_id);
#: :func:`applied_samples` reads both.
APPLIED_EFFORT_TOPIC = "servo/applied_effort"
APPLIED_EFFORT_TYPE = "trajectory_msgs/msg/JointTrajectory"

#: Health of the loop and of the recorder, about once a second of wall time: global, as
#: ``diagnostic_updater`` publishes it (rqt_robot_monitor, Foxglove's diagnostics panels and
#: ``diagnostic_aggregator`` read ``/diagnostics``); each status names its node with its
#: namespace. Not recorded: it is wall-clock health, not a result of the run.
DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"


def reference_points(msg: Any) -> list[tuple[int, float, float, float]]:
    """``(stamp_ns, x_d, x_d', x_d'')`` of every point of a reference message.

    Works on rclpy and on rosbags-decoded messages alike (same field names).
    """
    start = to_ns(msg.header.stamp)
    return [
        (
            start + to_ns(p.time_from_start),
            float(p.positions[0]),
            float(p.velocities[0]),
            float(p.accelerations[0]),
        )
        for p in msg.points
    ]


def chunk_points(msg: Any) -> list[tuple[int, Any]]:
    """``(stamp_ns, point)`` of every point of a chunked stream (a JointTrajectory)."""
    start = to_ns(msg.header.stamp)
    return [(start + to_ns(p.time_from_start), p) for p in msg.points]


def applied_samples(msg: Any) -> list[tuple[int, float, str]]:
    """``(stamp_ns, torque, source)`` of every sample of a ``servo/applied_effort`` message:
    a chunk (JointTrajectory) or, in older bags, one JointState."""
    source = str(msg.header.frame_id)
    if hasattr(msg, "points"):
        return [
            (stamp, float(p.effort[0]) if len(p.effort) else math.nan, source)
            for stamp, p in chunk_points(msg)
        ]
    torque = float(msg.effort[0]) if len(msg.effort) else math.nan
    return [(to_ns(msg.header.stamp), torque, source)]


def internals_samples(msg: Any) -> list[tuple[int, dict[str, float]]]:
    """``(stamp_ns, {signal: value})`` of every sample of a controller's internals message: a
    chunk (JointTrajectory: ``joint_names`` = the signals, each point's ``positions`` their
    values) or, in older bags, one JointState (``name``, ``position``)."""
    if hasattr(msg, "points"):
        names = list(msg.joint_names)
        return [
            (stamp, dict(zip(names, map(float, p.positions), strict=False)))
            for stamp, p in chunk_points(msg)
        ]
    values = dict(zip(msg.name, map(float, msg.position), strict=False))
    return [(to_ns(msg.header.stamp), values)]


def command_topic(controller: str) -> str:
    """Torque command of one controller: JointState, ``effort[0]`` in N m, stamp = state stamp."""
    return f"servo/{controller}/effort_command"


COMMAND_TYPE = "sensor_msgs/msg/JointState"


def internals_topic(controller: str) -> str:
    """Controller internals, in chunks of samples like the applied effort: a JointTrajectory,
    ``frame_id`` = the controller, ``joint_names`` = the signals, one point per sample with their
    values in ``positions`` (older bags: one JointState per sample, see
    :func:`internals_samples`)."""
    return f"servo/{controller}/internals"


INTERNALS_TYPE = "trajectory_msgs/msg/JointTrajectory"


#: Every parameter change as it took effect, live or scheduled (published by the node that
#: applied it): std_msgs/String holding the JSON of ``servo_sim.schedule.AppliedChange``
#: (node, name, old, new, step, t, source). No standard message carries old and new value and
#: the step; JSON in a String is decoded by every ROS tool, Foxglove and PlotJuggler alike.
PARAMETER_CHANGES_TOPIC = "servo/parameter_changes"
PARAMETER_CHANGES_TYPE = "std_msgs/msg/String"

#: A namespace: ``/`` and tokens of letters, digits and ``_`` that do not start with a digit.
NAMESPACE_PATTERN = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")


def check_namespace(text: str) -> str:
    """``text`` as a namespace of the graph: ``""`` for none (``""`` or ``/``), else absolute
    (``robot1`` -> ``/robot1``); ValueError saying what a namespace may hold."""
    value = text.strip()
    if value in ("", "/"):
        return ""
    if not value.startswith("/"):
        value = "/" + value
    if not NAMESPACE_PATTERN.fullmatch(value):
        raise ValueError(
            f"namespace {text!r}: use names of letters, digits and '_' that do not start with"
            " a digit, separated by '/' (e.g. /robot1 or /lab/servo_2)"
        )
    return value


def namespace_arguments(namespace: str) -> list[str]:
    """The ``--ros-args`` that put a node under ``namespace`` (none for ``""``)."""
    return ["-r", f"__ns:={namespace}"] if namespace else []


class _FullName:
    """An attribute of :class:`GraphNames`: the full name of the relative topic ``relative``."""

    def __init__(self, relative: str) -> None:
        self.relative = relative

    def __get__(self, names: GraphNames, owner: type | None = None) -> str:
        return names.topic(self.relative)


@dataclass(frozen=True)
class GraphNames:
    """The full names of the graph's topics and nodes under ``namespace`` (``""``: none)."""

    namespace: str = ""

    def topic(self, relative: str) -> str:
        """The full name of a relative topic (a global one, ``/...``, stays as it is)."""
        return relative if relative.startswith("/") else f"{self.namespace}/{relative}"

    def node(self, name: str) -> str:
        """The fully qualified name of node ``name`` (``/robot1/servo_simulator``)."""
        return f"{self.namespace}/{name}"

    clock = _FullName(GRAPH_CLOCK_TOPIC)
    joint_states = _FullName(JOINT_STATE_TOPIC)
    reference = _FullName(REFERENCE_TOPIC)
    applied_effort = _FullName(APPLIED_EFFORT_TOPIC)
    parameter_changes = _FullName(PARAMETER_CHANGES_TOPIC)

    def command(self, controller: str) -> str:
        return self.topic(command_topic(controller))

    def internals(self, controller: str) -> str:
        return self.topic(internals_topic(controller))

    def graph_topics(self, controllers: Iterable[str]) -> dict[str, str]:
        """Full name -> type of every topic a run with ``controllers`` publishes."""
        topics = {
            self.clock: CLOCK_TYPE,
            self.joint_states: JOINT_STATE_TYPE,
            self.reference: REFERENCE_TYPE,
            self.applied_effort: APPLIED_EFFORT_TYPE,
        }
        for name in controllers:
            topics[self.command(name)] = COMMAND_TYPE
            topics[self.internals(name)] = INTERNALS_TYPE
        return topics

    def run_topics(self, controllers: Iterable[str]) -> dict[str, str]:
        """Full name -> type of everything a run records: the streams and the changes."""
        return {**self.graph_topics(controllers), self.parameter_changes: PARAMETER_CHANGES_TYPE}

    def relative(self, topic: str) -> str | None:
        """``topic`` relative to the namespace (``/robot1/joint_states`` -> ``joint_states``),
        None if it is not under it."""
        prefix = self.namespace + "/"
        return topic[len(prefix) :] if topic.startswith(prefix) else None

    def controller_of(self, topic: str) -> str | None:
        """The controller whose command or internals topic ``topic`` is, else None."""
        parts = (self.relative(topic) or "").split("/")
        if len(parts) != 3 or parts[0] != "servo" or not parts[1]:
            return None
        name = parts[1]
        return name if topic in (self.command(name), self.internals(name)) else None

    def topic_type(self, topic: str) -> str | None:
        """Type of ``topic`` if it is a stream of the graph (any controller name), else None."""
        controller = self.controller_of(topic)
        return self.graph_topics([controller] if controller else []).get(topic)

    @classmethod
    def of_topics(cls, topics: Iterable[str], namespace: str | None = None) -> GraphNames:
        """The names of the graph recorded with ``topics`` (a bag's): under ``namespace`` when
        the recording says it (its settings), else the one namespace whose ``joint_states``
        and ``servo/reference`` are both there (the root namespace when there is none, or
        several: ValueError naming them)."""
        if namespace is not None:
            return cls(check_namespace(namespace))
        names = set(topics)
        found = sorted(
            topic[: -len(JOINT_STATE_TOPIC) - 1]
            for topic in names
            if topic.endswith("/" + JOINT_STATE_TOPIC)
            and GraphNames(topic[: -len(JOINT_STATE_TOPIC) - 1]).reference in names
        )
        if len(found) > 1:
            shown = ", ".join(n or "/" for n in found)
            raise ValueError(f"the recording holds the graphs of several namespaces: {shown}")
        return cls(found[0] if found else "")


def graph_topics(controllers: Iterable[str], namespace: str = "") -> dict[str, str]:
    """Full name -> type of every topic a run with ``controllers`` publishes."""
    return GraphNames(namespace).graph_topics(controllers)


def run_topics(controllers: Iterable[str], namespace: str = "") -> dict[str, str]:
    """Full name -> type of everything a run records: the streams and the parameter changes."""
    return GraphNames(namespace).run_topics(controllers)


# Simulator parameters that are not physical constants.
CLOCK_MODES = ("lockstep", "realtime")

#: Process layouts of the graph: every node but the recorder in one process, or one per node.
LAYOUTS = ("composed", "separate")
#: Name of the composed process (its log file, its publish-count file).
COMPOSED_PROCESS = "servo_graph"

#: ``N`` > 0: the graph's node processes ask for SCHED_FIFO priority N (set for real-time runs).
REALTIME_PRIORITY_ENV = "SERVO_SIL_REALTIME_PRIORITY"

#: The folder of the node processes' publish ledgers (set by the launcher).
COUNTS_DIR_ENV = "SERVO_SIL_COUNTS_DIR"
#: Longest a stopped recorder takes the messages still queued for it, s (it fell behind on a
#: loaded machine); the launcher waits that long before it signals it again.
RECORDER_DRAIN_LIMIT = 120.0


def read_publish_counts(folder: str | os.PathLike[str] | None) -> dict[str, int]:
    """``{topic: messages}`` that the processes of a run published for sure (their ledgers in
    ``folder``, :mod:`servo_sil.ros.ledger`, summed; a killed process's too); empty without a
    folder."""
    return {topic: count.done for topic, count in totals(read_ledgers(folder)).items()}
