"""Plain-text tables of figures (Markdown), shared by every report of the project."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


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


def with_unit(value: Any, unit: str) -> str:
    """A table cell that carries its unit, ``263.1 rad/s^2`` (a dash for no value), where the
    cells of one row or column are not all in the same unit."""
    return format_value(value) if value is None else f"{format_value(value)} {unit}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table, columns padded so it also reads well in a terminal."""
    cells = [list(header)] + [[format_value(v) for v in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(cells[0], widths, strict=True)) + " |"]
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in cells[1:]:
        lines.append("| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |")
    return "\n".join(lines)
