"""The simulation timeline of a recording: which time a recorded message is logged at.

A bag is recorded on the simulation's clock, as ``ros2 bag record --use-sim-time`` does, so
that every tool (Foxglove, PlotJuggler, ``ros2 bag play``, ``servo-sil replay``) shows a 2 s run
as 2 s with samples 1 ms apart:

- a message whose type starts with a stamp (a ``std_msgs/Header`` or a ``builtin_interfaces/Time``
  as its first field: every topic of the graph, ``/clock`` included) is logged, and published,
  at that stamp (its *source stamp*);
- any other message is logged at the newest clock received so far (0 before the first),
  which is what ``--use-sim-time`` gives it. The clock is every topic of type
  ``rosgraph_msgs/msg/Clock``: ``/clock``, or the graph's ``<ns>/clock`` under a namespace.

The stamp is read from the CDR bytes directly (the first field sits right after the 4-byte
encapsulation header), so the recorder needs no decoding. No rclpy import.

Bags recorded before this (log time = wall clock) carry no :data:`TIMELINE_KEY` in
``metadata.yaml`` ``custom_data``; :func:`timeline_of` tells the two kinds apart.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from functools import cache

from servo_sil.interfaces import CLOCK_TOPIC, CLOCK_TYPE
from servo_sil.ros.stamps import NANOSECONDS

#: ``custom_data`` key of metadata.yaml naming the bag's timeline, and its values.
TIMELINE_KEY = "servo_sil_timeline"
SIMULATION = "simulation"
WALL_CLOCK = "wall_clock"

_STAMP_TYPES = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")
_LITTLE = struct.Struct("<iI")
_BIG = struct.Struct(">iI")


@cache
def has_source_stamp(msgtype: str) -> bool:
    """True if ``msgtype``'s first field is a Header or a Time (its CDR starts with a stamp)."""
    from servo_sil.bag.schemas import typestore

    fields = typestore().fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    _name, (_kind, inner) = fields[1][0]
    return inner in _STAMP_TYPES


def source_stamp_ns(data: bytes | memoryview) -> int:
    """Stamp (ns) at the start of a CDR message whose first field is a Header or a Time.

    Raises ValueError if the bytes are too short to hold one.
    """
    if len(data) < 12:
        raise ValueError(f"{len(data)} bytes of CDR cannot hold a stamp")
    layout = _LITTLE if data[1] & 1 else _BIG  # encapsulation 0x0001: CDR little endian
    sec, nanosec = layout.unpack_from(data, 4)
    return sec * NANOSECONDS + nanosec


class SimTimeline:
    """Log and publish times of recorded messages on the simulation's clock (see the module)."""

    def __init__(self) -> None:
        #: Newest clock value received (ns); 0 before the first.
        self.clock_ns = 0
        #: The topics that carry the clock (``/clock``, and each Clock topic seen).
        self.clock_topics = {CLOCK_TOPIC}

    def add_clock(self, topic: str) -> None:
        """Messages of ``topic`` (a ``rosgraph_msgs/msg/Clock`` topic) set the clock."""
        self.clock_topics.add(topic)

    def stamped(self, topic: str, msgtype: str) -> bool:
        """Whether messages of ``topic`` are timed by their own stamp (decide once per topic)."""
        return has_source_stamp(msgtype)

    def recorder(
        self, topic: str, msgtype: str, write: Callable[[int, bytes, int], None]
    ) -> Callable[[bytes], None]:
        """``on_message(data)`` that calls ``write(log_time_ns, data, publish_time_ns)`` with
        the times of :meth:`times`, the recorder's hot path (one ``unpack_from`` per message
        of a stamped topic in little-endian CDR)."""
        stamped = self.stamped(topic, msgtype)
        if msgtype == CLOCK_TYPE:
            self.add_clock(topic)
        if not stamped or topic in self.clock_topics:

            def on_other(data: bytes) -> None:
                log_time, publish_time = self.times(topic, stamped, data)
                write(log_time, data, publish_time)

            return on_other
        unpack = _LITTLE.unpack_from

        def on_stamped(data: bytes) -> None:
            if len(data) >= 12 and data[1] & 1:
                sec, nanosec = unpack(data, 4)
                stamp = sec * NANOSECONDS + nanosec
                write(stamp, data, stamp)
            else:
                log_time, publish_time = self.times(topic, True, data)
                write(log_time, data, publish_time)

        return on_stamped

    def times(self, topic: str, stamped: bool, data: bytes | memoryview) -> tuple[int, int]:
        """``(log_time_ns, publish_time_ns)`` of one message of ``topic``."""
        if stamped:
            try:
                stamp = source_stamp_ns(data)
            except ValueError:
                return self.clock_ns, self.clock_ns
            if topic in self.clock_topics and stamp > self.clock_ns:
                self.clock_ns = stamp
            return stamp, stamp
        return self.clock_ns, self.clock_ns


def timeline_of(custom_data: Mapping[str, str]) -> str:
    """:data:`SIMULATION` for a bag recorded on the simulation clock, else :data:`WALL_CLOCK`."""
    return SIMULATION if custom_data.get(TIMELINE_KEY) == SIMULATION else WALL_CLOCK
