"""The CDR codec of the hot path, byte for byte against rclpy and rosbags."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from servo_control.base import ControlOutput
from servo_sil.ros import messages
from servo_sil.ros.cdr import (
    CdrError,
    JointStateLayout,
    decode_clock,
    decode_joint_state,
    encode_clock,
    encode_joint_state,
    stamp_of,
)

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
    msg = JointState(name=f["name"], position=f["position"], velocity=f["velocity"],
                     effort=f["effort"])  # fmt: skip
    msg.header.stamp = Time(sec=f["stamp_ns"] // NS, nanosec=f["stamp_ns"] % NS)
    msg.header.frame_id = f["frame_id"]
    return msg


def rosbags_bytes(f: dict) -> bytes:
    t = TYPES.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=f["stamp_ns"] // NS,
                                                   nanosec=f["stamp_ns"] % NS),
            frame_id=f["frame_id"],
        ),
        name=f["name"],
        position=np.array(f["position"], dtype=float),
        velocity=np.array(f["velocity"], dtype=float),
        effort=np.array(f["effort"], dtype=float),
    )  # fmt: skip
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
    out = ControlOutput(1.0, 0.5, 16.0, -0.25, 1.0, 3.0)
    pairs = [
        (messages.state_bytes(7, 1.0, 2.0, 3.0), messages.joint_state_msg(7, 1.0, 2.0, 3.0)),
        (messages.effort_bytes(7, -4.0, "asmc"), messages.effort_msg(7, -4.0, "asmc")),
        (messages.internals_bytes(7, "asmc", out), messages.internals_msg(7, "asmc", out)),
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
    assert data == bytes(TYPES.serialize_cdr(
        TYPES.types["rosgraph_msgs/msg/Clock"](
            clock=TYPES.types["builtin_interfaces/msg/Time"](sec=12, nanosec=345)),
        "rosgraph_msgs/msg/Clock",
    ))  # fmt: skip
    assert decode_clock(data) == stamp == stamp_of(serialize_message(msg))


def test_malformed_bytes_are_refused() -> None:
    with pytest.raises(CdrError):
        decode_joint_state(b"\x01\x00\x00\x00" + bytes(40))  # big endian
    with pytest.raises(CdrError):
        decode_joint_state(messages.state_bytes(0, 1.0, 2.0, 3.0)[:40])
