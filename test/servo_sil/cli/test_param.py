"""``servo-sil param`` against the live graph: read, describe, refuse, and swap controllers."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from run_events import started, wait_for_event
from stop_run import STOPPED_STATUS, StopWhen, inspected_run, run_domain, servo_sil

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_param_verbs_and_a_runtime_swap(tmp_path: Path, layout: str) -> None:
    """The run is long enough for the calls on a loaded machine (300 s) and is stopped by SIGTERM
    (the launcher's stop in order) once the last answer is in, so it takes what the calls take."""
    run = inspected_run(tmp_path, layout, standby=("smc",))
    results: list[tuple[list[str], subprocess.CompletedProcess[str]]] = []

    def drive(processes: dict) -> None:
        domain = run_domain(run)
        env = os.environ | {"ROS_DOMAIN_ID": str(domain)}

        def worker() -> None:
            wait_for_event(run.run_dir, started, timeout=60)

            def one(args: list[str]) -> None:
                results.append((args, servo_sil(["param", *args], env)))

            first = [
                threading.Thread(target=one, args=(args,))
                for args in (
                    ["get", "servo_simulator", "active_controller"],
                    ["describe", "servo_simulator", "control_period"],
                    ["list", "servo_simulator"],
                    ["set", "servo_simulator", "active_controller", "pid"],
                    ["set", "servo_simulator", "control_period", "0.002"],
                    ["set", "asmc_controller", "gain_rate", "5000"],
                )
            ]
            for thread in first:
                thread.start()
            for thread in first:
                thread.join()
            # Options after the verb's arguments, as with ros2 param (the README's form); the
            # environment names another domain, so only --domain-id can reach the graph.
            env["ROS_DOMAIN_ID"] = str((domain + 1) % 100)
            one(["set", "servo_simulator", "active_controller", "smc", "--domain-id", str(domain)])

        def work_then_stop() -> None:
            try:
                worker()
            finally:
                done.set()

        threading.Thread(target=work_then_stop, daemon=True).start()

    done = threading.Event()
    stopper = StopWhen(done.is_set)  # the swap takes effect at the next step
    outcome = stopper.launch(run, say=print, on_started=drive)
    assert stopper.stopped_at is not None, (
        f"the calls did not end within the run: status {outcome.status}, {outcome.failures},"
        f" {[(args, r.returncode, r.stderr[-300:]) for args, r in results]}"
    )
    assert outcome.status == STOPPED_STATUS and not outcome.failures, outcome.failures
    assert outcome.stats is not None and outcome.stats["stopped_by"] is not None
    out = {" ".join(args): (r.returncode, r.stdout + r.stderr) for args, r in results}
    assert out["get servo_simulator active_controller"] == (0, "String value is: asmc\n")
    code, text = out["describe servo_simulator control_period"]
    assert code == 0 and "Type: double" in text and "Read only: True" in text
    assert "[s]" in text and "the sample grid of every node" in text
    code, text = out["list servo_simulator"]
    assert code == 0 and "  active_controller" in text and "  command_timeout" in text
    code, text = out["set servo_simulator active_controller pid"]
    assert code == 1 and "must be one of asmc, smc" in text
    code, text = out["set servo_simulator control_period 0.002"]
    assert code == 1 and "read-only" in text.lower()
    # A whole number for a double parameter is sent as a double (ros2 param set would refuse).
    assert out["set asmc_controller gain_rate 5000"] == (0, "Set parameter successful\n")
    swap = out[f"set servo_simulator active_controller smc --domain-id {run_domain(run)}"]
    assert swap == (0, "Set parameter successful\n")
    assert [s["to"] for s in outcome.stats["switches"]] == ["smc"]
