"""Helpers of the bag tests (import with this folder on sys.path): exact CDR bytes, small bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from servo_sil.interfaces import (
    CLOCK_TOPIC,
    CLOCK_TYPE,
    JOINT_NAME,
    JOINT_STATE_TYPE,
    REFERENCE_TYPE,
    GraphNames,
)

#: The graph's full topic names (root namespace).
JOINT_STATE_TOPIC = GraphNames().joint_states
REFERENCE_TOPIC = GraphNames().reference

NS = 1_000_000_000
HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
GRAPH_PUBLISHER = HERE / "graph_publisher.py"


def _store():  # -> rosbags Typestore
    from servo_sil.bag.schemas import typestore

    return typestore()


def cdr(msgtype: str, k: int) -> bytes:
    """Exact CDR bytes (rosbags' serializer) of message ``k`` of a graph type."""
    store = _store()
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=k // 1000, nanosec=(k % 1000) * 1_000_000)
    if msgtype == CLOCK_TYPE:
        msg = types[CLOCK_TYPE](clock=stamp)
    elif msgtype == REFERENCE_TYPE:
        point = types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array([float(k)]),
            velocities=np.array([0.5 * k]),
            accelerations=np.array([-1.0]),
            effort=np.array([], dtype=float),
            time_from_start=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        )
        msg = types[REFERENCE_TYPE](
            header=types["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
            joint_names=[JOINT_NAME],
            points=[point],
        )
    else:
        msg = types[JOINT_STATE_TYPE](
            header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="test"),
            name=[JOINT_NAME],
            position=np.array([float(k)]),
            velocity=np.array([k * 1e-3]),
            effort=np.array([-float(k)]),
        )
    return bytes(store.serialize_cdr(msg, msgtype))


#: Topics of the small bags the tests write: name -> type.
SMALL_TOPICS = {
    CLOCK_TOPIC: CLOCK_TYPE,
    JOINT_STATE_TOPIC: JOINT_STATE_TYPE,
    REFERENCE_TOPIC: REFERENCE_TYPE,
}


def write_small_bag(
    path: Path,
    ticks: int = 500,
    period_ns: int = 1_000_000,
    settings: dict | None = None,
    start_ns: int = 1_700_000_000 * NS,
    gap_every: int = 0,
    chunk_size: int | None = None,
) -> dict[str, list[tuple[int, bytes]]]:
    """A bag with one message per topic of SMALL_TOPICS per tick; returns what it holds.

    ``gap_every`` > 0 leaves a 20 ms hole every that many ticks (irregular timing to replay).
    """
    from servo_sil.bag.writer import BagWriter, qos_profile

    content: dict[str, list[tuple[int, bytes]]] = {t: [] for t in SMALL_TOPICS}
    sizes = {"chunk_size": chunk_size} if chunk_size else {}
    with BagWriter(path, settings=settings, **sizes) as bag:
        ids = {
            topic: bag.add_topic(topic, msgtype, offered_qos_profiles=[qos_profile(depth=1000)])
            for topic, msgtype in SMALL_TOPICS.items()
        }
        t = start_ns
        for k in range(ticks):
            if gap_every and k and k % gap_every == 0:
                t += 20_000_000
            for i, (topic, msgtype) in enumerate(SMALL_TOPICS.items()):
                data = cdr(msgtype, k)
                stamp = t + i * 1000
                bag.write(ids[topic], stamp, data)
                content[topic].append((stamp, data))
            t += period_ns
    return content
