"""``servo-sil simulate``: the --json keys, the --csv columns and the --paper files (in-process)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from servo_sil.cli import main
from servo_sim.simulation import read_csv

JSON_KEYS = {
    "max_abs_position_error",
    "max_abs_sliding",
    "fraction_within_band",
    "time_to_band",
    "rms_torque",
    "mean_abs_torque",
    "max_abs_torque",
    "torque_variation",
    "final_gain",
}


@pytest.mark.parametrize("controller", ["smc", "asmc"])
def test_json_has_the_contract_keys(controller: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--controller", controller, "--duration", "0.02", "--json"])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document) >= JSON_KEYS
    assert (document["controller"], document["case"]) == (controller, "nominal")
    assert document["samples"] == 20
    assert document["final_gain_unit"] == {"smc": "rad/s^2", "asmc": "N m"}[controller]


def test_the_gain_unit_is_that_of_the_law_active_at_the_end(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["simulate", "--controller", "smc", "--duration", "0.02", "--switch-at", "0.01"]
    assert main([*argv, "--to", "asmc"]) == 0
    [row] = [line for line in capsys.readouterr().out.splitlines() if "| final_gain" in line]
    assert [cell.strip() for cell in row.strip("|").split("|")][2] == "N m"


def test_csv_has_the_contract_columns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.csv"
    args = ["simulate", "--case", "perturbed", "--duration", "0.01", "--control-period", "1e-4"]
    assert main([*args, "--csv", str(path)]) == 0
    assert path.read_text().splitlines()[0] == "t,x,v,x_ref,v_ref,a_ref,e1,e2,s,u,K"
    log = read_csv(str(path))
    assert len(log) == 100
    np.testing.assert_allclose(np.diff(log["t"]), 1e-4, rtol=1e-9)
    assert "samples written to" in capsys.readouterr().out


def test_bad_substep_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--duration", "0.01", "--control-period", "1e-3", "--substep", "3e-4"])
    assert code == 2
    assert "must be an integer" in capsys.readouterr().err


def test_paper_mode_writes_its_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "paper"
    assert main(["simulate", "--paper", "--duration", "0.005", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("# Paper claims")
    assert "100.0 %" in captured.err  # progress goes to stderr
    assert (out / "paper_table.md").read_text() == captured.out
    document = json.loads((out / "paper_metrics.json").read_text())
    assert all((out / run["csv"]).is_file() for run in document["runs"])
    # The paper's figures per rate, every controller on the same axes, one set per case.
    for rate in {run["rate"] for run in document["runs"]}:
        for case in ("nominal", "perturbed"):
            figure = out / "figures" / rate / f"{case}_overview.png"
            assert figure.is_file() and figure.stat().st_size > 10_000
