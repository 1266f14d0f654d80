"""The CDR codec of the hot path, byte for byte against rclpy and rosbags."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from servo_sil import interfaces
from servo_sil.ros import messages
from servo_sil.ros.cdr import (
    CdrError,
    JointStateLayout,
    TrajectoryLayout,
    decode_clock,
    decode_joint_state,
    decode_trajectory,
    encode_clock,
    encode_joint_state,
    stamp_of,
)
from servo_sim.reference import ReferenceSample

TYPES = get_typestore(Stores.ROS2_JAZZY)
NS = 1_000_000_000


def random_fields(rng: random.Random) -> dict:
    def text() -> str:
        return "".join(rng.choice("abcdefgh_xyz/") for _ in range(rng.randrange(0, 9)))

    def values() -> list[float]:
        return [rng.uniform(-1e3, 1e3) for _ in range(rng.randrange(0, 4))]

    return dict(
        stamp_ns=rng.randrange(0, 2**31) * NS + rng.randrange(0, NS),
        frame_id=text(),
        name=[text() for _ in range(rng.randrange(0, 4))],
        position=values(),
        velocity=values(),
        effort=values(),
    )


def rclpy_msg(f: dict) -> JointState:
    msg = JointState(
        name=f["name"], position=f["position"], velocity=f["velocity"], effort=f["effort"]
    )
    msg.header.stamp = Time(sec=f["stamp_ns"] // NS, nanosec=f["stamp_ns"] % NS)
    msg.header.frame_id = f["frame_id"]
    return msg


def rosbags_bytes(f: dict) -> bytes:
    t = TYPES.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](
                sec=f["stamp_ns"] // NS, nanosec=f["stamp_ns"] % NS
            ),
            frame_id=f["frame_id"],
        ),
        name=f["name"],
        position=np.array(f["position"], dtype=float),
        velocity=np.array(f["velocity"], dtype=float),
        effort=np.array(f["effort"], dtype=float),
    )
    return bytes(TYPES.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def layout_of(f: dict) -> JointStateLayout:
    return JointStateLayout(
        f["frame_id"], f["name"], len(f["position"]), len(f["velocity"]), len(f["effort"])
    )


def test_joint_state_matches_rclpy_and_rosbags() -> None:
    rng = random.Random(9)
    for _ in range(500):
        check_one(random_fields(rng))


def check_one(f: dict) -> None:
    ours = encode_joint_state(**f)
    # rosbags writes exact sizes and zero padding: identical bytes.
    assert ours == rosbags_bytes(f)
    # rclpy may append trailing bytes and leaves padding unset: every other byte is ours.
    theirs = serialize_message(rclpy_msg(f))
    layout = layout_of(f)
    assert layout.size == len(ours) <= len(theirs)
    pad = set(layout.padding)
    assert all(theirs[i] == ours[i] for i in range(len(ours)) if i not in pad)
    assert all(ours[i] == 0 for i in pad)
    # Both directions decode to the same message.
    assert deserialize_message(ours, JointState) == rclpy_msg(f)
    for data in (ours, theirs):
        decoded = decode_joint_state(data)
        assert decoded.stamp_ns == f["stamp_ns"] and decoded.frame_id == f["frame_id"]
        assert list(decoded.name) == f["name"]
        for key in ("position", "velocity", "effort"):
            assert list(getattr(decoded, key)) == f[key]
    decoded = TYPES.deserialize_cdr(ours, "sensor_msgs/msg/JointState")
    assert decoded.header.frame_id == f["frame_id"] and list(decoded.effort) == f["effort"]


def test_layout_fast_path() -> None:
    layout = messages.STATE_LAYOUT
    data = layout.encode(1_500_000, (0.25,), (-1.0,), (12.5,))
    assert layout.decode(data) == (1_500_000, (0.25, -1.0, 12.5))
    assert messages.state_of_bytes(data) == (1_500_000, 0.25, -1.0, 12.5)
    # rclpy's bytes (unset padding, trailing bytes) take the general path to the same values.
    rclpy_bytes = serialize_message(messages.joint_state_msg(1_500_000, 0.25, -1.0, 12.5))
    assert messages.state_of_bytes(rclpy_bytes) == (1_500_000, 0.25, -1.0, 12.5)
    # Another layout is not mistaken for this one.
    assert layout.decode(messages.effort_bytes(0, 1.0, "smc")) is None
    assert layout.decode(data[:-1]) is None


def test_graph_messages_equal_their_rclpy_counterparts() -> None:
    pairs = [
        (messages.state_bytes(7, 1.0, 2.0, 3.0), messages.joint_state_msg(7, 1.0, 2.0, 3.0)),
        (messages.effort_bytes(7, -4.0, "asmc"), messages.effort_msg(7, -4.0, "asmc")),
    ]
    for data, msg in pairs:
        assert deserialize_message(data, JointState) == msg
    assert messages.effort_of_bytes(pairs[1][0], "asmc") == (7, -4.0)
    assert messages.effort_of_bytes(serialize_message(pairs[1][1]), "asmc") == (7, -4.0)
    no_effort = encode_joint_state(9, "smc", ["servo_joint"])
    stamp, torque = messages.effort_of_bytes(no_effort, "smc")
    assert stamp == 9 and math.isnan(torque)


def test_clock() -> None:
    stamp = 12 * NS + 345
    data = encode_clock(stamp)
    msg = Clock(clock=Time(sec=12, nanosec=345))
    assert deserialize_message(data, Clock) == msg
    assert serialize_message(msg)[: len(data)] == data
    assert data == bytes(
        TYPES.serialize_cdr(
            TYPES.types["rosgraph_msgs/msg/Clock"](
                clock=TYPES.types["builtin_interfaces/msg/Time"](sec=12, nanosec=345)
            ),
            "rosgraph_msgs/msg/Clock",
        )
    )
    assert decode_clock(data) == stamp == stamp_of(serialize_message(msg))


def test_malformed_bytes_are_refused() -> None:
    with pytest.raises(CdrError):
        decode_joint_state(b"\x01\x00\x00\x00" + bytes(40))  # big endian
    with pytest.raises(CdrError):
        decode_joint_state(messages.state_bytes(0, 1.0, 2.0, 3.0)[:40])


def random_trajectory(rng: random.Random) -> dict:
    counts = [rng.randrange(0, 4) for _ in range(4)]
    points = rng.randrange(0, 5)
    return dict(
        stamp_ns=rng.randrange(0, 2**31) * NS + rng.randrange(0, NS),
        frame_id="".join(rng.choice("xyz_") for _ in range(rng.randrange(0, 6))),
        names=[
            "".join(rng.choice("abc") for _ in range(rng.randrange(0, 7)))
            for _ in range(rng.randrange(0, 4))
        ],
        offsets=[rng.randrange(0, 10 * NS) for _ in range(points)],
        counts=counts,
        values=[rng.uniform(-1e3, 1e3) for _ in range(points * sum(counts))],
    )


def trajectory_arrays(f: dict) -> list[list[list[float]]]:
    """Per point, its positions, velocities, accelerations and effort."""
    values = iter(f["values"])
    return [[[next(values) for _ in range(n)] for n in f["counts"]] for _ in f["offsets"]]


def test_trajectory_layout_matches_rclpy_and_rosbags() -> None:
    rng = random.Random(5)
    t = TYPES.types
    for _ in range(300):
        f = random_trajectory(rng)
        positions, velocities, accelerations, efforts = f["counts"]
        layout = TrajectoryLayout(
            f["frame_id"],
            f["names"],
            f["offsets"],
            positions=positions,
            velocities=velocities,
            accelerations=accelerations,
            efforts=efforts,
        )
        ours = layout.encode(f["stamp_ns"], f["values"])
        assert len(ours) == layout.size
        arrays = trajectory_arrays(f)
        stamp = t["builtin_interfaces/msg/Time"](
            sec=f["stamp_ns"] // NS, nanosec=f["stamp_ns"] % NS
        )
        points = [
            t["trajectory_msgs/msg/JointTrajectoryPoint"](
                *(np.array(a, dtype=float) for a in point),
                time_from_start=t["builtin_interfaces/msg/Duration"](sec=o // NS, nanosec=o % NS),
            )
            for point, o in zip(arrays, f["offsets"], strict=True)
        ]
        msg = t["trajectory_msgs/msg/JointTrajectory"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=f["frame_id"]),
            joint_names=f["names"],
            points=points,
        )
        # rosbags writes exact sizes and zero padding: identical bytes.
        assert ours == bytes(TYPES.serialize_cdr(msg, "trajectory_msgs/msg/JointTrajectory"))
        # rclpy reads every field back.
        decoded = deserialize_message(ours, JointTrajectory)
        assert decoded.header.frame_id == f["frame_id"]
        assert list(decoded.joint_names) == f["names"]
        assert [
            [list(p.positions), list(p.velocities), list(p.accelerations), list(p.effort)]
            for p in decoded.points
        ] == arrays
        assert [
            p.time_from_start.sec * NS + p.time_from_start.nanosec for p in decoded.points
        ] == f["offsets"]
        # Our decoder, on our bytes and on rclpy's (unset padding, trailing bytes).
        for data in (ours, serialize_message(decoded)):
            back = decode_trajectory(data)
            assert (back.stamp_ns, back.frame_id, list(back.joint_names)) == (
                f["stamp_ns"],
                f["frame_id"],
                f["names"],
            )
            assert [list(map(list, p[1:])) for p in back.points] == arrays
            assert [p[0] for p in back.points] == f["offsets"]


def test_reference_bytes_equal_the_reference_message() -> None:
    samples = [(k * 1_000_000, ReferenceSample(0.1 * k, -k, 2.5 * k)) for k in range(7, 17)]
    data = messages.reference_bytes(samples, 1_000_000)
    assert deserialize_message(data, JointTrajectory) == messages.reference_msg(samples)
    assert messages.reference_of_bytes(data) == samples
    assert messages.reference_of_bytes(serialize_message(messages.reference_msg(samples))) == (
        samples
    )
    with pytest.raises(CdrError):
        decode_trajectory(data[:-9])


def test_chunked_stream_splits_at_full_source_change_gap_and_flush() -> None:
    sent: list[bytes] = []
    stream = messages.ChunkedStream(sent.append, ["servo_joint"], 1_000_000, 3, "effort")
    samples = [(k * 1_000_000, "smc", float(k)) for k in range(5)]  # 3 + 2 (source change)
    samples += [(k * 1_000_000, "dsmc", float(k)) for k in range(5, 7)]  # 2 (a gap follows)
    samples += [(9_000_000, "dsmc", 9.0)]  # 1 (flushed)
    for stamp, source, torque in samples:
        stream.add(stamp, source, (torque,))
    stream.flush()
    stream.flush()  # nothing left: nothing sent
    decoded = [deserialize_message(data, JointTrajectory) for data in sent]
    assert [len(m.points) for m in decoded] == [3, 2, 2, 1]
    flat = [sample for m in decoded for sample in interfaces.applied_samples(m)]
    assert flat == [(stamp, torque, source) for stamp, source, torque in samples]
    internals = messages.ChunkedStream(sent.append, ["s", "beta"], 1_000_000, 10, "positions")
    internals.add(4_000_000, "asmc", (0.5, 2.0))
    internals.flush()
    (chunk,) = interfaces.internals_samples(deserialize_message(sent[-1], JointTrajectory))
    assert chunk == (4_000_000, {"s": 0.5, "beta": 2.0})


def test_chunked_stream_defers_the_chunks_that_add_completes() -> None:
    from servo_sil.ros.hot_loop import HotLoop

    loop = HotLoop(context=None, executor=None)  # defer / run_deferred touch no rcl handle
    sent: list[bytes] = []
    stream = messages.ChunkedStream(sent.append, ["servo_joint"], 1_000_000, 2, "effort")
    stream.defer = loop.defer
    for k in range(5):
        stream.add(k * 1_000_000, "smc", (float(k),))
    assert sent == []  # two full chunks wait for the end of the poll
    loop.run_deferred()
    assert len(sent) == 2
    stream.flush()  # the end of a run: at once
    loop.run_deferred()  # nothing deferred is left
    stamps = [
        stamp
        for data in sent
        for stamp, _, _ in interfaces.applied_samples(deserialize_message(data, JointTrajectory))
    ]
    assert stamps == [k * 1_000_000 for k in range(5)]


def test_hot_loop_runs_deferred_tasks_in_order_with_those_they_defer() -> None:
    from servo_sil.ros.hot_loop import HotLoop

    loop = HotLoop(context=None, executor=None)
    done: list[str] = []
    loop.defer(lambda: done.append("a"))
    loop.defer(lambda: (done.append("b"), loop.defer(lambda: done.append("c"))))
    loop.run_deferred()
    assert done == ["a", "b", "c"]
    loop.run_deferred()
    assert done == ["a", "b", "c"]


FINITE = st.floats(allow_nan=False, allow_infinity=False)
NAMES = st.text(st.characters(blacklist_characters="\x00", codec="utf-8"), max_size=12)


@given(
    stamp_ns=st.integers(0, 2**31 * NS - 1),
    frame_id=NAMES,
    name=st.lists(NAMES, max_size=3),
    arrays=st.tuples(*(st.lists(FINITE, max_size=4) for _ in range(3))),
)
def test_any_joint_state_round_trips(stamp_ns, frame_id, name, arrays) -> None:
    data = encode_joint_state(stamp_ns, frame_id, name, *arrays)
    decoded = decode_joint_state(data)
    assert decoded == (stamp_ns, frame_id, tuple(name), *map(tuple, arrays))
    assert stamp_of(data) == stamp_ns


@given(st.integers(0, 2**31 * NS - 1))
def test_any_clock_round_trips(stamp_ns: int) -> None:
    assert decode_clock(encode_clock(stamp_ns)) == stamp_ns


@given(
    base=st.sampled_from(["state", "trajectory", "clock"]),
    edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=6),
    cut=st.floats(0, 1),
)
def test_damaged_cdr_is_decoded_or_refused_with_a_cdr_error(base, edits, cut) -> None:
    """Flipped bytes and truncation: a CdrError (one line), never another exception."""
    data = bytearray(
        messages.state_bytes(12 * NS + 5, 1.0, 2.0, 3.0)
        if base == "state"
        else encode_clock(7 * NS)
        if base == "clock"
        else TrajectoryLayout("f", ["j"], [0, NS], positions=1, velocities=1).encode(
            3 * NS, [0.5] * 4
        )
    )
    for where, value in edits:
        data[int(where * (len(data) - 1))] = value
    data = data[: int(cut * len(data)) + 1] if cut < 0.95 else data
    for decode in (decode_joint_state, decode_trajectory, stamp_of):
        try:
            decode(bytes(data))
        except CdrError as error:
            assert "\n" not in str(error)
