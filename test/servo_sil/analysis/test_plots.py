"""``servo-sil plot``: the paper's figures and the metrics table (servo_sil.analysis.plots)."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from servo_sil import interfaces
from servo_sil.analysis.plot_data import (
    envelope,
    gain_torque,
    group_by_case,
    moving_average,
    plot_runs_of,
)
from servo_sil.analysis.plots import FIGURES
from servo_sil.analysis.report import metrics_records
from servo_sil.analysis.runs import load_run
from servo_sil.cli import main
from servo_sim.metrics import METRIC_UNITS, compute_metrics, run_metrics
from servo_sim.parameters import load_parameters
from servo_sim.simulation import RunLog, write_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import plot_fixtures

#: 0.6 s at 1 kHz: short, but with a steady-state window (t >= 0.5 s) for the metrics.
DURATION = 0.6
FIGURE_NAMES = [spec.name for spec in FIGURES] + ["overview"]


@pytest.fixture(scope="module")
def logs() -> dict[str, RunLog]:
    return {
        f"{c}_{case}": plot_fixtures.offline_run(c, case, duration=DURATION)
        for c in ("smc", "asmc")
        for case in ("nominal", "perturbed")
    }


@pytest.fixture(scope="module")
def sources(logs: dict[str, RunLog], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The SMC runs as CSV files, the ASMC runs as bags."""
    folder = tmp_path_factory.mktemp("runs")
    paths = {}
    for key, log in logs.items():
        controller, case = key.split("_")
        if controller == "smc":
            paths[key] = folder / f"{key}.csv"
            write_csv(log, str(paths[key]))
        else:
            paths[key] = plot_fixtures.write_run_bag(folder / key, log, controller, case)
    return paths


def assert_real_image(path: Path) -> None:
    """A PNG of reasonable size with the runs' coloured curves on it (not blank axes)."""
    assert 15_000 < path.stat().st_size < 400_000, f"{path.name}: {path.stat().st_size} bytes"
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500
    rgb = image[..., :3]
    assert float(rgb.std()) > 0.05, f"{path.name} looks blank"
    # Axes, text and the reference are grey or black; the runs are drawn in colour. An empty
    # figure with the same labels has no coloured pixel at all.
    coloured = float(np.mean(rgb.max(axis=2) - rgb.min(axis=2) > 0.3))
    assert coloured > 0.002, f"{path.name}: no curves drawn ({coloured:.4f} coloured)"


@pytest.fixture(scope="module")
def plotted(sources: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """One plot command over SMC + ASMC nominal and ASMC perturbed: output folder and stdout."""
    out = tmp_path_factory.mktemp("plots") / "out"
    runs = [str(sources[k]) for k in ("smc_nominal", "asmc_nominal", "asmc_perturbed")]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(["plot", *runs, "--out", str(out), "--title", "test"])
    assert status == 0
    return out, printed.getvalue()


def test_every_figure_of_each_case_is_written(plotted: tuple[Path, str]) -> None:
    out, _ = plotted
    expected = {f"{case}_{name}.png" for case in ("nominal", "perturbed") for name in FIGURE_NAMES}
    assert {p.name for p in out.iterdir()} == expected | {"metrics.md", "metrics.json"}
    for name in sorted(expected):
        assert_real_image(out / name)


def test_metrics_are_those_of_simulate_json(
    plotted: tuple[Path, str], logs: dict[str, RunLog]
) -> None:
    out, printed = plotted
    records = json.loads((out / "metrics.json").read_text())
    keys = ("smc_nominal", "asmc_nominal", "asmc_perturbed")
    assert [r["label"] for r in records] == ["SMC nominal", "ASMC nominal", "ASMC perturbed"]
    for record, key in zip(records, keys, strict=True):
        expected_metrics = run_metrics(logs[key])
        assert {k: record[k] for k in expected_metrics} == pytest.approx(expected_metrics)
        assert (record["controller"], record["case"]) == tuple(key.split("_"))
        assert record["incomplete_samples"] == 0
    table = (out / "metrics.md").read_text()
    for key in METRIC_UNITS:
        assert f"| {key} " in table
        assert f"| {key} " in printed
    assert "SMC nominal" in printed and "ASMC perturbed" in printed


def test_each_gain_carries_its_unit(plotted: tuple[Path, str]) -> None:
    """SMC (rad/s^2) and ASMC (N m) side by side: the unit is in every cell of the gain row."""
    out, _ = plotted
    records = json.loads((out / "metrics.json").read_text())
    assert [r["final_gain_unit"] for r in records] == ["rad/s^2", "N m", "N m"]
    [row] = [line for line in (out / "metrics.md").read_text().splitlines() if "final_gain" in line]
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[1] == "in each cell"
    for cell, record in zip(cells[2:], records, strict=True):
        value, unit = cell.split(" ", 1)
        assert unit == record["final_gain_unit"]
        np.testing.assert_allclose(float(value), record["final_gain"], rtol=1e-3)


def test_one_unit_goes_in_the_unit_column(sources: dict[str, Path]) -> None:
    from servo_sil.analysis.report import metrics_markdown

    runs = [load_run(sources[k]) for k in ("asmc_nominal", "asmc_perturbed")]
    [row] = [r for r in metrics_markdown(metrics_records(runs)).splitlines() if "final_gain" in r]
    assert [cell.strip() for cell in row.strip("|").split("|")][:2] == ["final_gain", "N m"]


def test_phase_plot_has_one_panel_per_run_on_shared_scales(sources: dict[str, Path]) -> None:
    """The laws' trajectories overlap in the phase plane: each gets a panel, all panels the
    same limits, each with the sliding line and band, none with another law's curve."""
    from matplotlib.figure import Figure

    from servo_sil.analysis.plot_data import context_of
    from servo_sil.analysis.plots import draw_phase

    runs = [load_run(sources[k]) for k in ("smc_nominal", "asmc_nominal")]
    ctx = context_of(runs)
    ax = Figure().subplots()
    draw_phase(ax, ctx)
    panels = [child for child in ax.child_axes if child.get_title()]
    assert [p.get_title() for p in panels] == ["SMC", "ASMC"]
    assert len({p.get_xlim() for p in panels}) == 1 and len({p.get_ylim() for p in panels}) == 1
    for panel, pr in zip(panels, ctx.runs, strict=True):
        colours = {line.get_color() for line in panel.get_lines()}
        assert pr.color in colours
        assert not colours & {other.color for other in ctx.runs if other is not pr}
        assert panel.collections, "the band |s| <= eps is drawn"


def test_missing_run_is_reported(tmp_path: Path, capsys) -> None:
    assert main(["plot", str(tmp_path / "absent"), "--out", str(tmp_path / "plots")]) == 2
    error = capsys.readouterr().err
    assert "no such bag folder or CSV file" in error and "simulate --csv" in error
    assert not (tmp_path / "plots").exists()


def test_more_labels_than_runs_is_an_error(sources: dict[str, Path], tmp_path: Path) -> None:
    argv = ["plot", str(sources["smc_nominal"]), "--label", "a", "--label", "b"]
    assert main([*argv, "--out", str(tmp_path)]) == 2


def test_grouping_and_styles(sources: dict[str, Path]) -> None:
    runs = [load_run(sources[k]) for k in ("smc_nominal", "asmc_perturbed", "asmc_nominal")]
    groups = group_by_case(runs)
    assert list(groups) == ["nominal", "perturbed"]
    assert [r.label for r in groups["nominal"]] == ["SMC nominal", "ASMC nominal"]
    styled = plot_runs_of(groups["nominal"])
    assert [s.name for s in styled] == ["SMC", "ASMC"]
    assert styled[0].color != styled[1].color
    assert styled[0].width > styled[1].width  # the run underneath stays visible


def test_same_controller_twice_is_told_apart(sources: dict[str, Path]) -> None:
    runs = [load_run(sources["asmc_nominal"]), load_run(sources["asmc_nominal"], label="again")]
    assert [s.name for s in plot_runs_of(runs)] == ["ASMC (asmc_nominal)", "again"]


def test_smc_gain_is_drawn_as_a_torque(sources: dict[str, Path]) -> None:
    smc = load_run(sources["smc_nominal"])
    asmc = load_run(sources["asmc_nominal"])
    inertia = load_parameters("plant_nominal")["inertia"]
    np.testing.assert_allclose(gain_torque(smc), inertia * smc.log["K"])
    np.testing.assert_allclose(gain_torque(asmc), asmc.log["K"])


def test_metrics_of_an_incomplete_run_skip_the_gaps(
    logs: dict[str, RunLog], tmp_path: Path
) -> None:
    log = logs["asmc_nominal"]
    drop = {
        interfaces.GraphNames().joint_states: [3, 550],
        interfaces.GraphNames().internals("asmc"): [4],
    }
    run = load_run(plot_fixtures.write_run_bag(tmp_path / "gaps", log, drop=drop))
    (record,) = metrics_records([run])
    assert record["incomplete_samples"] == 3
    assert record["samples"] == len(log) - 3
    keep = np.ones(len(log), dtype=bool)
    keep[[3, 4, 550]] = False
    expected = compute_metrics(
        log["t"][keep], log["e1"][keep], log["s"][keep], log["u"][keep], log["K"][keep], 1e-3
    )
    assert {k: record[k] for k in expected} == pytest.approx(expected)
    assert "NaN" not in json.dumps(record)


def test_envelope_keeps_every_extreme() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(200_000) * 1e-5
    y = np.sin(2 * np.pi * t) + rng.normal(0, 0.1, t.size)
    y[123_457] = 5.0
    y[50_001] = np.nan
    td, yd = envelope(t, y, max_points=4000)
    assert len(td) <= 4000
    assert np.all(np.diff(td) >= 0)
    assert np.nanmax(yd) == 5.0 and np.nanmin(yd) == np.nanmin(y)
    # Each bin's extremes are kept: the envelope's max over any bin equals the trace's.
    size = int(np.ceil(len(t) / 2000))
    for b in (0, 777, 1999):
        chunk = y[b * size : (b + 1) * size]
        inside = (td >= t[b * size]) & (td <= t[min((b + 1) * size, len(t)) - 1])
        assert np.nanmax(yd[inside]) == np.nanmax(chunk)
        assert np.nanmin(yd[inside]) == np.nanmin(chunk)
    short_t, short_y = envelope(t[:100], y[:100])
    assert np.array_equal(short_t, t[:100]) and np.array_equal(short_y, y[:100])


def test_moving_average() -> None:
    y = np.array([0.0, 10.0] * 50)
    mean = moving_average(y, 10)
    np.testing.assert_allclose(mean[10:-10], 5.0)
    np.testing.assert_array_equal(moving_average(y, 1), y)


def test_parameter_changes_are_marked_and_reported(tmp_path: Path) -> None:
    """A scheduled load step: its mark on every panel, the recovery figure, metrics split."""
    from servo_control.registry import make_controller
    from servo_sil.analysis.plot_data import change_marks, context_of
    from servo_sil.analysis.plots import plot_runs
    from servo_sil.analysis.report import write_metrics
    from servo_sil.analysis.runs import loaded_from_log
    from servo_sim.parameters import load_plant, load_simulation
    from servo_sim.schedule import Schedule, schedule_from_specs
    from servo_sim.simulation import simulate

    settings = load_simulation({"duration": DURATION})
    schedule = schedule_from_specs(
        [("0.3", "servo_simulator:load_torque=4.0"), ("0.4", "dsmc_controller:switching_gain=250")]
    )
    runs = []
    for name in ("asmc", "dsmc"):
        own = schedule if name == "dsmc" else Schedule(schedule.changes[:1])  # no DSMC to tune
        law = make_controller(name, settings.control_period)
        log = simulate(law, load_plant("nominal"), settings, schedule=own)
        runs.append(loaded_from_log(log, name, "nominal", tmp_path / f"{name}.csv"))
    marks = change_marks(context_of(runs))
    assert [(t, text) for t, text, _ in marks] == [
        (0.3, "load_torque 2 -> 4"),
        (0.4, "DSMC: switching_gain 300 -> 250"),
    ]
    assert marks[0][2] == "black"  # shared by both runs
    written = plot_runs(runs, tmp_path / "out")
    assert tmp_path / "out" / "nominal_changes.png" in written
    assert_real_image(tmp_path / "out" / "nominal_changes.png")
    write_metrics(runs, tmp_path / "out")
    text = (tmp_path / "out" / "metrics.md").read_text()
    assert "## Parameter changes" in text
    assert "servo_simulator:load_torque 2.0 -> 4.0" in text
    records = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert [c["step"] for c in records[1]["changes"]] == [300, 400]
    assert records[1]["changes"][0]["max_abs_position_error_after"] is not None
