"""The figure record of the benchmark and its report: one figure per measured quantity, the
table in section order, and strict JSON.

A figure is ``{"label", "unit", "value", "repetitions", "min", "median", "max", "target",
"meets"}`` (``value`` is the median where a figure is repeated; ``min``/``max`` are None for a
single measurement; ``target``/``meets`` are None where the project sets no target).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypedDict

import numpy as np

from servo_sil.analysis.progress import format_value, markdown_table


class Figure(TypedDict):
    """One figure of the report (see the module docstring)."""

    label: str
    unit: str
    value: float | int | None
    repetitions: int
    min: float | int | None
    median: float | int | None
    max: float | int | None
    target: str | None
    meets: bool | None


#: Figures by key (``section.name``, e.g. ``core.closed_loop_wall_s``).
Figures = dict[str, Figure]

#: Section order of the report.
SECTIONS: tuple[str, ...] = (
    "core",
    "sweep",
    "sweep_large",
    "tune",
    "round_trip",
    "lockstep",
    "requests",
    "realtime idle",
    "realtime loaded",
    "quality idle",
    "quality loaded",
    "recorder",
    "replay",
    "startup",
    "network",
    "soak",
)


def figure(
    label: str,
    unit: str,
    values: Sequence[float | int | None],
    target: str | None = None,
    meets: Callable[[float], bool] | None = None,
    judge: str = "value",
) -> Figure:
    """One figure of the report from its measured values (median of repeated ones).

    Parameters
    ----------
    label, unit : str
        What it is and its unit, as printed.
    values : sequence of float
        One value per repetition (None values are dropped; no value gives ``value`` None).
    target : str, optional
        The project's target, as text (e.g. ``">= 5"``).
    meets : callable, optional
        ``meets(value) -> bool`` checks the target.
    judge : str
        What ``meets`` is applied to: the ``value`` (median), or the worst run, ``min`` or
        ``max`` of the values (targets that must hold in every run).
    """
    data = [v for v in values if v is not None]
    value: float | int | None = None
    low = high = None
    if data:
        value = data[0] if len(data) == 1 else float(np.median(np.asarray(data, dtype=float)))
        if len(data) > 1:
            low, high = min(data), max(data)
    return {
        "label": label,
        "unit": unit,
        "value": value,
        "repetitions": len(data),
        "min": low,
        "median": value if len(data) > 1 else None,
        "max": high,
        "target": target if judge == "value" or target is None else f"{target} in every run",
        "meets": None
        if meets is None or value is None
        else bool(
            meets(value if judge == "value" else (min(data) if judge == "min" else max(data)))
        ),
    }


def in_ms(summary: Mapping[str, Any] | None, key: str) -> float | None:
    """``summary[key]`` (seconds) in milliseconds; None where the summary or the key has none."""
    return None if not summary or summary.get(key) is None else 1e3 * float(summary[key])


def section_of(key: str) -> str:
    """Report section of a figure key (``realtime.idle.x`` -> ``realtime idle``)."""
    head, _, rest = key.partition(".")
    if head in ("realtime", "quality"):
        return f"{head} {rest.partition('.')[0]}"
    return head


def _cell(value: Any) -> str:
    if isinstance(value, float) and abs(value) >= 1e4:
        return f"{value:,.0f}"
    return format_value(value)


def figure_rows(figures: Mapping[str, Figure]) -> list[list[str]]:
    """Table rows: figure, value, unit, runs, min, median, max, target."""
    rows = []
    order = {name: i for i, name in enumerate(SECTIONS)}
    keyed = sorted(figures.items(), key=lambda kv: order.get(section_of(kv[0]), len(order)))
    for _key, f in keyed:
        target = f["target"] or ""
        if f["meets"] is not None:
            target = f"{target} ({'met' if f['meets'] else 'MISSED'})"
        rows.append(
            [
                f["label"],
                _cell(f["value"]),
                f["unit"],
                str(f["repetitions"]),
                _cell(f["min"]),
                _cell(f["median"]),
                _cell(f["max"]),
                target,
            ]
        )
    return rows


def markdown_report(result: Mapping[str, Any]) -> str:
    """The machine, the command and the table of every figure, as Markdown."""
    m = result["machine"]
    lines = [
        f"`{result['command']}` on {m['cores']} cores ({m['cpu']}), {m['os']}; Python"
        f" {m['python']}, rclpy {m['rclpy']}, numpy {m['numpy']}, {m['rmw']}; git"
        f" {m['git_revision']}; {m['date']}; {result['elapsed_s']:.0f} s in all; load average"
        f" (1, 5, 15 min) {m['load_average_at_start']} at start,"
        f" {result.get('load_average_at_end')} at the end.",
        "",
        markdown_table(
            ("figure", "value", "unit", "runs", "min", "median", "max", "target"),
            figure_rows(result["figures"]),
        ),
    ]
    budget = budget_table(result["figures"])
    if budget:
        lines += [
            "",
            "Step budget, us per step (one timed run each; `lockstep.budget.*`):",
            "",
            budget,
        ]
    missed = [f["label"] for f in result["figures"].values() if f["meets"] is False]
    if missed:
        lines += ["", "Missed targets: " + "; ".join(missed) + "."]
    return "\n".join(lines)


def budget_table(figures: Mapping[str, Figure]) -> str:
    """The ``lockstep.budget.<config>.<row>`` figures as one table: a row per category, a
    column per configuration (empty when there are none)."""
    columns: dict[str, dict[str, Any]] = {}
    for key, f in figures.items():
        if key.startswith("lockstep.budget."):
            config, _, row = key.removeprefix("lockstep.budget.").rpartition(".")
            columns.setdefault(config, {})[row] = f["value"]
    if not columns:
        return ""
    rows = list(dict.fromkeys(row for values in columns.values() for row in values))
    return markdown_table(
        ("us per step", *(c.replace("_", " ") for c in columns)),
        [[row, *(_cell(columns[c].get(row)) for c in columns)] for row in rows],
    )


def json_ready(value: Any) -> Any:
    """``value`` with non-finite floats as None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value
