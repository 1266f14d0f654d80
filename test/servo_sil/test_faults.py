"""The fault suite: every run tells the truth about itself, and no run spoils another.

Killed nodes of both layouts, with and without ``--respawn``, are named as dead (who, how, when,
the steps they affected), never as a foreign graph, while a foreign graph's messages are still
found; a stalled loop fails with the loop-health status; a dead recorder's run says so with its
unfinished bag's rows and the repair command; respawned nodes leave no shared memory; a used
run name is refused and ``--overwrite`` replaces the run whole. Each graph serves several
assertions, and the runs are short.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from servo_sil import exit_status
from servo_sil.cli import main
from servo_sil.cli.run import summary_table
from servo_sil.events import CommandsResumed, Event, NodeFailed
from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch
from servo_sil.graph.processes import ros_environment
from servo_sil.graph.spec import GraphRun, resolve
from servo_sil.network import shm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_events import events_of, progress_at, started, wait_for_event

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(240)]


def graph_run(tmp_path: Path, **options: object) -> GraphRun:
    options.setdefault("name", "faults")
    return GraphRun(runs_root=tmp_path / "runs", bags_root=tmp_path / "bags", **options)


def pids(run: GraphRun) -> dict[str, int]:
    return json.loads(run.folder.pids.read_text())


def newest(run: GraphRun, node: str) -> int:
    """The pid of the newest process of ``node`` (respawned ones are ``node.N``)."""
    found = [pid for name, pid in pids(run).items() if name.split(".")[0] == node]
    return found[-1]


def in_thread(work: Callable[[], None]) -> Callable[[dict], None]:
    """An ``on_started`` hook that runs ``work`` in a thread (it injects the faults)."""

    def start(_processes: dict) -> None:
        threading.Thread(target=work, daemon=True).start()

    return start


def launch_killing_at_progress(run: GraphRun, process: str) -> RunOutcome:
    """The outcome of ``run`` whose ``process`` is killed (SIGKILL) once it is 30 % through."""

    def faults() -> None:
        if wait_for_event(run.run_dir, progress_at(30), timeout=120) is not None:
            os.kill(pids(run)[process], signal.SIGKILL)

    return launch(run, say=print, on_started=in_thread(faults))


def kill_lines(outcome: RunOutcome, node: str, how: str) -> list[str]:
    return [f for f in outcome.failures + outcome.notes if f.startswith(node) and how in f]


def assert_no_foreign_graph(outcome: RunOutcome) -> None:
    assert not any("another graph" in f for f in outcome.failures), outcome.failures
    assert outcome.messages_foreign in (0, None)


def assert_no_shared_memory_left(outcome: RunOutcome, domain: int, at_least: int) -> None:
    segments = shm.recorded(outcome.run_dir / "shm.json")
    assert len(segments) >= at_least, segments  # every instance's participant was tracked
    left = [s for s in segments if Path("/dev/shm", s).exists()]
    ports = [
        entry.name
        for entry in os.scandir(shm.SHM_DIR)
        if (m := shm.PORT.match(entry.name)) and int(m.group(1)) in shm.domain_ports(domain)
    ]
    assert left == [] and ports == [], (left, ports)


def domain_of(outcome: RunOutcome) -> int:
    return int(json.loads((outcome.run_dir / "settings.json").read_text())["ros_domain_id"])


def test_killed_and_respawned_controllers_then_the_reference(tmp_path: Path) -> None:
    """Separate layout, lockstep, --respawn: the controller is SIGKILLed twice and stopped once
    by a SIGTERM of its own (each time after its restarted process had taken over), then the
    reference is killed, which ends the run. Every death is named with its step; the
    controller's each with the zero-torque outage that followed; no foreign graph; no
    shared-memory file of any respawned instance or the others is left. (What a killed node had
    published and not yet delivered is lost, and counted so.)"""
    run = graph_run(tmp_path, controller="smc", duration=3.0, layout="separate", respawn=True)
    done: list[str] = []

    def faults() -> None:
        if wait_for_event(run.run_dir, started, timeout=120) is None:
            return
        for sig in [signal.SIGKILL] * 2 + [signal.SIGTERM]:
            sent = time.time()
            os.kill(newest(run, "smc_controller"), sig)
            resumed = wait_for_event(
                run.run_dir,
                lambda e, t=sent: isinstance(e, CommandsResumed) and e.wall_time > t,
                timeout=60,
            )
            if resumed is None:
                return
            done.append(signal.Signals(sig).name)
        os.kill(newest(run, "reference_generator"), signal.SIGKILL)
        done.append("reference")

    outcome = launch(run, say=print, on_started=in_thread(faults))
    assert done == ["SIGKILL"] * 2 + ["SIGTERM", "reference"], outcome.failures
    assert outcome.status == exit_status.FAILED
    killed = kill_lines(outcome, "smc_controller", "was killed by SIGKILL at step")
    assert len(killed) == 2, outcome.failures
    assert all("zero torque (watchdog) followed" in line for line in killed), killed
    assert all(line.endswith("; respawned") for line in killed)
    (stopped,) = kill_lines(outcome, "smc_controller", "stopped on SIGTERM (not sent by this run")
    assert stopped in outcome.notes  # a node stopped by a signal has not failed
    (reference,) = kill_lines(outcome, "reference_generator", "was killed by SIGKILL")
    assert "the run cannot go on without it: stopped" in reference
    assert outcome.stop_cause == "reference_generator was killed by SIGKILL"
    assert "(reference_generator was killed by SIGKILL)" in summary_table(outcome)
    assert_no_foreign_graph(outcome)
    assert len(outcome.respawns) == 3 and len(outcome.respawn_timings) == 3
    headline = "\n".join(outcome.headline)
    assert "zero torque (watchdog):" in headline and "commands missing:" in headline
    # The recorder, the reference, the simulator and four controller instances.
    assert_no_shared_memory_left(outcome, domain_of(outcome), at_least=7)


def test_a_killed_standby_active_controller_and_simulator_among_foreign_messages(
    tmp_path: Path, processes: object
) -> None:
    """Separate layout, real time, no --respawn: the standby controller, then the active one,
    then the simulator are killed; in between, a publisher that is no node of this run sends
    states on the run's domain. The deaths are named, the standby's without an outage, the
    simulator's with the step it reached, and the foreign messages are found as such."""
    run = graph_run(
        tmp_path, controller="smc", standby=("dsmc",), duration=8.0, clock_mode="realtime",
        layout="separate",
    )  # fmt: skip
    publisher = Path(__file__).with_name("topic_publisher.py")
    done: list[str] = []

    def faults() -> None:
        if wait_for_event(run.run_dir, started, timeout=120) is None:
            return
        time.sleep(0.8)
        os.kill(newest(run, "dsmc_controller"), signal.SIGKILL)
        domain = json.loads(run.folder.settings.read_text())["ros_domain_id"]
        env = ros_environment(domain, tmp_path / "foreign_log")
        processes.env = env  # type: ignore[attr-defined]
        processes.start(  # type: ignore[attr-defined]
            "foreign", [sys.executable, str(publisher), "--rate", "500", "--duration", "5.0"]
        )
        # A participant that joins a live graph is sometimes found only at its next
        # announcement (Fast DDS: every 3 s): publish and wait longer than that.
        time.sleep(3.5)
        os.kill(newest(run, "smc_controller"), signal.SIGKILL)
        time.sleep(1.0)
        os.kill(newest(run, "servo_simulator"), signal.SIGKILL)
        done.append("all")

    outcome = launch(run, say=print, on_started=in_thread(faults))
    assert done == ["all"], outcome.failures
    assert outcome.status == exit_status.FAILED
    (standby,) = kill_lines(outcome, "dsmc_controller", "was killed by SIGKILL at step")
    assert "no zero-torque step followed" in standby
    (active,) = kill_lines(outcome, "smc_controller", "was killed by SIGKILL at step")
    assert "zero torque (watchdog) followed" in active
    (simulator,) = kill_lines(outcome, "servo_simulator", "was killed by SIGKILL at step")
    assert re.search(r"the run ended after \d+ of its 8000 steps", simulator), simulator
    assert outcome.stats is None and outcome.steps_run is not None
    assert f"stopped at step {outcome.steps_run} (servo_simulator was killed by SIGKILL)" in (
        summary_table(outcome)
    )
    foreign = [f for f in outcome.failures if "another graph was live" in f]
    assert len(foreign) == 1 and "/joint_states" in foreign[0], outcome.failures
    assert outcome.messages_foreign is not None and outcome.messages_foreign > 100


def test_a_killed_composed_process(tmp_path: Path) -> None:
    """Composed layout, real time (the recorder in its own process finalises the bag)."""
    run = graph_run(tmp_path, controller="dsmc", duration=4.0, clock_mode="realtime")
    outcome = launch_killing_at_progress(run, "servo_graph")
    assert outcome.status == exit_status.FAILED
    (line,) = kill_lines(outcome, "servo_graph", "was killed by SIGKILL at step")
    assert re.search(r"the run ended after \d+ of its 4000 steps", line), line
    assert_no_foreign_graph(outcome)
    assert outcome.recording is not None and not outcome.bag_unfinished
    assert (outcome.run_dir / "trace.npz").exists()  # what the killed simulator streamed
    assert_no_shared_memory_left(outcome, domain_of(outcome), at_least=2)


def test_a_killed_recorder_stops_the_run_and_says_how_to_repair_its_bag(tmp_path: Path) -> None:
    run = graph_run(tmp_path, controller="dsmc", duration=4.0, clock_mode="realtime")
    outcome = launch_killing_at_progress(run, "bag_recorder")
    assert outcome.status == exit_status.FAILED
    assert len(kill_lines(outcome, "bag_recorder", "was killed by SIGKILL at step")) == 1
    assert outcome.stop_cause == "bag_recorder was killed by SIGKILL"
    table = summary_table(outcome)
    assert re.search(r"stopped at t = [\d.]+ s \(bag_recorder was killed by SIGKILL\)", table)
    assert "messages recorded (unfinished bag: what its file holds)" in table
    assert "messages lost (published - recorded)" in table
    assert outcome.bag_unfinished and outcome.recording is not None
    unfinished = [f for f in outcome.failures if "is unfinished" in f]
    assert len(unfinished) == 1
    assert f"run `servo-sil bag repair {outcome.bag}`" in unfinished[0]
    # The graph did not wait for the dead recorder's acknowledgements until it was killed.
    assert not any("did not stop within its grace" in f for f in outcome.failures)
    assert_no_foreign_graph(outcome)


def test_a_stalled_simulator_fails_with_the_loop_health_status(tmp_path: Path) -> None:
    """Separate layout, real time: the simulator stopped (SIGSTOP) for 1.5 s of a 4 s run. Its
    controller answers the states of the catch-up late: zero torque, a stall, commands missing,
    all in the headline; every node lived, so the status is the loop's."""
    run = graph_run(tmp_path, duration=4.0, clock_mode="realtime", layout="separate", record=False)

    def faults() -> None:
        if wait_for_event(run.run_dir, progress_at(20), timeout=120) is None:
            return
        simulator = pids(run)["servo_simulator"]
        os.kill(simulator, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(simulator, signal.SIGCONT)

    outcome = launch(run, say=print, on_started=in_thread(faults))
    assert outcome.failures == [], outcome.failures
    assert outcome.status == exit_status.LOOP_HEALTH
    headline = outcome.headline
    assert headline[0].startswith("LOOP HEALTH: FAILED (exit status 3), beyond its limits:")
    text = "\n".join(headline)
    # One outage of 1.5 s; a loaded machine may add short ones (hence "outages?").
    assert re.search(r"zero torque \(watchdog\): \d+ steps .* outages?: steps \d+-\d+", text), text
    assert re.search(r"stalls of the loop: \d+ \(\d+ steps .*the longest 1\.\d+ s", text), text
    assert "commands missing:" in text


def test_a_node_that_refuses_its_parameters_is_named_from_its_event(tmp_path: Path) -> None:
    """The composed process's simulator refuses a value the spec's checks let through: the
    summary names the node from the event it emitted (NodeFailed), not from its log."""
    spec = resolve(graph_run(tmp_path, duration=0.3, record=False))
    plant = dataclasses.replace(spec.loop.plant, inertia=-0.2)  # past resolve: the node's check
    outcome = launch(dataclasses.replace(spec, loop=dataclasses.replace(spec.loop, plant=plant)))
    assert outcome.status == exit_status.FAILED
    (line,) = outcome.failures
    assert line.startswith("servo_simulator (servo_graph, pid ")
    assert "refused to start before the first step" in line
    assert "inertia must be > 0 kg m^2, got -0.2" in line
    events: list[Event] = events_of(outcome.run_dir)
    (fault,) = [e for e in events if isinstance(e, NodeFailed)]
    assert fault.node == "servo_simulator" and fault.process == "servo_graph" and fault.starting


def test_a_run_name_is_used_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``run --no-bag --name X`` then ``run --name X``: refused; with ``--overwrite`` the first
    run is replaced whole, and nothing of it is counted (lost 0)."""
    env = {
        "SERVO_SIL_RUNS_ROOT": str(tmp_path / "runs"),
        "SERVO_SIL_BAGS_ROOT": str(tmp_path / "bags"),
    }
    common = ["run", "--name", "x", "--duration", "0.3"]
    with pytest.MonkeyPatch.context() as patch:
        for key, value in env.items():
            patch.setenv(key, value)
        assert main([*common, "--no-bag", "--controller", "smc"]) == 0
        capsys.readouterr()
        assert main(common) == exit_status.BAD_INPUT
        assert "run name 'x' is used already" in capsys.readouterr().err
        assert main([*common, "--overwrite"]) == 0
        out = capsys.readouterr().out
    assert re.search(r"\| messages lost \(published - recorded\) \| 0 ", out), out
    settings = json.loads((tmp_path / "runs" / "x" / "settings.json").read_text())
    assert settings["controller"] == "asmc"  # the second run's, beside the second run's bag
    ledgers = list((tmp_path / "runs" / "x" / "published").glob("*.ledger"))
    assert len(ledgers) == 1  # the composed process of the second run only


def test_memory_per_step_of_a_run(tmp_path: Path) -> None:
    """The soak mechanism (``servo-sil bench --only soak``) on a short lockstep run: every
    process sampled while the simulator steps, and the composed process (simulator, reference,
    controller, recorder) grows, once its streams' 10 s histories are full, by no more than the
    trace needs per step. Before the reference's history was bounded to 10 s, it grew by about
    97 B per step for its first 100,000 steps."""
    from servo_sil.bench.options import BenchOptions
    from servo_sil.bench.soak import BYTES_PER_STEP_LIMIT, soak_run

    options = BenchOptions(work_dir=tmp_path)
    result = soak_run(options, "lockstep", 60.0, print, warm_up=10.0, interval=0.25)
    growth = result["growth"]["servo_graph"]
    print(growth)
    assert growth["steps"] > 20_000
    assert growth["bytes_per_step"] <= BYTES_PER_STEP_LIMIT, growth
