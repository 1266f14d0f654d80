"""Test data for bag readers and plots: an offline run written as a bag of the SIL graph.

:func:`write_run_bag` turns a :class:`~servo_sim.simulation.RunLog` of ``simulate()`` into a
standard rosbag2 MCAP folder with the graph's topics and message types (``servo_sil.interfaces``),
serialized with rosbags' exact CDR, as the recorder would have captured a lockstep run. Import it
from a test with this directory on ``sys.path`` (``import plot_fixtures``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from servo_control.base import INTERNAL_SIGNALS
from servo_control.registry import make_controller
from servo_sil import interfaces
from servo_sim.parameters import load_plant, load_simulation
from servo_sim.reference import reference
from servo_sim.simulation import RunLog, simulate

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Internals signal -> RunLog column, as the controller nodes publish them.
SIGNAL_COLUMNS: dict[str, str] = {
    "sliding": "s",
    "gain": "K",
    "eta": "eta",
    "in_band": "in_band",
    "equivalent_control": "u_eq",
}

#: Added to the internals of a controller at the samples where it is not the applied one.
DECOY_OFFSET = 1000.0


def offline_run(
    controller: str = "asmc",
    case: str = "nominal",
    duration: float = 0.3,
    control_period: float | None = None,
) -> RunLog:
    """A short offline run of the pure core (the data every plot test starts from)."""
    overrides: dict[str, float] = {}
    if control_period is not None:
        overrides = {"control_period": control_period, "substep": control_period}
    settings = load_simulation(overrides)
    law = make_controller(controller, settings.control_period)
    return simulate(law, load_plant(case), settings, duration=duration)


def _stamp(ns: int) -> Any:
    return TYPESTORE.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int, frame_id: str = "") -> Any:
    return TYPESTORE.types["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id=frame_id)


def _joint_state(
    ns: int,
    names: Sequence[str],
    position: Sequence[float],
    frame_id: str = "",
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> Any:
    return TYPESTORE.types["sensor_msgs/msg/JointState"](
        header=_header(ns, frame_id),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )


def _chunk(
    ns: int,
    names: Sequence[str],
    frame_id: str,
    positions: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> Any:
    """A one-sample chunk of a secondary stream (internals, applied effort)."""
    types = TYPESTORE.types
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.asarray(positions, dtype=np.float64),
        velocities=np.array([], dtype=np.float64),
        accelerations=np.array([], dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
        time_from_start=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
    )
    return types["trajectory_msgs/msg/JointTrajectory"](
        header=_header(ns, frame_id), joint_names=list(names), points=[point]
    )


def _reference(ns: int, x: float, v: float, a: float) -> Any:
    types = TYPESTORE.types
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.array([x]),
        velocities=np.array([v]),
        accelerations=np.array([a]),
        effort=np.array([], dtype=np.float64),
        time_from_start=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
    )
    return types["trajectory_msgs/msg/JointTrajectory"](
        header=_header(ns), joint_names=[interfaces.JOINT_NAME], points=[point]
    )


def write_run_bag(
    path: str | Path,
    log: RunLog,
    controller: str = "asmc",
    case: str | None = "nominal",
    *,
    settings: Mapping[str, Any] | None = None,
    applied_by: Sequence[str] | None = None,
    drop: Mapping[str, Iterable[int]] | None = None,
    reference_lead: int = 2,
    store_settings: bool = True,
    per_sample_streams: bool = False,
    namespace: str = "",
) -> Path:
    """Write ``log`` as a rosbag2 MCAP folder with the graph's topics, as if recorded live.

    Per control sample k (stamp ``t[k]``): ``/clock``, ``/joint_states`` (x, v and the torque of
    the period ending at the stamp, ``u[k-1]``), ``/servo/reference`` (also ``reference_lead``
    samples past the end, published ahead of the clock), ``/servo/applied_effort`` (``u[k]``,
    frame_id = the applied controller), and per controller its ``effort_command`` and
    ``internals`` (signals of ``INTERNAL_SIGNALS``); every topic under ``namespace`` if given.

    Parameters
    ----------
    path : str or Path
        Bag folder to create (must not exist).
    log : RunLog
        The run; its internals columns are what the applied controller publishes.
    controller : str
        The controller of the run (stored in the settings as ``"controller"``).
    case : str or None
        Stored in the settings as ``"case"`` unless None.
    settings : Mapping, optional
        Extra run settings; merged over ``controller``, ``case``, ``clock_mode`` and
        ``control_period`` and stored as one JSON string under custom_data key ``"settings"``.
    store_settings : bool
        False: write no custom data at all (a reader must find the controller from the topics).
    applied_by : sequence of str, optional
        Per sample, the applied_effort frame_id: a controller name, ``"watchdog"`` or ``"none"``
        (default: ``controller`` everywhere). Every controller named there publishes commands and
        internals at every sample; at the samples it is not applied (and it is not the last
        applied controller of a watchdog/none sample) its internals are the log's values plus
        ``DECOY_OFFSET``, so a reader that picks the wrong controller's internals is caught.
    drop : Mapping[str, Iterable[int]], optional
        Topic -> sample indices not written (simulates lost messages).
    reference_lead : int
        Extra reference samples written past the last state (the generator runs ahead).
    per_sample_streams : bool
        Write internals and applied effort as bags recorded before the chunked streams did: one
        JointState per sample (default: one-sample JointTrajectory chunks, as with
        ``stream_chunk`` 1).
    """
    path = Path(path)
    n = len(log)
    period = log.control_period
    applied = list(applied_by) if applied_by is not None else [controller] * n
    if len(applied) != n:
        raise ValueError(f"applied_by has {len(applied)} entries for {n} samples")
    others = {name for name in applied if name not in (controller, "watchdog", "none")}
    controllers = [controller, *sorted(others)]
    owner: list[str] = []
    last = controller
    for name in applied:
        if name in controllers:
            last = name
        owner.append(last)
    dropped = {topic: set(indices) for topic, indices in (drop or {}).items()}

    def stamp_ns(k: int) -> int:
        return round((float(log["t"][0]) + k * period) * 1e9)

    meta: dict[str, Any] = {
        "controller": controller,
        "clock_mode": "lockstep",
        "control_period": period,
    }
    if case is not None:
        meta["case"] = case
    meta.update(settings or {})

    names = interfaces.GraphNames(namespace)
    topics = names.graph_topics(controllers)
    if per_sample_streams:
        for topic in topics:
            if topic == names.applied_effort or topic.endswith("/internals"):
                topics[topic] = "sensor_msgs/msg/JointState"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        if store_settings:
            writer.set_custom_data("settings", json.dumps(meta))
        connections = {
            topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            for topic, msgtype in topics.items()
        }

        def write(topic: str, k: int, ns: int, message: Any) -> None:
            if k in dropped.get(topic, ()):
                return
            data = TYPESTORE.serialize_cdr(message, topics[topic])
            writer.write(connections[topic], ns, data)

        signals = list(INTERNAL_SIGNALS)
        for k in range(n + reference_lead):
            ns = stamp_ns(k)
            if k < n:
                x_ref, v_ref, a_ref = (float(log[c][k]) for c in ("x_ref", "v_ref", "a_ref"))
            else:
                ahead = reference(ns * 1e-9)
                x_ref, v_ref, a_ref = ahead.position, ahead.velocity, ahead.acceleration
            write(names.reference, k, ns, _reference(ns, x_ref, v_ref, a_ref))
            if k >= n:
                continue
            clock = TYPESTORE.types["rosgraph_msgs/msg/Clock"](clock=_stamp(ns))
            write(names.clock, k, ns, clock)
            previous_u = float(log["u"][k - 1]) if k > 0 else 0.0
            state = _joint_state(
                ns,
                [interfaces.JOINT_NAME],
                [float(log["x"][k])],
                velocity=[float(log["v"][k])],
                effort=[previous_u],
            )
            write(names.joint_states, k, ns, state)
            true_values = [float(log[SIGNAL_COLUMNS[name]][k]) for name in signals]
            for name in controllers:
                offset = 0.0 if name == owner[k] else DECOY_OFFSET
                command = _joint_state(
                    ns, [interfaces.JOINT_NAME], [], name, effort=[float(log["u"][k]) + offset]
                )
                write(names.command(name), k, ns, command)
                values = [value + offset for value in true_values]
                internals = (
                    _joint_state(ns, signals, values, name)
                    if per_sample_streams
                    else _chunk(ns, signals, name, positions=values)
                )
                write(names.internals(name), k, ns, internals)
            torque = [float(log["u"][k])]
            effort = (
                _joint_state(ns, [interfaces.JOINT_NAME], [], applied[k], effort=torque)
                if per_sample_streams
                else _chunk(ns, [interfaces.JOINT_NAME], applied[k], effort=torque)
            )
            write(names.applied_effort, k, ns, effort)
    return path
