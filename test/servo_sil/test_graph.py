"""Multi-process tests of the SIL node graph (each run: its own ROS_DOMAIN_ID, loopback only)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from servo_control.registry import make_controller
from servo_sil import exit_status
from servo_sil.cli import main
from servo_sil.errors import SilError
from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch
from servo_sil.graph.params_file import read_params_file
from servo_sil.graph.run_folder import RunFolder
from servo_sil.graph.spec import GraphRun, resolve
from servo_sim.parameters import load_plant, load_simulation
from servo_sim.schedule import ParameterChange, Schedule
from servo_sim.simulation import RunLog, read_csv, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_events import progress_at, wait_for_event
from set_parameters import set_while_running
from stop_run import STOPPED_STATUS, StopWhen

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]


def graph_run(tmp_path: Path, **options: object) -> GraphRun:
    options.setdefault("record", False)
    options.setdefault("duration", 0.3)
    return GraphRun(runs_root=tmp_path / "runs", bags_root=tmp_path / "bags", **options)


def trace(outcome: RunOutcome) -> dict[str, np.ndarray]:
    with np.load(outcome.run_dir / "trace.npz") as data:
        return {name: data[name] for name in data.files}


def assert_clean(outcome: RunOutcome, health_may_fail: bool = False) -> None:
    """The run ended well and left no process; ``health_may_fail``: a real-time run on a loaded
    machine may fail its loop health (exit status 3) where that is not what a test checks."""
    allowed = (exit_status.OK, exit_status.LOOP_HEALTH) if health_may_fail else (exit_status.OK,)
    assert outcome.status in allowed, outcome.failures
    assert outcome.failures == [], outcome.failures
    for pid in json.loads((outcome.run_dir / "pids.json").read_text()).values():
        assert not Path(f"/proc/{pid}").exists() or _is_zombie(pid), f"process {pid} left"


def _is_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except OSError:
        return True


@pytest.mark.parametrize("layout", ["composed", "separate"])
@pytest.mark.parametrize("controller", ["smc", "asmc", "dsmc"])
def test_lockstep_equals_offline(tmp_path: Path, controller: str, layout: str) -> None:
    outcome = launch(
        graph_run(tmp_path, controller=controller, case="perturbed", layout=layout), say=print
    )
    assert_clean(outcome)
    graph = trace(outcome)
    settings = load_simulation({"duration": 0.3})
    offline = simulate(
        make_controller(controller, settings.control_period), load_plant("perturbed"), settings
    )
    assert len(graph["t"]) == len(offline) == 300
    np.testing.assert_allclose(graph["x"], offline["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(graph["v"], offline["v"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(graph["u"], offline["u"], rtol=0, atol=1e-9)
    assert outcome.stats is not None
    assert outcome.stats["commands_on_time"] == 300
    assert outcome.stats["commands_missing"] == 0


def test_lockstep_with_a_tuned_params_file_equals_simulate_with_it(tmp_path: Path) -> None:
    out = tmp_path / "tune"
    assert (
        main(
            [
                "tune",
                "--controller",
                "dsmc",
                "--quick",
                "--samples",
                "10",
                "--check-samples",
                "10",
                "--duration",
                "0.6",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    tuned = out / "dsmc_tuned.yaml"
    outcome = launch(graph_run(tmp_path, controller="dsmc", params_file=tuned), say=print)
    assert_clean(outcome)
    graph = trace(outcome)
    csv = tmp_path / "simulate.csv"
    assert (
        main(
            [
                "simulate",
                "--controller",
                "dsmc",
                "--duration",
                "0.3",
                "--params-file",
                str(tuned),
                "--csv",
                str(csv),
            ]
        )
        == 0
    )
    offline = read_csv(str(csv))
    assert len(graph["t"]) == len(offline) == 300
    np.testing.assert_allclose(graph["x"], offline["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(graph["u"], offline["u"], rtol=0, atol=1e-9)
    # The file did change the law: the config gains give another trajectory.
    settings = load_simulation({"duration": 0.3})
    default = simulate(
        make_controller("dsmc", settings.control_period), load_plant("nominal"), settings
    )
    assert np.max(np.abs(default["u"] - offline["u"])) > 1.0
    recorded = json.loads((outcome.run_dir / "spec.json").read_text())
    gains = read_params_file(tuned)["dsmc"]
    assert {k: recorded["loop"]["laws"]["dsmc"][k] for k in gains} == gains
    assert recorded["gains"] == {"dsmc": gains} and recorded["params_file"] == str(tuned)


def offline_switched(
    first: str, second: str, switch_at: float, case: str, duration: float
) -> RunLog:
    """The offline loop with both controllers on the measured state (hot standby), ``first``
    active until the scheduled switch to ``second`` at ``switch_at``."""
    settings = load_simulation({"duration": duration})
    switch = ParameterChange(switch_at, "servo_simulator", "active_controller", second)
    return simulate(
        make_controller(first, settings.control_period),
        load_plant(case),
        settings,
        schedule=Schedule((switch,)),
        standby=[make_controller(second, settings.control_period)],
    )


@pytest.mark.parametrize(("first", "second"), [("smc", "dsmc"), ("asmc", "smc"), ("dsmc", "asmc")])
def test_layouts_equal_each_other_and_offline_with_a_switch(
    tmp_path: Path, first: str, second: str
) -> None:
    """Both layouts, every law active before or after a scheduled switch: bit for bit."""
    traces = {}
    for layout in ("separate", "composed"):
        run = graph_run(
            tmp_path,
            name=layout,
            controller=first,
            switch_at=0.12,
            switch_to=second,
            case="perturbed",
            duration=0.25,
            layout=layout,
        )
        outcome = launch(run, say=print)
        assert_clean(outcome)
        assert outcome.statistics is not None and outcome.statistics.layout == layout
        assert outcome.statistics.mux.commands_on_time == 250
        traces[layout] = trace(outcome)
    for name in ("t", "x", "v", "u", "source"):
        np.testing.assert_array_equal(traces["separate"][name], traces["composed"][name])
    offline = offline_switched(first, second, 0.12, "perturbed", 0.25)
    for name in ("x", "v"):
        np.testing.assert_allclose(traces["composed"][name], offline[name], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traces["composed"]["u"], offline["u"], rtol=0, atol=1e-9)
    assert list(traces["composed"]["source"][119:121]) == [first, second]


def test_realtime_run_on_time_equals_lockstep(tmp_path: Path) -> None:
    """Real time with every command on time is the lockstep run, bit for bit: checked over
    every step up to the first command that was not on time (all of them on a quiet machine)."""
    lockstep = trace(
        launch(graph_run(tmp_path, name="lock", controller="dsmc", duration=0.5), say=print)
    )
    best = 0
    for attempt in range(3):
        outcome = launch(
            graph_run(
                tmp_path,
                name=f"rt{attempt}",
                controller="dsmc",
                duration=0.5,
                clock_mode="realtime",
            ),
            say=print,
        )
        assert_clean(outcome)
        data = trace(outcome)
        late = np.flatnonzero(data["on_time"] == 0)
        on_time = int(late[0]) if len(late) else len(data["t"])
        for name in ("t", "x", "v", "u"):
            np.testing.assert_array_equal(data[name][:on_time], lockstep[name][:on_time])
        best = max(best, on_time)
        print(f"real-time run {attempt}: {on_time} of {len(data['t'])} steps before a late one")
        if on_time == len(data["t"]):
            break
    assert best > 0


def test_two_lockstep_runs_are_identical(tmp_path: Path) -> None:
    first = trace(launch(graph_run(tmp_path, name="first", duration=0.2), say=print))
    second = trace(launch(graph_run(tmp_path, name="second", duration=0.2), say=print))
    for name in ("t", "x", "v", "u"):
        np.testing.assert_array_equal(first[name], second[name])


def test_scheduled_switch_is_exact_to_the_step(tmp_path: Path) -> None:
    run = graph_run(tmp_path, controller="asmc", switch_at=0.15, switch_to="smc", duration=0.3)
    outcome = launch(run, say=print)
    assert_clean(outcome)
    data = trace(outcome)
    before = data["t"] < 0.15 - 1e-12
    assert set(data["source"][before]) == {"asmc"}
    assert set(data["source"][~before]) == {"smc"}
    assert outcome.stats["switches"] == [
        {"step": 150, "t": 0.15, "to": "smc", "reason": "scheduled at 0.15 s"}
    ]


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_lockstep_with_parameter_requests_during_the_run_equals_offline(
    tmp_path: Path, layout: str
) -> None:
    """Requests served by the loop (get_parameters, and set_parameters of a value to the value it
    has) while a lockstep run with a scheduled switch steps: every request answered, and the
    run equal to the offline one bit for bit."""
    from servo_sil.graph.processes import fresh_domain_id, ros_environment

    duration = 60.0 if layout == "composed" else 20.0
    domain = fresh_domain_id()
    ready = RunFolder(tmp_path / "runs" / "requests").ready
    client = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "servo_sil.bench.requests",
            "--count",
            "20",
            "--interval",
            "0.01",
            "--after",
            str(ready),
        ],
        env=ros_environment(domain, tmp_path / "ros_log"),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        run = graph_run(
            tmp_path,
            controller="dsmc",
            standby=("smc",),
            duration=duration,
            layout=layout,
            domain_id=domain,
            switch_at=0.25 * duration,
            switch_to="smc",
            name="requests",
        )
        outcome = launch(run, say=print)
        out, _ = client.communicate(timeout=120)
    finally:
        if client.poll() is None:
            client.kill()
            client.wait()
    assert_clean(outcome)
    answers = json.loads(out)
    assert (
        answers["unanswered"] == 0 and answers["refused"] == 0 and len(answers["answer_ms"]) == 20
    )
    offline = offline_switched("dsmc", "smc", 0.25 * duration, "nominal", duration)
    graph = trace(outcome)
    assert len(graph["t"]) == len(offline)
    for name in ("x", "v", "u"):
        np.testing.assert_array_equal(graph[name], offline[name])


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_runtime_switch_through_set_parameters(tmp_path: Path, layout: str) -> None:
    """Switch the active controller while the graph runs, with the standard service.

    The run is long enough in wall time for the calls to land while it runs on a loaded machine
    (a quiet one runs the composed layout at about 10x real time: 90 s take about 9 s), and is
    stopped by SIGTERM (the launcher's stop in order) a moment after both answers are in.
    """
    duration = 10.0 if layout == "separate" else 90.0
    run = graph_run(tmp_path, controller="asmc", standby=("smc",), duration=duration, layout=layout)

    answers: list = []
    asking: list = []

    def switch_when_running(processes: dict) -> None:
        calls = [["servo_simulator", "active_controller", v] for v in ("pid", "smc")]
        asking.append(set_while_running(processes, run.run_dir, calls, 20, answers))

    # The separate layout runs in real time (10 s: the calls land on a slow machine); composed
    # goes on at 10x and is stopped some thousand steps after the switch.
    stopper = StopWhen(lambda: layout == "composed" and len(answers) == 2)
    outcome = stopper.launch(run, say=print, on_started=switch_when_running)
    for thread in asking:
        thread.join(timeout=90)
    if stopper.stopped_at is not None:  # stopped in order by the test: a stopped run's checks
        assert outcome.status == STOPPED_STATUS and not outcome.failures, outcome.failures
        assert outcome.stats is not None and outcome.stats["stopped_by"] is not None
        for pid in json.loads((outcome.run_dir / "pids.json").read_text()).values():
            assert not Path(f"/proc/{pid}").exists() or _is_zombie(pid), f"process {pid} left"
    else:
        assert_clean(outcome)
    (_, _, bad_ok, bad_reason), (_, _, good_ok, _) = answers
    assert not bad_ok and "must be one of" in bad_reason
    assert good_ok
    switches = outcome.stats["switches"]
    assert [s["to"] for s in switches] == ["smc"] and switches[0]["reason"] == "set_parameters"
    data = trace(outcome)
    k = switches[0]["step"]
    # The mux never applies the standby controller (a command later than command_timeout would
    # show as a watchdog sample, which a heavily loaded machine can produce).
    before, after = data["source"][:k], data["source"][k:]
    assert set(before) <= {"asmc", "watchdog"} and np.mean(before == "asmc") > 0.9
    assert set(after) <= {"smc", "watchdog"} and np.mean(after == "smc") > 0.9


def test_bad_parameter_is_refused_with_its_name(tmp_path: Path) -> None:
    with pytest.raises(SilError, match=r"inertia must be > 0 kg m\^2, got -0.2"):
        resolve(graph_run(tmp_path, overrides={"inertia": -0.2}))  # before the graph starts
    spec = resolve(graph_run(tmp_path))
    plant = dataclasses.replace(spec.loop.plant, inertia=-0.2)  # past the check: the node's own
    outcome = launch(dataclasses.replace(spec, loop=dataclasses.replace(spec.loop, plant=plant)))
    assert outcome.status != 0
    message = "\n".join(outcome.failures)
    assert "servo_simulator" in message and "inertia" in message
    assert outcome.stats is None


def test_nan_parameter_is_refused(tmp_path: Path) -> None:
    spec = resolve(graph_run(tmp_path))
    law = dataclasses.replace(spec.loop.laws["asmc"], filter_time_constant=float("nan"))
    loop = dataclasses.replace(spec.loop, laws={"asmc": law})  # the node's own check
    outcome = launch(dataclasses.replace(spec, loop=loop), say=print)
    assert outcome.status != 0
    assert "filter_time_constant" in "\n".join(outcome.failures)


def test_killed_controller_watchdog_and_respawn(tmp_path: Path) -> None:
    run = graph_run(tmp_path, controller="smc", duration=1.5, respawn=True)
    killed: dict[str, int] = {}

    def kill_controller_midway(processes: dict) -> None:
        controller = processes["smc_controller"]

        def worker() -> None:
            if wait_for_event(run.run_dir, progress_at(30)) is not None:
                os.kill(controller.pid, signal.SIGKILL)
                killed["pid"] = controller.pid

        threading.Thread(target=worker, daemon=True).start()

    outcome = launch(run, say=print, on_started=kill_controller_midway)
    assert "pid" in killed
    stats = outcome.stats
    assert stats is not None and stats["steps"] == 1500
    assert stats["watchdog_steps"] > 0
    assert outcome.respawns == ["smc_controller"]
    data = trace(outcome)
    zero = data["source"] == "watchdog"
    np.testing.assert_array_equal(data["u"][zero], 0.0)
    # The restarted controller took over: the last samples are its commands again.
    assert set(data["source"][-100:]) == {"smc"}
    assert stats["commands_on_time"] + stats["watchdog_steps"] == 1500
    assert outcome.status != 0
    assert outcome.failures[0].startswith("smc_controller (pid ")
    assert "was killed by SIGKILL at step" in outcome.failures[0]
    assert "zero torque (watchdog) followed" in outcome.failures[0]
    # The outage is said once, and its end once.
    log = (outcome.run_dir / "logs" / "servo_simulator.log").read_text()
    assert log.count("applying zero torque") == 1 and log.count("resumed") == 1


@pytest.mark.parametrize("tick_spin", [0.0, 5e-4])
def test_realtime_publishes_every_sample(tmp_path: Path, tick_spin: float) -> None:
    """Sleeping to each tick, and polling the last 0.5 ms of each wait (``tick_spin``)."""
    run = graph_run(
        tmp_path, clock_mode="realtime", duration=1.0, overrides={"tick_spin": tick_spin}
    )
    outcome = launch(run, say=print)
    assert_clean(outcome, health_may_fail=True)
    stats = outcome.stats
    assert stats["samples_published"] == 1000 == len(trace(outcome)["t"])
    assert stats["commands_on_time"] + stats["commands_late"] + stats["commands_missing"] >= 1000
    assert stats["publish_lateness_s"]["count"] == 1000
    assert 0.5 < stats["wall_seconds"] < 5.0


def test_sigterm_stops_everything(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    command = [
        sys.executable,
        "-m",
        "servo_sil",
        "run",
        "--no-bag",
        "--duration",
        "60",
        "--name",
        "term",
        "--clock",
        "realtime",
    ]
    env = os.environ | {"SERVO_SIL_RUNS_ROOT": str(runs)}
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        folder = RunFolder(runs / "term")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not folder.started():
            time.sleep(0.05)
        assert folder.started(), "the run did not start within 60 s"
        pids = json.loads(folder.pids.read_text())
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, out
    assert "SIGTERM: stopping the graph in order" in out
    assert "s (SIGTERM): figures up to there" in out  # the launcher's signal, not the node's
    time.sleep(0.2)
    for name, pid in pids.items():
        assert not Path(f"/proc/{pid}").exists() or _is_zombie(pid), f"{name} ({pid}) left over"


def simulate_with_stand_in(
    tmp_path: Path,
    processes: object,
    behaviour: list[str],
    duration: float,
    clock_mode: str = "lockstep",
) -> tuple[dict, Path]:
    """The simulator alone against ``bad_controller.py BEHAVIOUR`` as "smc": its statistics and
    the path of its trace."""
    stats_file, trace_file = tmp_path / "stats.json", tmp_path / "trace.npz"
    params = tmp_path / "sim.yaml"
    params.write_text(
        "/servo_simulator:\n  ros__parameters:\n    controllers: [smc]\n"
        f"    active_controller: smc\n    clock_mode: {clock_mode}\n    duration: {duration}\n"
        f"    stats_file: '{stats_file}'\n    trace_file: '{trace_file}'\n"
    )
    processes.start(
        "bad_controller",
        [sys.executable, str(Path(__file__).with_name("bad_controller.py")), *behaviour],
    )
    simulator = processes.start(
        "servo_simulator",
        [
            sys.executable,
            "-m",
            "servo_sim.nodes.simulator",
            "--ros-args",
            "--params-file",
            str(params),
        ],
    )
    assert simulator.popen.wait(timeout=120) == 0, simulator.log_tail()
    return json.loads(stats_file.read_text()), trace_file


def test_non_finite_commands_are_refused_and_large_ones_clamped(
    tmp_path: Path, processes: object
) -> None:
    """NaN and Inf are refused (the previous command stays), beyond max_torque is clamped."""
    stats, trace_file = simulate_with_stand_in(tmp_path, processes, ["scripted"], duration=0.1)
    assert stats["commands_refused"] == 20  # steps 3, 5, 13, 15, ... of 100
    assert stats["commands_clamped"] == 10
    with np.load(trace_file) as data:
        u, source = data["u"], data["source"]
    k = np.arange(len(u))
    max_torque = load_simulation().max_torque
    np.testing.assert_array_equal(u[k % 10 == 7], max_torque)
    # A refused command leaves the previous valid one (1 N m, one step old) in force.
    refused = (k % 10 == 3) | (k % 10 == 5)
    assert set(source[refused]) == {"smc"} and stats["watchdog_steps"] == 0
    np.testing.assert_array_equal(u[refused], 1.0)
    np.testing.assert_array_equal(u[np.isin(k % 10, [0, 1, 2, 4, 6, 8, 9])], 1.0)
    assert stats["commands_on_time"] == 80 and stats["commands_missing"] == 0


def test_realtime_clock_starts_once_the_loop_is_closed(tmp_path: Path, processes: object) -> None:
    """A controller whose first answer takes 1 s (longer than the 0.2 s run): the real-time
    schedule starts when that answer is in, so step 0 is answered."""
    stats, trace_file = simulate_with_stand_in(
        tmp_path, processes, ["slow-first", "1.0"], duration=0.2, clock_mode="realtime"
    )
    with np.load(trace_file) as data:
        u, source = data["u"], data["source"]
    # Without the handshake the answer to step 0 came 0.8 s after the run's end: zero torque.
    assert source[0] == "smc" and u[0] == 1.0
    # (The stand-in answers through rclpy's executor, too slowly for every later step at 1 kHz.)
    # Step 0's wait (1 s) is the handshake, not a command latency.
    assert stats["command_latency_s"]["max"] < 0.5, stats["command_latency_s"]


@pytest.mark.parametrize("joins", [True, False])
def test_composed_recording_loses_nothing(tmp_path: Path, joins: bool) -> None:
    """The recorder in the composed process or in its own: every message is in the bag."""
    run = graph_run(tmp_path, record=True, duration=0.3, layout="composed", recorder_joins=joins)
    outcome = launch(run, say=print)
    assert_clean(outcome)
    assert outcome.recording is not None and outcome.messages_lost == 0
    published = {topic: p for topic, (p, _) in outcome.recording.items()}
    # 300 steps and the final state (which the controller answers too).
    assert published["/joint_states"] == 301 and published["/servo/asmc/effort_command"] >= 300
    processes = json.loads((outcome.run_dir / "pids.json").read_text())
    assert ("bag_recorder" in processes) is not joins
