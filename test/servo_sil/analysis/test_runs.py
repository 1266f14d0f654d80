"""Loading runs from bags and CSV files back into RunLogs (servo_sil.analysis.runs)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from rosbags.rosbag2 import StoragePlugin, Writer

from servo_sil import interfaces
from servo_sil.analysis.runs import load_run, parse_custom_data
from servo_sil.bag.reader import BagReader
from servo_sil.bag.writer import BagWriter
from servo_sil.errors import SilError
from servo_sim.simulation import RUN_COLUMNS, RunLog, write_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import plot_fixtures

SAMPLES = 120


@pytest.fixture(scope="module")
def asmc_log() -> RunLog:
    return plot_fixtures.offline_run("asmc", "nominal", duration=SAMPLES * 1e-3)


@pytest.fixture(scope="module")
def smc_log() -> RunLog:
    return plot_fixtures.offline_run("smc", "perturbed", duration=SAMPLES * 1e-3)


def assert_same_log(loaded: RunLog, expected: RunLog, columns=RUN_COLUMNS) -> None:
    assert len(loaded) == len(expected)
    assert loaded.control_period == pytest.approx(expected.control_period, rel=1e-12)
    for name in columns:
        assert_allclose(loaded[name], expected[name], rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("per_sample_streams", [False, True], ids=["chunks", "older-bags"])
def test_bag_round_trip_equals_the_run(
    tmp_path: Path, asmc_log: RunLog, per_sample_streams: bool
) -> None:
    bag = plot_fixtures.write_run_bag(
        tmp_path / "run", asmc_log, "asmc", "nominal", per_sample_streams=per_sample_streams
    )
    run = load_run(bag)
    assert_same_log(run.log, asmc_log)
    assert run.kind == "bag"
    assert (run.label, run.controller, run.controllers, run.case) == (
        "ASMC nominal",
        "asmc",
        ("asmc",),
        "nominal",
    )
    assert run.incomplete_samples == 0
    assert not any(run.missing.values())
    assert run.metadata["clock_mode"] == "lockstep"


@pytest.mark.parametrize("store_settings", [True, False], ids=["settings", "topics-only"])
def test_a_bag_recorded_under_a_namespace_loads_as_the_same_run(
    tmp_path: Path, asmc_log: RunLog, store_settings: bool
) -> None:
    bag = plot_fixtures.write_run_bag(
        tmp_path / "run", asmc_log, "asmc", "nominal", namespace="/lab/robot1",
        settings={"namespace": "/lab/robot1"}, store_settings=store_settings,
    )  # fmt: skip
    run = load_run(bag)
    assert_same_log(run.log, asmc_log)
    assert run.controller == "asmc" and run.incomplete_samples == 0
    assert set(run.missing) >= {"/lab/robot1/joint_states", "/lab/robot1/servo/reference"}


def test_a_bag_of_two_namespaced_graphs_names_them(tmp_path: Path, asmc_log: RunLog) -> None:
    bag = plot_fixtures.write_run_bag(tmp_path / "run", asmc_log, store_settings=False)
    other = plot_fixtures.write_run_bag(
        tmp_path / "other", asmc_log, store_settings=False, namespace="/robot2"
    )
    merged = tmp_path / "merged"
    with BagWriter(merged) as out:
        for source in (bag, other):
            with BagReader(source) as reader:
                ids = {t: out.add_topic(t, info.msgtype) for t, info in reader.topics.items()}
                for message in reader.messages(list(reader.topics)):
                    out.write(ids[message.topic], message.log_time_ns, message.data)
    with pytest.raises(SilError, match="several namespaces: /, /robot2"):
        load_run(merged)


def test_reference_published_ahead_does_not_extend_the_run(
    tmp_path: Path, asmc_log: RunLog
) -> None:
    bag = plot_fixtures.write_run_bag(tmp_path / "run", asmc_log, reference_lead=5)
    assert len(load_run(bag).log) == len(asmc_log)


def test_controller_and_case_without_settings(tmp_path: Path, smc_log: RunLog) -> None:
    bag = plot_fixtures.write_run_bag(
        tmp_path / "smc_perturbed_1", smc_log, "smc", "perturbed", store_settings=False
    )
    run = load_run(bag)
    assert run.controller == "smc"
    assert run.case == "perturbed"  # from the folder name
    assert_same_log(run.log, smc_log)


def test_missing_messages_are_nan_and_counted(tmp_path: Path, asmc_log: RunLog) -> None:
    drop = {
        interfaces.GraphNames().joint_states: [5, 6],
        interfaces.GraphNames().applied_effort: [20, 30],
        interfaces.GraphNames().internals("asmc"): [40],
        interfaces.GraphNames().reference: [50],
    }
    # u[30] has no applied_effort and no state at 31 to recover it from.
    drop[interfaces.GraphNames().joint_states].append(31)
    run = load_run(plot_fixtures.write_run_bag(tmp_path / "run", asmc_log, drop=drop))
    log = run.log
    assert len(log) == len(asmc_log)
    assert np.isnan(log["x"][[5, 6, 31]]).all() and np.isnan(log["e1"][[5, 6]]).all()
    assert np.isnan(log["x_ref"][50]) and np.isnan(log["e2"][50])
    assert np.isnan(log["s"][40]) and np.isnan(log["K"][40])
    # The state's effort at 21 is the torque applied over [20, 21): it fills the gap.
    assert log["u"][20] == asmc_log["u"][20]
    assert np.isnan(log["u"][30])
    assert run.missing == {
        interfaces.GraphNames().joint_states: 3,
        interfaces.GraphNames().reference: 1,
        interfaces.GraphNames().applied_effort: 1,
        "controller internals": 1,
    }
    assert run.metadata["applied_effort_from_joint_states"] == 1
    assert run.incomplete_samples == 6  # 5, 6, 30, 31, 40, 50
    assert any("3 of 120 samples have no /joint_states" in note for note in run.notes())
    complete = run.complete_mask()
    assert_allclose(log["s"][complete], asmc_log["s"][complete], rtol=0, atol=1e-12)
    # Where the samples are missing: each run of missing samples with its first and last time.
    t = asmc_log["t"]
    gaps = run.gaps[interfaces.GraphNames().joint_states]
    assert [(g.samples, g.start, g.end) for g in gaps] == [(2, t[5], t[6]), (1, t[31], t[31])]
    assert [g.samples for g in run.gaps["controller internals"]] == [1]
    note = next(n for n in run.notes() if "/joint_states" in n)
    assert note.endswith(f"2 gaps, at {t[5]:.3f}-{t[6]:.3f} s (2), {t[31]:.3f} s (1)")
    # metrics.md and metrics.json say it too; plot --strict refuses the run.
    from servo_sil.analysis.report import write_metrics
    from servo_sil.cli import main

    write_metrics([run], tmp_path / "plots")
    md = (tmp_path / "plots" / "metrics.md").read_text()
    assert "## Missing samples" in md and re.search(r"\| /joint_states +\| 3 +\| 2 gaps, at", md)
    record = json.loads((tmp_path / "plots" / "metrics.json").read_text())[0]["missing"]
    assert record[interfaces.GraphNames().joint_states]["gaps"] == [
        [t[5], t[6], 2],
        [t[31], t[31], 1],
    ]
    assert main(["plot", str(run.source), "--strict", "--out", str(tmp_path / "strict")]) == 2
    assert not (tmp_path / "strict").exists()


def test_a_complete_run_has_no_gaps_and_passes_strict(tmp_path: Path, asmc_log: RunLog) -> None:
    from servo_sil.analysis.report import write_metrics

    run = load_run(plot_fixtures.write_run_bag(tmp_path / "run", asmc_log))
    # (the fixture's bag has no spec, as bags recorded before runs kept one: its only note)
    assert run.gaps == {} and not run.damaged
    assert [note for note in run.notes() if "spec" not in note] == []
    write_metrics([run], tmp_path / "plots")
    assert "Missing samples" not in (tmp_path / "plots" / "metrics.md").read_text()


def test_runtime_swap_takes_internals_of_the_applied_controller(
    tmp_path: Path, asmc_log: RunLog
) -> None:
    applied = ["smc"] * 40 + ["watchdog"] * 5 + ["asmc"] * 50 + ["none"] * 3 + ["smc"] * 22
    assert len(applied) == SAMPLES
    bag = plot_fixtures.write_run_bag(tmp_path / "swap", asmc_log, "smc", applied_by=applied)
    run = load_run(bag)
    # The decoy internals (+1000) of the controller not applied must not leak in.
    assert_same_log(run.log, asmc_log)
    assert run.controllers == ("smc", "asmc")
    assert run.label == "SMC+ASMC nominal"
    expected = ["smc"] * 45 + ["asmc"] * 53 + ["smc"] * 22
    assert list(run.active) == expected
    assert run.metadata["watchdog_samples"] == 8


def test_csv_round_trip_equals_the_run(tmp_path: Path, smc_log: RunLog) -> None:
    path = tmp_path / "smc_perturbed.csv"
    write_csv(smc_log, str(path))
    run = load_run(path)
    assert_same_log(run.log, smc_log, RUN_COLUMNS[:11])
    assert np.isnan(run.log["eta"]).all()  # not in the CSV contract
    assert (run.kind, run.controller, run.case, run.label) == (
        "csv",
        "smc",
        "perturbed",
        "SMC perturbed",
    )
    assert load_run(path, label="mine").label == "mine"


def test_missing_path_says_what_to_do(tmp_path: Path) -> None:
    with pytest.raises(SilError, match="no such bag folder or CSV file") as caught:
        load_run(tmp_path / "nothing")
    assert "simulate --csv" in str(caught.value)


def test_cut_off_bag_asks_for_repair(tmp_path: Path) -> None:
    folder = tmp_path / "cut"
    folder.mkdir()
    (folder / "cut_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(SilError, match="bag repair"):
        load_run(folder)
    with pytest.raises(SilError, match="bag repair"):
        load_run(folder / "cut_0.mcap")


def test_folder_that_is_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(SilError, match="not a rosbag2 bag"):
        load_run(tmp_path)


def test_csv_that_is_not_a_run(tmp_path: Path) -> None:
    path = tmp_path / "other.csv"
    path.write_text("a,b\n1,2\n3,4\n")
    with pytest.raises(SilError, match="not a run CSV"):
        load_run(path)


def test_bag_of_another_graph(tmp_path: Path) -> None:
    ts = plot_fixtures.TYPESTORE
    with Writer(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(
            interfaces.CLOCK_TOPIC, interfaces.CLOCK_TYPE, typestore=ts
        )
        clock = ts.types[interfaces.CLOCK_TYPE](clock=plot_fixtures._stamp(0))
        writer.write(connection, 0, ts.serialize_cdr(clock, interfaces.CLOCK_TYPE))
    with pytest.raises(SilError, match="no /joint_states topic"):
        load_run(tmp_path / "other")


def test_custom_data_settings_are_decoded() -> None:
    settings = parse_custom_data(
        {"servo_sil_settings": '{"controller": "asmc", "control_period": 0.001}', "note": "x"}
    )
    assert settings == {"controller": "asmc", "control_period": 0.001, "note": "x"}


def test_setting_lookup_in_recorded_parameters(tmp_path: Path, asmc_log: RunLog) -> None:
    parameters = {"asmc": {"band_width": 0.05}, "overrides": {"surface_slope": 12.0}}
    bag = plot_fixtures.write_run_bag(
        tmp_path / "run", asmc_log, settings={"parameters": parameters}
    )
    run = load_run(bag)
    assert run.setting("band_width") == 0.05
    assert run.setting("surface_slope") == 12.0
    assert run.setting("no_such_parameter") is None
