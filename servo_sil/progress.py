"""Progress lines and summary tables for long-running commands (plain text, stderr/stdout)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any


def progress_printer(label: str, stream: Any = sys.stderr) -> Callable[[float], None]:
    """A callback that prints ``label: NN %`` with elapsed time as the fraction grows."""
    start = time.perf_counter()

    def report(fraction: float) -> None:
        elapsed = time.perf_counter() - start
        end = "\n" if fraction >= 1.0 else "\r"
        stream.write(f"  {label}: {100.0 * fraction:5.1f} %  ({elapsed:5.1f} s){end}")
        stream.flush()

    return report


def format_value(value: Any) -> str:
    """Short, readable text of a number (None as a dash)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value == 0.0:
            return "0"
        magnitude = abs(value)
        return f"{value:.3e}" if magnitude < 1e-2 or magnitude >= 1e5 else f"{value:.4g}"
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table, columns padded so it also reads well in a terminal."""
    cells = [list(header)] + [[format_value(v) for v in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(cells[0], widths, strict=True)) + " |"]
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in cells[1:]:
        lines.append("| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |")
    return "\n".join(lines)
