"""Parameter changes in the SIL graph: scheduled (exact, equal to offline), live (through the
standard set_parameters service), refused ones, and bad ``--set-at`` specs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_control.registry import make_controllers
from servo_sil.analysis.runs import load_run
from servo_sil.graph.launch import launch
from servo_sil.graph.spec import GraphRun
from servo_sim.parameters import load_plant, load_simulation
from servo_sim.schedule import LIVE, SCHEDULED, Schedule, schedule_from_specs
from servo_sim.simulation import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from set_parameters import set_while_running

REPO = Path(__file__).resolve().parents[2]

SCHEDULE = [
    ("0.05", "servo_simulator:max_torque=150"),
    ("0.1", "servo_simulator:load_torque=4.0"),
    ("0.15", "asmc_controller:gain_rate=5000"),
    ("0.2", "servo_simulator:active_controller=dsmc"),
    ("0.25", "dsmc_controller:switching_gain=250"),
    ("0.25", "servo_simulator:inertia=0.25"),
    ("0.27", "smc_controller:gain_margin=2.0"),
    ("0.28", "servo_simulator:active_controller=smc"),
]


def trace(run_dir: Path) -> dict[str, np.ndarray]:
    with np.load(run_dir / "trace.npz") as data:
        return {name: data[name] for name in data.files}


def offline(controllers: list[str], schedule: Schedule, duration: float):
    settings = load_simulation({"duration": duration})
    laws = make_controllers(controllers, settings.control_period)
    return simulate(laws[0], load_plant("nominal"), settings, schedule=schedule, standby=laws[1:])


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_scheduled_changes_are_exact_deterministic_and_equal_offline(tmp_path: Path) -> None:
    schedule = schedule_from_specs(SCHEDULE)
    runs = []
    for name, record in (("first", True), ("second", False)):
        run = GraphRun(
            controller="asmc",
            duration=0.3,
            schedule=schedule,
            name=name,
            record=record,
            runs_root=tmp_path / "runs",
            bags_root=tmp_path / "bags",
        )
        outcome = launch(run, say=print)
        assert outcome.status == 0, outcome.failures
        runs.append(outcome)
    first, second = (trace(o.run_dir) for o in runs)
    for column in ("x", "v", "u"):
        np.testing.assert_array_equal(first[column], second[column])
    log = offline(["asmc", "dsmc", "smc"], schedule, 0.3)
    np.testing.assert_array_equal(first["x"], log["x"])
    np.testing.assert_array_equal(first["u"], log["u"])
    assert list(first["source"][:200]) == ["asmc"] * 200
    assert list(first["source"][200:280]) == ["dsmc"] * 80
    assert list(first["source"][280:]) == ["smc"] * 20
    expected = [(c.step, c.node, c.name, c.old, c.new) for c in log.changes]
    assert [c[0] for c in expected] == [50, 100, 150, 200, 250, 250, 270, 280]
    # Every change is in the bag, with the step it took effect (the controllers' too).
    loaded = load_run(runs[0].bag)
    assert sorted((c.step, c.node, c.name, c.old, c.new) for c in loaded.changes) == sorted(
        expected
    )
    assert {c.source for c in loaded.changes} == {SCHEDULED}
    assert [(c.step, c.node, c.name) for c in runs[0].changes] == [
        (c.step, c.node, c.name) for c in loaded.changes
    ]
    settings = json.loads((runs[0].run_dir / "settings.json").read_text())
    assert [(c["time"], c["node"], c["name"], c["step"]) for c in settings["schedule"]][1] == (
        0.1,
        "servo_simulator",
        "load_torque",
        100,
    )
    stats = runs[0].stats
    assert [c["name"] for c in stats["changes"]] == [
        "max_torque",
        "load_torque",
        "active_controller",
        "inertia",
        "active_controller",
    ]
    assert stats["switches"][0]["step"] == 200 and stats["changes_refused"] == []


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_live_changes_take_effect_at_their_step_and_bad_ones_are_refused(
    tmp_path: Path,
) -> None:
    """servo-sil param set while a lockstep run goes: each accepted change acts from the step
    it reports, so an offline run with those steps scheduled equals the graph bit for bit, and
    the refused values leave no trace."""
    run = GraphRun(
        controller="asmc",
        standby=("smc",),
        duration=3.0,
        name="live",
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
    )
    calls = [
        ["asmc_controller", "gain_rate", 5000.0],
        ["asmc_controller", "gain_rate", -5.0],
        ["asmc_controller", "initial_gain", 20.0],
        ["asmc_controller", "gain_rate", "fast"],
        ["smc_controller", "nominal_inertia", 0.3],
        ["servo_simulator", "inertia", 0.0],
        ["servo_simulator", "load_torque", 4.0],
    ]
    answers: list = []
    asking: list = []

    def drive(processes: dict) -> None:
        asking.append(set_while_running(processes, run.run_dir, calls, 20, answers))

    outcome = launch(run, say=print, on_started=drive)
    for thread in asking:
        thread.join(timeout=90)
    assert outcome.status == 0, outcome.failures
    assert [a[2] for a in answers] == [True, False, False, False, False, False, True], answers
    reasons = [a[3] for a in answers]
    assert "gain_rate must be > 0 N m/rad, got -5" in reasons[1]
    assert "read-only" in reasons[2].lower()
    assert "type" in reasons[3].lower()
    assert "nominal_inertia 0.3 must lie in [inertia_min, inertia_max]" in reasons[4]
    assert "inertia must be > 0 kg m^2, got 0" in reasons[5]
    changes = load_run(outcome.bag).changes
    assert [
        (c.node, c.name, c.old, c.new, c.source) for c in sorted(changes, key=lambda c: c.node)
    ] == [
        ("asmc_controller", "gain_rate", 9300.0, 5000.0, LIVE),
        ("servo_simulator", "load_torque", 2.0, 4.0, LIVE),
    ]
    assert [c["name"] for c in outcome.stats["changes"]] == ["load_torque"]
    # The same changes scheduled at the steps the nodes reported give the same run.
    schedule = schedule_from_specs([(repr(c.t), f"{c.node}:{c.name}={c.new}") for c in changes])
    log = offline(["asmc", "smc"], schedule, 3.0)
    assert [c.step for c in log.changes] == sorted(c.step for c in changes)
    graph = trace(outcome.run_dir)
    assert set(graph["source"]) == {"asmc"}
    np.testing.assert_array_equal(graph["x"], log["x"])
    np.testing.assert_array_equal(graph["u"], log["u"])


BAD_SPECS = [
    (["--set-at", "1.0", "servo_simulatr:load_torque=4"], "unknown node 'servo_simulatr'"),
    (["--set-at", "1.0", "servo_simulator:load_torq=4"], "has no parameter 'load_torq'"),
    (["--set-at", "1.0", "servo_simulator:load_torque=heavy"], "load_torque must be a number"),
    (["--set-at", "1.0", "servo_simulator:inertia=-1"], "inertia must be > 0 kg m^2, got -1"),
    (["--set-at", "3.0", "servo_simulator:load_torque=4"], "T = 3 s is outside the run"),
    (["--set-at", "-1", "servo_simulator:load_torque=4"], "is outside the run"),
    (["--set-at", "1", "servo_simulator:control_period=0.002"], "read-only: the sample grid"),
    (["--set-at", "1", "asmc_controller:initial_gain=3"], "read-only: K(0)"),
    (["--set-at", "1", "dsmc_controller:switching_gain=3"], "unknown node 'dsmc_controller'"),
    (["--set-at", "1", "servo_simulator:active_controller=pid"], "unknown controller"),
    (["--set-at", "x", "servo_simulator:load_torque=4"], "T must be a time in s"),
    (["--set-at", "1", "load_torque=4"], "expected NODE:NAME=VALUE"),
    (["--switch-at", "1.0"], "--switch-at and --to go together"),
]


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_bad_set_at_specs_fail_with_a_clear_message(tmp_path: Path, command: str) -> None:
    env = os.environ | {
        "SERVO_SIL_RUNS_ROOT": str(tmp_path / "runs"),
        "SERVO_SIL_BAGS_ROOT": str(tmp_path / "bags"),
    }
    for args, message in BAD_SPECS:
        done = subprocess.run(
            [sys.executable, "-m", "servo_sil", command, "--controller", "asmc", *args],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        text = done.stdout + done.stderr
        assert done.returncode == 2, (args, text)
        assert "Traceback" not in text, text
        assert message in text, (args, text)
    assert not (tmp_path / "runs").exists()  # refused before anything started
