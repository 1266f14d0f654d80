"""Conversions between the pure core's values and the graph's standard messages, and QoS."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import lru_cache, partial
from typing import Any

from builtin_interfaces.msg import Duration, Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from servo_control.base import ControlOutput
from servo_sil.interfaces import JOINT_NAME
from servo_sil.ros.cdr import (
    JointStateLayout,
    TrajectoryLayout,
    decode_joint_state,
    decode_trajectory,
)
from servo_sil.ros.stamps import NANOSECONDS
from servo_sim.reference import ReferenceSample

#: History of every stream: 10 s at 1 kHz, so a subscriber (the recorder) that was starved of
#: CPU for a moment still gets every sample re-sent (with the 100 ms heartbeat of
#: config/fastdds_profiles.xml).
HISTORY_DEPTH = 10_000

#: Streams of the 1 kHz loop: reliable, keep-last HISTORY_DEPTH.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=HISTORY_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def state_qos(depth: int) -> QoSProfile:
    """What a controller takes from /joint_states: reliable, keep-last ``depth``. Depth 1 in real
    time, so that a controller that fell behind answers the newest state instead of working
    through a backlog of stale ones; deep otherwise (a replayed bag must not lose a sample)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def reference_qos(chunk: int) -> QoSProfile:
    """What the reference publishes with: ahead of time, kept for late joiners (a restarted
    controller, the recorder), and as deep as every stream, HISTORY_DEPTH samples (10 s) in
    ``chunk``-sample messages. A transient-local writer keeps its whole history, so a deeper one
    would only hold more memory (one payload per message, never given back)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=-(-HISTORY_DEPTH // chunk),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def reference_reader_qos(lookahead: int, chunk: int) -> QoSProfile:
    """What a controller takes from /servo/reference: transient-local, but only as many messages
    as can be outstanding (``lookahead`` samples ahead, in ``chunk``-sample messages, twice over).

    A controller that starts late or restarts then gets the newest samples of the publisher's
    deep history (DDS drops the older ones below Python, at no cost), not seconds of old
    references to work through before it can answer the newest state.
    """
    depth = 2 * (-(-(lookahead + chunk) // chunk)) + 8
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


#: /clock: the same profile as the streams it paces.
CLOCK_QOS = STREAM_QOS


class SampleClock:
    """Maps control sample k to its stamp in integer nanoseconds and back (exact, no drift)."""

    def __init__(self, control_period: float) -> None:
        self.control_period = control_period
        self.period_ns = round(control_period * NANOSECONDS)
        if self.period_ns <= 0:
            raise ValueError(f"control_period {control_period} s is below one nanosecond")

    def stamp_ns(self, step: int) -> int:
        """Stamp of sample ``step``."""
        return step * self.period_ns

    def step_of(self, stamp_ns: int) -> int:
        """Sample index of a stamp (nearest sample)."""
        return (stamp_ns + self.period_ns // 2) // self.period_ns


def time_msg(stamp_ns: int) -> Time:
    """``builtin_interfaces/Time`` of a stamp in nanoseconds."""
    return Time(sec=stamp_ns // NANOSECONDS, nanosec=stamp_ns % NANOSECONDS)


def stamp_ns_of(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * NANOSECONDS + stamp.nanosec


def clock_msg(stamp_ns: int) -> Clock:
    """``/clock`` message."""
    return Clock(clock=time_msg(stamp_ns))


def joint_state_msg(stamp_ns: int, position: float, velocity: float, effort: float) -> JointState:
    """Measured state of the servo joint."""
    msg = JointState()
    msg.header.stamp = time_msg(stamp_ns)
    msg.name = [JOINT_NAME]
    msg.position = [position]
    msg.velocity = [velocity]
    msg.effort = [effort]
    return msg


def effort_msg(stamp_ns: int, torque: float, source: str) -> JointState:
    """A torque (command or applied effort); ``frame_id`` names who produced it."""
    msg = JointState()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = source
    msg.name = [JOINT_NAME]
    msg.effort = [torque]
    return msg


def reference_msg(samples: list[tuple[int, ReferenceSample]]) -> JointTrajectory:
    """Reference samples ``(stamp_ns, sample)`` as one JointTrajectory: stamped with the first
    sample's time, each point at its offset from it."""
    start = samples[0][0]
    msg = JointTrajectory()
    msg.header.stamp = time_msg(start)
    msg.joint_names = [JOINT_NAME]
    points = []
    for stamp, sample in samples:
        point = JointTrajectoryPoint()
        point.positions = [sample.position]
        point.velocities = [sample.velocity]
        point.accelerations = [sample.acceleration]
        offset = stamp - start
        point.time_from_start = Duration(sec=offset // NANOSECONDS, nanosec=offset % NANOSECONDS)
        points.append(point)
    msg.points = points
    return msg


# -- the hot path as CDR bytes (servo_sil.ros.cdr) --------------------------------------------
#: ``/joint_states``: one joint, position, velocity and effort.
STATE_LAYOUT = JointStateLayout("", [JOINT_NAME], 1, 1, 1)


@lru_cache(maxsize=64)
def effort_layout(source: str) -> JointStateLayout:
    """A command or applied torque: ``frame_id`` = who produced it, one effort."""
    return JointStateLayout(source, [JOINT_NAME], 0, 0, 1)


#: ``state_bytes(stamp_ns, position, velocity, effort)``: CDR of :func:`joint_state_msg`.
state_bytes, _decode_state = STATE_LAYOUT.scalar_codec()


@lru_cache(maxsize=64)
def effort_codec(source: str) -> tuple[Callable[..., bytes], Callable[[bytes], Any]]:
    """``(encode(stamp_ns, torque), decode(data) -> (stamp_ns, torque) | None)`` of the
    commands of ``source`` in the graph's own layout."""
    return effort_layout(source).scalar_codec()


def effort_bytes(stamp_ns: int, torque: float, source: str) -> bytes:
    """CDR of :func:`effort_msg`."""
    return effort_codec(source)[0](stamp_ns, torque)


def internals_values(output: ControlOutput) -> tuple[float, ...]:
    """A law's internals (``INTERNAL_SIGNALS``, in order) as the values of one sample: the
    fields after the torque."""
    return output[1:]


def state_of_bytes(data: bytes) -> tuple[int, float, float, float]:
    """``(stamp_ns, position, velocity, effort)`` of a /joint_states message (NaN where an array
    is empty)."""
    fast = _decode_state(data)
    if fast is not None:
        return fast
    msg = decode_joint_state(data)
    return (
        msg.stamp_ns,
        msg.position[0] if msg.position else math.nan,
        msg.velocity[0] if msg.velocity else math.nan,
        msg.effort[0] if msg.effort else math.nan,
    )


def effort_of_bytes(data: bytes, source: str) -> tuple[int, float]:
    """``(stamp_ns, effort[0])`` of a command (NaN when it has no effort); fast when it comes
    from ``source`` with the graph's own layout."""
    fast = effort_codec(source)[1](data)
    if fast is not None:
        return fast
    msg = decode_joint_state(data)
    return msg.stamp_ns, msg.effort[0] if msg.effort else math.nan


@lru_cache(maxsize=256)
def chunk_layout(
    frame_id: str,
    names: tuple[str, ...],
    points: int,
    period_ns: int,
    positions: int,
    efforts: int,
) -> TrajectoryLayout:
    """The layout of a chunk of ``points`` consecutive samples."""
    offsets = [i * period_ns for i in range(points)]
    return TrajectoryLayout(frame_id, names, offsets, positions=positions, efforts=efforts)


class ChunkedStream:
    """Samples of a secondary stream, published ``chunk`` at a time as one JointTrajectory.

    Internals and applied effort are not needed for the next command, so they leave the 1 kHz
    path: one message every ``chunk`` samples (see ``interfaces.APPLIED_EFFORT_TOPIC``). A chunk
    holds consecutive samples of one source; it is published when full, before a sample of
    another ``frame_id`` or after a gap, and by :meth:`flush` (the end of a run).

    Parameters
    ----------
    publish : callable
        ``publish(cdr_bytes)``.
    names : sequence of str
        ``joint_names``.
    period_ns : int
        Control period (the points' spacing), ns.
    chunk : int
        Samples per message (>= 1).
    field : str
        ``"positions"`` or ``"effort"``: the point array that holds a sample's values.
    """

    def __init__(
        self,
        publish: Callable[[bytes], None],
        names: Sequence[str],
        period_ns: int,
        chunk: int,
        field: str,
    ) -> None:
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self._publish = publish
        self._names = tuple(names)
        self._period_ns = period_ns
        self._chunk = chunk
        self._width = len(self._names) if field == "positions" else 1
        self._positions = field == "positions"
        self._frame_id = ""
        self._start = 0
        self._next = 0  # the stamp that continues the chunk
        self._count = 0
        self._values: list[float] = []
        #: ``defer(task)``: where the chunks that :meth:`add` completes are published from
        #: (``HotLoop.defer``: after the poll's takes); None publishes at once.
        self.defer: Callable[[Callable[[], None]], None] | None = None

    def add(self, stamp_ns: int, frame_id: str, values: Sequence[float]) -> None:
        """One sample (``values``: one per name, or the one effort)."""
        if self._count and (stamp_ns != self._next or frame_id != self._frame_id):
            self._complete(self.defer)
        if not self._count:
            self._start, self._frame_id = stamp_ns, frame_id
        self._next = stamp_ns + self._period_ns
        self._values.extend(values)
        self._count += 1
        if self._count == self._chunk:
            self._complete(self.defer)

    def flush(self) -> None:
        """Publish the samples collected so far, if any, at once (the end of a run: run the
        loop's deferred chunks first, ``HotLoop.run_deferred``, to keep their order)."""
        self._complete(None)

    def _complete(self, defer: Callable[[Callable[[], None]], None] | None) -> None:
        if not self._count:
            return
        width = self._width
        layout = chunk_layout(
            self._frame_id,
            self._names,
            self._count,
            self._period_ns,
            width if self._positions else 0,
            0 if self._positions else width,
        )
        data = layout.encode(self._start, self._values)
        if defer is None:
            self._publish(data)
        else:
            defer(partial(self._publish, data))
        self._count = 0
        self._values = []


@lru_cache(maxsize=16)
def reference_layout(points: int, period_ns: int) -> TrajectoryLayout:
    """A reference message of ``points`` consecutive samples (see :func:`reference_msg`)."""
    offsets = [i * period_ns for i in range(points)]
    return TrajectoryLayout("", [JOINT_NAME], offsets, positions=1, velocities=1, accelerations=1)


def reference_bytes(samples: Sequence[tuple[int, ReferenceSample]], period_ns: int) -> bytes:
    """CDR of :func:`reference_msg` for consecutive samples ``period_ns`` apart."""
    values = [v for _, r in samples for v in (r.position, r.velocity, r.acceleration)]
    return reference_layout(len(samples), period_ns).encode(samples[0][0], values)


def reference_of_bytes(
    data: bytes, layout: TrajectoryLayout | None = None, period_ns: int = 0
) -> list[tuple[int, ReferenceSample]]:
    """``(stamp_ns, sample)`` of every point of a reference message's CDR bytes (a point
    without position, velocity or acceleration is malformed: ``IndexError``).

    With the ``layout`` the message most likely has (``reference_layout(chunk, period_ns)``)
    it is read in one ``unpack_from``; any other message is decoded field by field.
    """
    fast = layout.decode(data) if layout is not None else None
    if fast is not None:
        start, values = fast
        return [
            (start + i * period_ns, ReferenceSample(values[j], values[j + 1], values[j + 2]))
            for i, j in enumerate(range(0, len(values), 3))
        ]
    msg = decode_trajectory(data)
    start = msg.stamp_ns
    return [
        (start + offset, ReferenceSample(x[0], v[0], a[0])) for offset, x, v, a, _ in msg.points
    ]
