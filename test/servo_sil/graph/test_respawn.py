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

from servo_sil.graph.launch import GraphRun
from servo_sil.graph.respawn import RespawnTiming, respawn_timing

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from stop_run import StopWhen

NODE_LOG = [
    "[INFO] [100.500000000] [smc_controller]: classical SMC ready: SmcParameters(...)",
    "[INFO] [101.250000000] [smc_controller]: first command: step 7626, newest state received:"
    " step 7626, first state received: step 7625; 0.4 ms after the first state received,"
    " 750.0 ms after start-up",
]
SIMULATOR_LOG = [
    "[INFO] [90.000000000] [servo_simulator]: commands from smc resumed at step 3",
    "[WARN] [99.000000000] [servo_simulator]: no fresh command from smc within 0.05 s at step"
    " 2454: applying zero torque",
    "[INFO] [101.251000000] [servo_simulator]: commands from asmc resumed at step 7620",
    "[INFO] [101.252000000] [servo_simulator]: commands from smc resumed at step 7627",
]


def test_timing_from_the_logs() -> None:
    timing = respawn_timing("smc_controller", 100.0, NODE_LOG, SIMULATOR_LOG)
    assert timing == RespawnTiming(
        "smc_controller", 100.0, ready_at=100.5, first_state_at=pytest.approx(101.2496),
        first_state_step=7625, first_command_at=101.25, first_command_step=7626,
        newest_state_step=7626, resumed_step=7627,
    )  # fmt: skip
    text = timing.describe()
    assert "ready (first state received) 1.25 s after the restart" in text
    assert "node constructed after 0.50 s" in text
    assert "first command 0.4 ms after ready, for step 7626" in text
    assert "again from step 7627" in text


def test_timing_of_a_controller_that_never_answered() -> None:
    timing = respawn_timing("smc_controller", 100.0, NODE_LOG[:1], SIMULATOR_LOG[:2])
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
    run = GraphRun(runs_root=tmp_path / "runs", bags_root=tmp_path / "bags", controller="smc",
                   duration=60.0, clock_mode="realtime", layout="separate", respawn=True,
                   record=False, name="respawn")  # fmt: skip
    events: dict[str, float] = {}
    resumed = "commands from smc resumed at step"

    def kill_then_stop(processes: dict) -> None:
        controller = processes["smc_controller"]
        log = processes["servo_simulator"].log_path

        def text() -> str:
            return log.read_text(errors="replace") if log.exists() else ""

        def worker() -> None:
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline and "starting:" not in text():
                time.sleep(0.005)
            time.sleep(0.5)  # its commands applied from step 0 (the clock starts on its answer)
            before = text().count(resumed)
            os.kill(controller.pid, signal.SIGKILL)
            events["killed"] = time.time()
            while time.monotonic() < deadline and text().count(resumed) == before:
                time.sleep(0.01)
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
