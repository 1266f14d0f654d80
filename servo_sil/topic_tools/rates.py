"""Message rates as ``ros2 topic hz`` prints them: a sliding window and the whole run."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from servo_sil.errors import SilError

#: ros2 topic hz's default window, in messages.
DEFAULT_HZ_WINDOW = 10000


@dataclass(frozen=True)
class RateStats:
    """Rate and period statistics over ``window`` intervals (periods in seconds)."""

    rate: float
    min_period: float
    max_period: float
    std_dev: float
    window: int

    def format(self) -> str:
        """The two lines ``ros2 topic hz`` prints."""
        return (
            f"average rate: {self.rate:.3f}\n"
            f"\tmin: {self.min_period:.3f}s max: {self.max_period:.3f}s"
            f" std dev: {self.std_dev:.5f}s window: {self.window}"
        )


class RateMeter:
    """Intervals between message times: a sliding window (like ros2 hz) and the whole run.

    Times are in nanoseconds; a time earlier than the previous one (a replayed bag that loops, a
    simulation restarted) resets the window, as ``ros2 topic hz`` does on a time reset.
    """

    def __init__(self, window: int = DEFAULT_HZ_WINDOW) -> None:
        if window < 1:
            raise SilError("--window must be at least 1 message")
        self._intervals: deque[int] = deque(maxlen=window)
        self._last: int | None = None
        self.messages = 0
        self.resets = 0
        self._count = 0
        self._sum = 0.0
        self._sum_sq = 0.0
        self._min = math.inf
        self._max = 0.0

    def add(self, t_ns: int) -> None:
        """Record a message at time ``t_ns``."""
        self.messages += 1
        if self._last is not None and t_ns < self._last:
            self._intervals.clear()
            self.resets += 1
        elif self._last is not None:
            dt = t_ns - self._last
            self._intervals.append(dt)
            self._count += 1
            self._sum += dt
            self._sum_sq += float(dt) * dt
            self._min = min(self._min, dt)
            self._max = max(self._max, dt)
        self._last = t_ns

    def window_stats(self) -> RateStats | None:
        """Statistics of the window (None before the second message)."""
        n = len(self._intervals)
        if n == 0:
            return None
        mean = sum(self._intervals) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in self._intervals) / n)
        return RateStats(
            1e9 / mean if mean > 0 else 0.0,
            min(self._intervals) * 1e-9,
            max(self._intervals) * 1e-9,
            std * 1e-9,
            n,
        )

    def total_stats(self) -> RateStats | None:
        """Statistics of every interval since the start (None before the second message)."""
        n = self._count
        if n == 0:
            return None
        mean = self._sum / n
        variance = max(self._sum_sq / n - mean * mean, 0.0)
        return RateStats(
            1e9 / mean if mean > 0 else 0.0,
            self._min * 1e-9,
            self._max * 1e-9,
            math.sqrt(variance) * 1e-9,
            n,
        )


def has_header_stamp(cls: Any) -> bool:
    """True when messages of ``cls`` carry ``header.stamp`` (std_msgs/Header)."""
    fields = cls.get_fields_and_field_types()
    return fields.get("header") == "std_msgs/Header"
