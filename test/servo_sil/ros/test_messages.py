"""The graph's messages (servo_sil.ros.messages): objects and raw CDR bytes agree, stamps exact."""

from __future__ import annotations

import pytest

from servo_control.base import INTERNAL_SIGNALS, ControlOutput
from servo_sil.interfaces import JOINT_NAME
from servo_sil.ros import messages
from servo_sim.reference import ReferenceSample


def test_sample_clock_is_exact_over_long_runs() -> None:
    clock = messages.SampleClock(1e-3)
    assert clock.period_ns == 1_000_000
    for step in (0, 1, 999, 10**7):
        assert clock.step_of(clock.stamp_ns(step)) == step
    assert clock.step_of(clock.stamp_ns(5) + 400_000) == 5  # nearest sample
    with pytest.raises(ValueError, match="below one nanosecond"):
        messages.SampleClock(1e-10)


def test_time_messages() -> None:
    ns = 12 * messages.NANOSECONDS + 345
    assert messages.stamp_ns_of(messages.time_msg(ns)) == ns
    assert messages.stamp_ns_of(messages.clock_msg(ns).clock) == ns


def fields(msg: object) -> tuple:
    return (
        msg.header.stamp.sec,
        msg.header.stamp.nanosec,
        msg.header.frame_id,
        list(msg.name),
        list(msg.position),
        list(msg.velocity),
        list(msg.effort),
    )


def test_state_bytes_decode_to_the_message() -> None:
    """The raw bytes are a JointState equal to the message object (CDR padding may differ)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    msg = messages.joint_state_msg(2_000_000, 0.25, -1.5, 3.0)
    assert list(msg.name) == [JOINT_NAME]
    raw = messages.state_bytes(2_000_000, 0.25, -1.5, 3.0)
    assert fields(deserialize_message(raw, JointState)) == fields(msg)
    assert messages.state_of_bytes(serialize_message(msg)) == (2_000_000, 0.25, -1.5, 3.0)
    assert messages.state_of_bytes(raw) == (2_000_000, 0.25, -1.5, 3.0)


def test_effort_and_internals() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    effort = messages.effort_msg(3_000_000, -0.5, "asmc")
    assert effort.header.frame_id == "asmc"
    raw = messages.effort_bytes(3_000_000, -0.5, "asmc")
    assert fields(deserialize_message(raw, JointState)) == fields(effort)
    assert messages.effort_of_bytes(raw, "asmc") == (3_000_000, -0.5)
    assert messages.effort_of_bytes(serialize_message(effort), "asmc") == (3_000_000, -0.5)
    output = ControlOutput(1.0, 0.1, 2.0, 0.3, 1.0, -0.6)
    values = messages.internals_values(output)
    assert list(values) == [float(getattr(output, s)) for s in INTERNAL_SIGNALS]


def test_reference_round_trip() -> None:
    """The reference as raw CDR both ways, and the message object, agree exactly."""
    from rclpy.serialization import serialize_message

    samples = [(k * 1_000_000, ReferenceSample(0.1 * k, 0.2 * k, -0.3 * k)) for k in range(5)]
    raw = messages.reference_bytes(samples, 1_000_000)
    assert messages.reference_of_bytes(raw) == samples
    assert messages.reference_of_bytes(serialize_message(messages.reference_msg(samples))) == (
        samples
    )


def test_qos_of_the_streams() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    assert messages.STREAM_QOS.depth == messages.HISTORY_DEPTH
    assert messages.STREAM_QOS.reliability == ReliabilityPolicy.RELIABLE
    reference = messages.reference_qos(10)
    assert reference.durability == DurabilityPolicy.TRANSIENT_LOCAL
    # As deep as the streams in samples (10 s), not in messages: a transient-local writer keeps
    # every message of its depth in memory.
    assert reference.depth == messages.HISTORY_DEPTH // 10
    assert messages.reference_qos(3).depth * 3 >= messages.HISTORY_DEPTH
    assert messages.state_qos(1).depth == 1
    # Enough for what can be outstanding: lookahead + chunk samples, in chunk-sample messages.
    assert messages.reference_reader_qos(100, 10).depth >= 2 * 11
