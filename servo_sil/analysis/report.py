"""Metrics of loaded runs as JSON records and a Markdown table (``metrics.md``/``.json``)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from servo_sil.analysis.progress import markdown_table
from servo_sil.analysis.runs import LoadedRun, describe_gaps
from servo_sim.metrics import (
    CHANGE_METRIC_UNITS,
    GAIN_METRICS,
    METRIC_UNITS,
    change_metrics,
    compute_metrics,
    gain_unit,
    load_claims,
)
from servo_sim.schedule import AppliedChange
from servo_sim.simulation import RunLog
from servo_sim.tables import with_unit


def changes_report(log: RunLog, changes: Sequence[AppliedChange]) -> list[dict[str, Any]]:
    """Every change of a run as it took effect, with the loop's response to it: |e1| before and
    after, and the time it took to get back within the paper's bound (``change_metrics``)."""
    responses = change_metrics(log["t"], log["e1"], sorted({c.t for c in changes}))
    by_time = {r["t"]: r for r in responses}
    return [{**c.to_dict(), **by_time[c.t]} for c in changes]


def changes_table(records: Sequence[dict[str, Any]], with_label: bool = False) -> str:
    """Changes and how the loop met each, as a Markdown table ("never": not back in bound)."""
    keys = list(CHANGE_METRIC_UNITS)
    header = [
        *(["run"] if with_label else []),
        "t (s)",
        "step",
        "change",
        "source",
        *(f"{k} ({CHANGE_METRIC_UNITS[k]})" for k in keys),
    ]
    rows = [
        [
            *([r["label"]] if with_label else []),
            r["t"],
            r["step"],
            f"{r['node']}:{r['name']} {r['old']} -> {r['new']}",
            r["source"],
            *(
                r[k] if r[k] is not None else "never" if k == "recovery_time" else None
                for k in keys
            ),
        ]
        for r in records
    ]
    return markdown_table(header, rows)


def run_metrics_of(run: LoadedRun) -> dict[str, Any]:
    """``compute_metrics`` of a loaded run over its complete samples, with its own eps."""
    mask = run.complete_mask()
    log = run.log
    if not mask.any():  # nothing to measure (e.g. no controller internals): no figures
        return {name: 0 if name == "samples" else None for name in METRIC_UNITS}
    eps = run.setting("band_width")
    band = float(eps) if isinstance(eps, (int, float)) and eps > 0 else None
    return compute_metrics(
        log["t"][mask],
        log["e1"][mask],
        log["s"][mask],
        log["u"][mask],
        log["K"][mask],
        log.control_period,
        band,
    )


def final_law(run: LoadedRun) -> str | None:
    """The law active at the last complete sample of a run (its ``final_gain`` is that law's K)."""
    active = run.active[run.complete_mask()]
    return str(active[-1]) if len(active) and active[-1] else run.controller


def run_changes_of(run: LoadedRun) -> list[dict[str, Any]]:
    """``changes_report`` of a loaded run over its complete samples."""
    if not run.changes:
        return []
    mask = run.complete_mask()
    complete = RunLog({name: run.log[name][mask] for name in ("t", "e1")}, run.log.control_period)
    return changes_report(complete, run.changes)


def metrics_records(runs: Sequence[LoadedRun]) -> list[dict[str, Any]]:
    """One JSON-ready record per run: who it is, then the keys of ``simulate --json`` (and
    ``changes`` for a run with parameter changes)."""
    records = []
    for run in runs:
        metrics = run_metrics_of(run)
        changes = run_changes_of(run)
        records.append(
            {
                "label": run.label,
                "source": str(run.source),
                "controller": run.controller,
                "case": run.case,
                "control_period": run.log.control_period,
                "incomplete_samples": run.incomplete_samples,
                "missing": missing_record(run),
                **{
                    k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in metrics.items()
                },
                "final_gain_unit": gain_unit(final_law(run)),
                **({"changes": changes} if changes else {}),
            }
        )
    return records


def missing_record(run: LoadedRun) -> dict[str, Any]:
    """Stream -> samples missing and where (``[first, last, samples]`` per gap), streams with
    missing samples only; the damaged parts of the source under ``damage``."""
    record: dict[str, Any] = {
        stream: {
            "samples": count,
            "gaps": [[g.start, g.end, g.samples] for g in run.gaps.get(stream, ())],
        }
        for stream, count in run.missing.items()
        if count
    }
    damage = list(run.metadata.get("damage", []))
    return {**record, "damage": damage} if damage else record


def missing_section(runs: Sequence[LoadedRun]) -> str:
    """``## Missing samples`` of metrics.md: per run and stream, how many and where (empty when
    every run is complete)."""
    rows = [
        [run.label, stream, count, describe_gaps(run.gaps.get(stream, ())).removeprefix(": ")]
        for run in runs
        for stream, count in run.missing.items()
        if count
    ]
    damage = [f"- {run.label}: {text}" for run in runs for text in run.metadata.get("damage", [])]
    if not rows and not damage:
        return ""
    table = markdown_table(("run", "stream", "samples missing", "where"), rows) if rows else ""
    skipped = "\n\nDamaged parts of the source, skipped:\n\n" + "\n".join(damage) if damage else ""
    return (
        "\n## Missing samples\n\nThe metrics above are over the complete samples only (every"
        f" stream present); these are missing.\n\n{table}{skipped}\n"
    )


def metric_row(key: str, records: Sequence[dict[str, Any]]) -> list[Any]:
    """``metric, unit, value per run``; a gain metric of laws whose K differ in unit has the
    unit in each cell (``263.1 rad/s^2``, ``19.95 N m``) and says so in the unit column."""
    values = [r.get(key) for r in records]
    if key not in GAIN_METRICS:
        return [key, METRIC_UNITS[key], *values]
    units = [str(r.get("final_gain_unit", "?")) for r in records]
    if len(set(units)) == 1:
        return [key, units[0], *values]
    cells = [with_unit(v, u) for v, u in zip(values, units, strict=True)]
    return [key, "in each cell", *cells]


def metrics_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Metrics as rows, runs as columns, with units."""
    if not records:
        return ""
    keys = [k for k in records[0] if k in METRIC_UNITS]
    header = ["metric", "unit", *[str(r["label"]) for r in records]]
    rows = [metric_row(key, records) for key in keys]
    rows.append(["control_period", "s", *[r["control_period"] for r in records]])
    return markdown_table(header, rows)


def write_metrics(runs: Sequence[LoadedRun], out: str | Path) -> tuple[str, list[Path]]:
    """Write ``metrics.md`` and ``metrics.json`` in ``out``; returns the table and the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records = metrics_records(runs)
    table = metrics_markdown(records)
    md = out / "metrics.md"
    sources = "\n".join(f"- {r['label']}: `{r['source']}`" for r in records)
    changes = [{"label": r["label"], **c} for r in records for c in r.get("changes", [])]
    section = ""
    if changes:
        claims = load_claims()
        section = (
            "\n## Parameter changes\n\nEach change as it took effect, |e1| before it (from"
            f" {claims.metrics_start:g} s or the previous change) and after it (to the next"
            " change or the end), and the time from the change until |e1| stays within"
            f" {claims.position_error_bound:g} rad (0: it never left; never: not back).\n\n"
            f"{changes_table(changes, with_label=True)}\n"
        )
    md.write_text(
        "# Metrics\n\nDefinitions as in `servo-sil simulate --json` (steady state: t >= "
        f"{load_claims().metrics_start:g} s).\n\n{table}\n{missing_section(runs)}{section}"
        f"\nRuns:\n\n{sources}\n",
        encoding="utf-8",
    )
    js = out / "metrics.json"
    js.write_text(json.dumps(records, indent=2) + "\n", encoding="utf-8")
    return table, [md, js]
