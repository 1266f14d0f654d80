"""Paper mode: claim verdicts, the report, its files, and the claims that hold at the fine step."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from servo_control.registry import CONTROLLERS
from servo_sim.metrics import PaperClaims, load_claims
from servo_sim.paper import (
    ADAPTIVE,
    CLASSICAL,
    EFFORT_DEFINITIONS,
    PaperComparison,
    Rate,
    evaluate_claims,
    format_paper_table,
    paper_comparison,
    paper_rates,
    write_paper_outputs,
)
from servo_sim.parameters import CASES, load_simulation
from servo_sim.simulation import RUN_COLUMNS, read_csv

CLAIMS = PaperClaims(
    metrics_start=0.5,
    settling_time=0.5,
    position_error_bound=1e-3,
    band_entry_time=0.01,
    effort_reduction_nominal=0.35,
    effort_reduction_perturbed=0.32,
)
RATE = Rate("r", "test rate", 1e-3, 1e-3)


def fake_metrics(**values: float | None) -> dict:
    base = {
        "settling_time": 0.1,
        "max_abs_position_error": 1e-4,
        "time_to_band": 0.0,
        "rms_torque": 10.0,
        "mean_abs_torque": 10.0,
        "max_abs_torque": 10.0,
        "torque_variation": 100.0,
    }
    return {**base, **values}


def verdicts(checks, case: str, subject: str) -> dict[str, bool | None]:
    return {c.claim: c.reproduced["r"] for c in checks if c.case == case and c.subject == subject}


def test_rates_come_from_the_simulation_config() -> None:
    settings = load_simulation()
    fine, node = paper_rates(settings)
    assert (fine.control_period, fine.substep) == (settings.paper_step, settings.paper_step)
    assert (node.control_period, node.substep) == (settings.control_period, settings.substep)


def test_tracking_verdicts_follow_the_bounds() -> None:
    metrics = {
        ("r", "nominal", "smc"): fake_metrics(),
        ("r", "nominal", "asmc"): fake_metrics(
            settling_time=0.5, max_abs_position_error=2e-3, time_to_band=None
        ),
    }
    checks = evaluate_claims(metrics, [RATE], ["nominal"], ["smc", "asmc"], CLAIMS)
    assert set(verdicts(checks, "nominal", "smc").values()) == {True}
    asmc = verdicts(checks, "nominal", "asmc")
    assert list(asmc.values()) == [False, False, False]  # settling must be strictly below 0.5 s


def test_effort_and_chattering_compare_asmc_with_smc() -> None:
    metrics = {
        ("r", "perturbed", CLASSICAL): fake_metrics(),
        ("r", "perturbed", ADAPTIVE): fake_metrics(
            rms_torque=6.8, mean_abs_torque=6.7, max_abs_torque=7.0, torque_variation=100.0
        ),
    }
    checks = evaluate_claims(metrics, [RATE], ["perturbed"], [CLASSICAL, ADAPTIVE], CLAIMS)
    pair = verdicts(checks, "perturbed", f"{ADAPTIVE} vs {CLASSICAL}")
    # reductions 32 %, 33 % and 30 % against a 32 % claim; equal chattering is not attenuated
    assert pair == {
        "effort reduction, rms_torque": True,
        "effort reduction, mean_abs_torque": True,
        "effort reduction, max_abs_torque": False,
        "chattering attenuated (torque_variation)": False,
    }
    assert len(EFFORT_DEFINITIONS) == 3


def test_missing_runs_and_windows_give_no_verdict() -> None:
    metrics = {("r", "nominal", "smc"): fake_metrics(max_abs_position_error=None)}
    checks = evaluate_claims(metrics, [RATE], ["nominal"], ["smc", "asmc"], CLAIMS)
    assert verdicts(checks, "nominal", "smc")["max abs(e1) for t >= 0.5 s"] is None
    assert set(verdicts(checks, "nominal", "asmc").values()) == {None}
    assert {c.model["r"] for c in checks if c.reproduced["r"] is None} == {"-"}


def test_controllers_beyond_the_paper_get_tracking_claims_only() -> None:
    metrics = {("r", "nominal", name): fake_metrics() for name in ("smc", "other")}
    checks = evaluate_claims(metrics, [RATE], ["nominal"], ["smc", "other"], CLAIMS)
    assert {c.subject for c in checks} == {"smc", "other (not in paper)"}
    assert not any("effort" in c.claim for c in checks)


@pytest.fixture(scope="module")
def short() -> PaperComparison:
    labels: list[str] = []
    result = paper_comparison(duration=0.01, progress=lambda label: labels.append(label))
    assert len(labels) == len(result.runs)
    return result


def test_short_comparison_runs_every_controller_case_and_rate(short: PaperComparison) -> None:
    expected = {
        (rate.key, case, controller)
        for rate in paper_rates()
        for case in CASES
        for controller in CONTROLLERS
    }
    assert set(short.runs) == expected
    fine = short.run("fine", "nominal", ADAPTIVE)
    assert fine.log.control_period == load_simulation().paper_step
    assert len(fine.log) == round(0.01 / load_simulation().paper_step)
    assert fine.metrics["samples"] == len(fine.log)


def test_report_lists_every_claim_and_every_run(short: PaperComparison) -> None:
    text = format_paper_table(short)
    for check in short.claims:
        assert check.claim in text
    assert text.count("| fine ") + text.count("| node ") == len(short.runs)
    assert "not reproduced" in text  # 10 ms cannot settle or fill the t >= 0.5 s window


def test_outputs_are_written(short: PaperComparison, tmp_path: Path) -> None:
    written = write_paper_outputs(short, tmp_path / "out")
    names = {path.name for path in written}
    assert {"paper_table.md", "paper_metrics.json"} <= names
    assert len(names) == 2 + len(short.runs)
    document = json.loads((tmp_path / "out" / "paper_metrics.json").read_text())
    assert len(document["runs"]) == len(short.runs)
    assert len(document["claims"]) == len(short.claims)
    first = document["runs"][0]
    log = read_csv(str(tmp_path / "out" / first["csv"]))
    assert tuple(log.columns) == RUN_COLUMNS[:11]
    np.testing.assert_allclose(first["metrics"]["samples"], len(log))


def test_newly_registered_controllers_are_included(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(CONTROLLERS, "extra", dataclasses.replace(CONTROLLERS["smc"], name="extra"))
    node = paper_rates()[1]
    result = paper_comparison(rates=[node], cases=["nominal"], duration=0.005)
    assert ("node", "nominal", "extra") in result.runs
    assert any(c.subject == "extra (not in paper)" for c in result.claims)


@pytest.fixture(scope="module")
def fine_step() -> PaperComparison:
    """The paper's two laws on both cases at the paper's fine step, full duration (~10 s)."""
    return paper_comparison(rates=paper_rates()[:1], controllers=[CLASSICAL, ADAPTIVE])


HOLDING_AT_FINE_STEP = [
    ("settling time (abs(e1) <= bound from then on)", CLASSICAL),
    ("settling time (abs(e1) <= bound from then on)", ADAPTIVE),
    ("max abs(e1) for t >= 0.5 s", CLASSICAL),
    ("max abs(e1) for t >= 0.5 s", ADAPTIVE),
    ("abs(s) <= eps from then on (time_to_band)", CLASSICAL),
    *[(f"effort reduction, {name}", f"{ADAPTIVE} vs {CLASSICAL}") for name in EFFORT_DEFINITIONS],
    ("chattering attenuated (torque_variation)", f"{ADAPTIVE} vs {CLASSICAL}"),
]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize(("claim", "subject"), HOLDING_AT_FINE_STEP)
def test_claims_that_hold_at_the_fine_step(
    fine_step: PaperComparison, case: str, claim: str, subject: str
) -> None:
    assert load_claims() == fine_step.paper_claims
    (check,) = [
        c for c in fine_step.claims if (c.claim, c.case, c.subject) == (claim, case, subject)
    ]
    assert check.reproduced["fine"] is True, check
