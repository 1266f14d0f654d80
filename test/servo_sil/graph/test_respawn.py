"""A respawned controller answers the newest state, never a backlog (``servo-sil run --respawn``),
and the run's summary says how fast it took over (:mod:`servo_sil.graph.respawn`)."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from servo_sil.events import CommandsMissing, CommandsResumed, Event, FirstCommand, NodeReady
from servo_sil.graph.respawn import RespawnTiming, respawn_timing
from servo_sil.graph.spec import GraphRun

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from run_events import started, wait_for_event
from stop_run import StopWhen

NODE_EVENTS = [
    NodeReady("smc_controller", pid=9, wall_time=100.5),
    FirstCommand("smc_controller", pid=9, wall_time=101.25, step=7626, newest_state_step=7626,
                 first_state_step=7625, after_first_state=4e-4),
]  # fmt: skip
SIMULATOR_EVENTS = [
    CommandsResumed("servo_simulator", pid=8, wall_time=90.0, controller="smc", step=3),
    CommandsMissing("servo_simulator", pid=8, wall_time=99.0, controller="smc", step=2454),
    CommandsResumed("servo_simulator", pid=8, wall_time=101.251, controller="asmc", step=7620),
    CommandsResumed("servo_simulator", pid=8, wall_time=101.252, controller="smc", step=7627),
]


def test_timing_from_the_events() -> None:
    timing = respawn_timing("smc_controller", 100.0, NODE_EVENTS, SIMULATOR_EVENTS)
    assert timing == RespawnTiming(
        "smc_controller",
        100.0,
        ready_at=100.5,
        first_state_at=pytest.approx(101.2496),
        first_state_step=7625,
        first_command_at=101.25,
        first_command_step=7626,
        newest_state_step=7626,
        resumed_step=7627,
    )
    text = timing.describe()
    assert "ready (first state received) 1.25 s after the restart" in text
    assert "node constructed after 0.50 s" in text
    assert "first command 0.4 ms after ready, for step 7626" in text
    assert "again from step 7627" in text


def test_timing_of_a_controller_that_never_answered() -> None:
    timing = respawn_timing("smc_controller", 100.0, NODE_EVENTS[:1], SIMULATOR_EVENTS[:2])
    assert timing.first_command_step is None and timing.resumed_step is None
    assert timing.describe() == "respawned smc_controller: no command from it after the restart"


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_respawned_controller_answers_the_newest_state(tmp_path: Path) -> None:
    """Real time, separate processes: the controller is SIGKILLed 0.5 s after its commands were
    first applied, and restarted. While it starts, the simulator goes on publishing a state per
    millisecond and the reference keeps its deep transient-local history; the restarted
    controller's first command must answer the newest state it had received (no queue of old
    ones), and the simulator must apply its commands again a few steps after that one (a command
    for an old state would be late, and another, ...).

    The run is long (60 s, so that a slow restart on a loaded machine still happens within it)
    and is stopped by SIGTERM (the launcher's own stop in order) once the restarted controller
    has taken over.
    """
    run = GraphRun(
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
        controller="smc",
        duration=60.0,
        clock_mode="realtime",
        layout="separate",
        respawn=True,
        record=False,
        name="respawn",
    )
    events: dict[str, float] = {}

    def smc_resumed(event: Event) -> bool:
        return isinstance(event, CommandsResumed) and event.controller == "smc"

    def kill_then_stop(processes: dict) -> None:
        controller = processes["smc_controller"]

        def worker() -> None:
            wait_for_event(run.run_dir, started, timeout=180)
            time.sleep(0.5)  # its commands applied from step 0 (the clock starts on its answer)
            os.kill(controller.pid, signal.SIGKILL)
            events["killed"] = time.time()
            wait_for_event(
                run.run_dir,
                lambda e: smc_resumed(e) and e.wall_time > events["killed"],
                timeout=180,
            )
            events["resumed"] = time.time()

        threading.Thread(target=worker, daemon=True).start()

    # Stopped in order a few hundred steps after the restarted controller's commands resumed.
    stopper = StopWhen(lambda: "resumed" in events)
    outcome = stopper.launch(run, say=print, on_started=kill_then_stop)
    assert stopper.stopped_at is not None, "the restarted controller never took over"
    assert outcome.respawns == ["smc_controller"]
    (timing,) = outcome.respawn_timings
    print(timing.describe())
    assert timing.first_command_step is not None
    # The newest state, not a backlog: the first state it answered is the newest it had.
    assert timing.first_command_step == timing.newest_state_step
    # ... and a state of after the restart: the simulator was past it by a few steps at most.
    restart_step = (timing.restarted_at - outcome.stats["first_step_wall_time"]) / 1e-3
    assert timing.first_command_step > restart_step
    assert timing.resumed_step is not None
    assert 0 <= timing.resumed_step - timing.first_command_step <= 20
    # The simulator applied the restarted controller's commands from then on (the trace).
    with np.load(outcome.run_dir / "trace.npz") as data:
        source = data["source"]
    assert source[timing.resumed_step] == "smc"
