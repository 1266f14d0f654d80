"""``servo-sil tune``: the parameter file, report, JSON and plot; bad options refused clearly."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from servo_sil.cli import main
from servo_sil.graph.params_file import read_params_file
from servo_sim.parameters import config_dir


def test_tune_writes_a_params_file_report_json_and_plot(tmp_path: Path, capsys) -> None:
    out = tmp_path / "tune"
    status = main(
        [
            "tune",
            "--controller",
            "dsmc",
            "--quick",
            "--samples",
            "8",
            "--check-samples",
            "6",
            "--check-seed",
            "11",
            "--duration",
            "0.7",
            "--max-torque-variation",
            "5000",
            "--box",
            "surface_slope=20:200",
            "--gain",
            "surface_slope",
            "--gain",
            "switching_gain",
            "--out",
            str(out),
        ]
    )
    assert status == 0
    captured = capsys.readouterr()
    assert "generation 1/3" in captured.err
    data = json.loads((out / "tune.json").read_text())
    assert read_params_file(out / "dsmc_tuned.yaml") == {"dsmc": data["after"]}
    assert data["constraints"]["torque_variation_max"] == 5000.0
    assert data["settings"]["check_seed"] == 11.0
    assert data["search_box"]["surface_slope"] == {
        "low": 20.0,
        "high": 200.0,
        "unit": "1/s",
        "scale": "log",
    }
    assert list(data["after"]) == ["surface_slope", "switching_gain"]
    for label in ("before", "after"):
        assert data["figures"][label]["tuning"]["plants"] == 8
        assert data["figures"][label]["fresh"]["plants"] == 6
    report = (out / "tune.md").read_text()
    for words in ("Objective", "Constraints", "search box", "before, fresh draw", "after, fresh"):
        assert words in report
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in report.splitlines()]
    units = {row[0]: row[1] for row in rows if row[0] in data["after"]}
    assert units == {"surface_slope": "1/s", "switching_gain": "rad/s^2"}  # the law's specs'
    assert "| surface_slope" in captured.out
    assert "Constraints: met on every plant" in report or "**not met**" in report
    assert (out / "tune.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--samples", "0"], "--samples"),
        (["--duration", "0"], "--duration"),
        (["--objective", "mean"], "--objective"),
        (["--population", "1"], "population"),
        (["--gain", "nominal_inertia"], "not in the search box"),
        (["--box", "surface_slope=9"], "NAME=LOW:HIGH"),
        (["--box", "surface_slope=50:5"], "must be below"),
        (["--box", "inertia=1:2"], "not a parameter of dsmc"),
        (["--spread", "5"], "spread"),
        (["--out", "CONFIG"], "never go into config"),
    ],
)
def test_tune_refuses_bad_options_without_traceback(
    options: list[str], message: str, capsys, tmp_path: Path
) -> None:
    options = [str(config_dir()) if o == "CONFIG" else o for o in options]
    out = [] if "--out" in options else ["--out", str(tmp_path / "tune")]
    try:
        status = main(
            ["tune", "--controller", "dsmc", "--quick", "--duration", "0.1", *out, *options]
        )
    except SystemExit as exit_:  # argparse refuses it
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "tune").exists()
