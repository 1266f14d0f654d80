"""Progress lines for long-running commands; the summary tables live in ``servo_sim.tables``."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

from servo_sim.tables import format_value, markdown_table

__all__ = ["format_value", "markdown_table", "progress_printer"]


def progress_printer(label: str, stream: Any = None) -> Callable[[float], None]:
    """A callback that prints ``label: NN %`` with elapsed time as the fraction grows.

    ``stream`` defaults to the ``sys.stderr`` of the time of the call (not of the import).
    """
    stream = sys.stderr if stream is None else stream
    start = time.perf_counter()

    def report(fraction: float) -> None:
        elapsed = time.perf_counter() - start
        end = "\n" if fraction >= 1.0 else "\r"
        left = f", {elapsed * (1.0 - fraction) / fraction:5.1f} s left" if 0 < fraction < 1 else ""
        stream.write(f"  {label}: {100.0 * fraction:5.1f} %  ({elapsed:5.1f} s{left}){end}")
        stream.flush()

    return report
