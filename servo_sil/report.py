"""Metrics of loaded runs as JSON records and a Markdown table (``metrics.md``/``.json``)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from servo_sil.progress import markdown_table
from servo_sil.runs import LoadedRun
from servo_sim.metrics import METRIC_UNITS, compute_metrics, load_claims


def run_metrics_of(run: LoadedRun) -> dict[str, Any]:
    """``compute_metrics`` of a loaded run over its complete samples, with its own eps."""
    mask = run.complete_mask()
    log = run.log
    eps = run.setting("band_width")
    band = float(eps) if isinstance(eps, (int, float)) and eps > 0 else None
    return compute_metrics(
        log["t"][mask], log["e1"][mask], log["s"][mask], log["u"][mask], log["K"][mask],
        log.control_period, band,
    )  # fmt: skip


def metrics_records(runs: Sequence[LoadedRun]) -> list[dict[str, Any]]:
    """One JSON-ready record per run: who it is, then the keys of ``simulate --json``."""
    records = []
    for run in runs:
        metrics = run_metrics_of(run)
        records.append(
            {
                "label": run.label,
                "source": str(run.source),
                "controller": run.controller,
                "case": run.case,
                "control_period": run.log.control_period,
                "incomplete_samples": run.incomplete_samples,
                **{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                   for k, v in metrics.items()},
            }
        )  # fmt: skip
    return records


def metrics_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Metrics as rows, runs as columns, with units."""
    if not records:
        return ""
    keys = [k for k in records[0] if k in METRIC_UNITS]
    header = ["metric", "unit", *[str(r["label"]) for r in records]]
    rows = [[key, METRIC_UNITS[key], *[r.get(key) for r in records]] for key in keys]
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
    md.write_text(
        "# Metrics\n\nDefinitions as in `servo-sil simulate --json` (steady state: t >= "
        f"{load_claims().metrics_start:g} s).\n\n{table}\n\nRuns:\n\n{sources}\n",
        encoding="utf-8",
    )
    js = out / "metrics.json"
    js.write_text(json.dumps(records, indent=2) + "\n", encoding="utf-8")
    return table, [md, js]
