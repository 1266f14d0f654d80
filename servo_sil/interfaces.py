"""Every topic, message type, node and joint name of the graph, in one place (no rclpy import).

All types are standard ROS 2 messages, so a full Jazzy install's ``ros2 topic``, PlotJuggler and
Foxglove see an ordinary graph.
"""

from __future__ import annotations

import math
import os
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


# Topics and their types.
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"

#: Measured state, published by the simulator every control period. ``effort`` is the torque
#: applied over the period that ends at the stamp.
JOINT_STATE_TOPIC = "/joint_states"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"

#: Eq. (5) as a JointTrajectory: header stamp = time of the first point, each point's
#: time_from_start = offset of its sample (positions, velocities, accelerations); one point per
#: message by default, ``chunk`` points per message if the reference node is asked to batch.
#: Published ahead of the simulation clock.
REFERENCE_TOPIC = "/servo/reference"
REFERENCE_TYPE = "trajectory_msgs/msg/JointTrajectory"

#: Torque applied by the simulator over [t, t + Ts) of each sample t, after clamping, watchdog
#: and multiplexer, in chunks of samples (``stream_chunk``, config/graph.yaml): a JointTrajectory,
#: ``header.stamp`` = the first sample's time, ``frame_id`` = who produced the torque (a
#: controller's name or ``watchdog``; a chunk ends where it changes), ``joint_names`` = the
#: joint, one point per sample with ``effort[0]`` and ``time_from_start`` = its offset. Bags
#: recorded before the chunks hold one JointState per sample (``effort[0]``, same frame_id);
#: :func:`applied_samples` reads both.
APPLIED_EFFORT_TOPIC = "/servo/applied_effort"
APPLIED_EFFORT_TYPE = "trajectory_msgs/msg/JointTrajectory"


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
    """``(stamp_ns, torque, source)`` of every sample of an ``/servo/applied_effort`` message:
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
    return f"/servo/{controller}/effort_command"


COMMAND_TYPE = "sensor_msgs/msg/JointState"


def internals_topic(controller: str) -> str:
    """Controller internals, in chunks of samples like the applied effort: a JointTrajectory,
    ``frame_id`` = the controller, ``joint_names`` = the signals, one point per sample with their
    values in ``positions`` (older bags: one JointState per sample, see
    :func:`internals_samples`)."""
    return f"/servo/{controller}/internals"


INTERNALS_TYPE = "trajectory_msgs/msg/JointTrajectory"


def graph_topics(controllers: list[str] | tuple[str, ...]) -> dict[str, str]:
    """Topic -> type of every topic a run with ``controllers`` publishes."""
    topics = {
        CLOCK_TOPIC: CLOCK_TYPE,
        JOINT_STATE_TOPIC: JOINT_STATE_TYPE,
        REFERENCE_TOPIC: REFERENCE_TYPE,
        APPLIED_EFFORT_TOPIC: APPLIED_EFFORT_TYPE,
    }
    for name in controllers:
        topics[command_topic(name)] = COMMAND_TYPE
        topics[internals_topic(name)] = INTERNALS_TYPE
    return topics


#: Every parameter change as it took effect, live or scheduled (published by the node that
#: applied it): std_msgs/String holding the JSON of ``servo_sim.schedule.AppliedChange``
#: (node, name, old, new, step, t, source). No standard message carries old and new value and
#: the step; JSON in a String is decoded by every ROS tool, Foxglove and PlotJuggler alike.
PARAMETER_CHANGES_TOPIC = "/servo/parameter_changes"
PARAMETER_CHANGES_TYPE = "std_msgs/msg/String"


def run_topics(controllers: list[str] | tuple[str, ...]) -> dict[str, str]:
    """Topic -> type of everything a run records: the streams and the parameter changes."""
    return {**graph_topics(controllers), PARAMETER_CHANGES_TOPIC: PARAMETER_CHANGES_TYPE}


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
