"""A recorded run runs again exactly: ``servo-sil run --spec FILE`` and ``--from-bag BAG`` record
the same bag, message for message (data and log times), in lockstep."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import pytest

from servo_sil.bag.reader import BagReader, read_settings
from servo_sil.cli import main
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun, read_spec_file, resolve, spec_from_json
from servo_sim.schedule import ParameterChange, Schedule


def recorded(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Topic -> (log time, CDR bytes) of every message, in the order recorded."""
    found: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with BagReader(bag) as reader:
        for message in reader.messages():
            found[message.topic].append((message.log_time_ns, message.data))
    return dict(found)


def mcap_settings(bag: Path) -> dict:
    """The settings of the bag's MCAP metadata record (what survives without metadata.yaml)."""
    from mcap.reader import make_reader

    from servo_sil.bag.writer import SETTINGS_RECORD

    (path,) = bag.glob("*.mcap")
    with path.open("rb") as stream:
        records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    return json.loads(records[SETTINGS_RECORD]["settings"])


def first_run(tmp_path: Path) -> GraphRun:
    """A run whose spec has every kind of value: --set, a scheduled change, a switch, standby."""
    return GraphRun(
        controller="asmc",
        standby=("smc",),
        duration=0.3,
        overrides={"inertia": 0.25, "gain_rate": 5000.0, "clock_divider": 5},
        schedule=Schedule((ParameterChange(0.1, "servo_simulator", "load_torque", 4.0),)),
        switch_at=0.2,
        switch_to="smc",
        name="first",
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
    )


def test_the_spec_round_trips_through_json(tmp_path: Path) -> None:
    spec = resolve(first_run(tmp_path))
    data = json.loads(json.dumps(spec.to_json()))
    again = spec_from_json(data, name="first", runs_root=spec.runs_root, bags_root=spec.bags_root)
    assert again == spec
    assert again.to_json() == spec.to_json()


def test_a_malformed_spec_is_refused_in_one_line(tmp_path: Path) -> None:
    from servo_sil.errors import SilError
    from servo_sim.parameters import ParameterError

    data = resolve(first_run(tmp_path)).to_json()
    data["loop"]["plant"]["inertia"] = -1.0
    with pytest.raises(ParameterError, match=r"inertia must be > 0 kg m\^2, got -1"):
        spec_from_json(data, runs_root=tmp_path, bags_root=tmp_path)
    with pytest.raises(SilError, match="not a run spec of format 1"):
        spec_from_json({"format": 0}, runs_root=tmp_path, bags_root=tmp_path)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SilError, match="not JSON"):
        read_spec_file(tmp_path / "bad.json")


@pytest.mark.parametrize("option", ["--controller", "--set"])
def test_a_rerun_takes_no_option_that_changes_the_run(option: str, tmp_path: Path, capsys) -> None:
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(resolve(first_run(tmp_path)).to_json()))
    value = "dsmc" if option == "--controller" else "inertia=0.3"
    assert main(["run", "--spec", str(spec), option, value]) == 2
    assert (
        f"{option}: a rerun takes every setting from the recorded spec" in capsys.readouterr().err
    )


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_a_rerun_records_the_same_bag_bit_for_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    monkeypatch.setenv("SERVO_SIL_BAGS_ROOT", str(tmp_path / "bags"))
    outcome = launch(first_run(tmp_path), say=print)
    assert outcome.status == 0, outcome.failures
    assert outcome.bag is not None
    settings = read_settings(outcome.bag)
    assert settings is not None
    assert settings["spec"] == read_spec_file(outcome.run_dir / "spec.json")
    assert settings["versions"]["python"] and settings["versions"]["numpy"]
    assert mcap_settings(outcome.bag)["spec"] == settings["spec"]  # the MCAP record holds it too
    spec_file = outcome.run_dir / "spec.json"
    assert main(["run", "--spec", str(spec_file), "--name", "again"]) == 0
    assert main(["run", "--from-bag", str(outcome.bag), "--name", "from_bag"]) == 0
    first = recorded(outcome.bag)
    assert set(first) >= {"/joint_states", "/servo/smc/effort_command", "/servo/parameter_changes"}
    for name in ("again", "from_bag"):
        again = recorded(tmp_path / "bags" / name)
        assert again.keys() == first.keys()
        for topic, messages in first.items():
            assert again[topic] == messages, f"{name}: {topic} differs"
