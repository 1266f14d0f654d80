"""Time stamps in integer nanoseconds: the one conversion between ``sec``/``nanosec`` pairs
(``builtin_interfaces`` Time and Duration, from rclpy or decoded by rosbags) and nanoseconds.

No rclpy import: the launcher, the bag tools and the CDR codec use it as well as the nodes.
"""

from __future__ import annotations

from typing import Any, Protocol

#: Nanoseconds per second.
NANOSECONDS = 1_000_000_000


class SecNanosec(Protocol):
    """Anything with ``sec`` and ``nanosec`` fields (Time, Duration, a decoded stamp)."""

    sec: Any
    nanosec: Any


def to_ns(stamp: SecNanosec) -> int:
    """Integer nanoseconds of a ``sec``/``nanosec`` pair."""
    return int(stamp.sec) * NANOSECONDS + int(stamp.nanosec)


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of integer nanoseconds (``nanosec`` in [0, 1e9))."""
    sec, nanosec = divmod(ns, NANOSECONDS)
    return sec, nanosec


def header_stamp_ns(message: Any) -> int:
    """``header.stamp`` of a message in integer nanoseconds."""
    return to_ns(message.header.stamp)
