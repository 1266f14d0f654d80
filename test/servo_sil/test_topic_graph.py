"""``servo-sil topic`` against the real SIL graph (not a stand-in publisher)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from servo_sil import interfaces
from servo_sil.graph.spec import GraphRun

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_events import started, wait_for_event
from stop_run import STOPPED_STATUS, StopWhen

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

#: The inspection commands the test runs at once against the live graph.
COMMANDS = {
    "list": ["list", "-t", "--spin-time", "8"],
    "info": ["info", interfaces.JOINT_STATE_TOPIC, "-v", "--spin-time", "8"],
    "hz": ["hz", interfaces.JOINT_STATE_TOPIC, "--duration", "3"],
}


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_list_info_and_hz_on_the_live_graph(tmp_path: Path, layout: str) -> None:
    """The run is long enough for the commands on a loaded machine (300 s) and is stopped in
    order once every command has ended."""
    run = GraphRun(
        controller="asmc",
        duration=300.0,
        clock_mode="realtime",
        record=False,
        layout=layout,
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
    )
    results: dict[str, subprocess.CompletedProcess[str]] = {}

    def inspect(processes: dict) -> None:
        domain = json.loads((run.run_dir / "settings.json").read_text())["ros_domain_id"]
        base = [sys.executable, "-m", "servo_sil", "topic"]
        env = os.environ | {"ROS_DOMAIN_ID": str(domain)}

        def one(key: str) -> None:
            try:
                results[key] = subprocess.run(
                    [*base, *COMMANDS[key]], env=env, capture_output=True, text=True, timeout=120
                )
            except subprocess.TimeoutExpired as error:
                results[key] = subprocess.CompletedProcess(COMMANDS[key], -1, "", f"{error}")

        def worker() -> None:
            wait_for_event(run.run_dir, started, timeout=60)
            one("hz")  # alone: the other two probes' start-up would load the cores it rates on
            others = [threading.Thread(target=one, args=(key,)) for key in ("list", "info")]
            for thread in others:
                thread.start()
            for thread in others:
                thread.join()

        threading.Thread(target=worker, daemon=True).start()

    stopper = StopWhen(lambda: len(results) == len(COMMANDS))
    outcome = stopper.launch(run, say=print, on_started=inspect)
    assert stopper.stopped_at is not None, (
        f"the commands did not end within the run: status {outcome.status}, {outcome.failures},"
        f" {[(key, r.returncode, r.stderr[-300:]) for key, r in results.items()]}"
    )
    assert outcome.status == STOPPED_STATUS and not outcome.failures, outcome.failures
    # Fast DDS can take seconds to announce every endpoint of a busy participant, hence the
    # long --spin-time (docs: "servo-sil topic" in README).
    listing = results["list"].stdout
    for topic, msg_type in interfaces.graph_topics(["asmc"]).items():
        assert f"{topic} [{msg_type}]" in listing
    info = results["info"].stdout
    assert "Publisher count: 1" in info and "Node name: servo_simulator" in info
    assert "Node name: asmc_controller" in info and "RELIABLE" in info
    rates = [float(r) for r in re.findall(r"average rate: ([0-9.]+)", results["hz"].stdout)]
    assert rates, results["hz"].stdout + results["hz"].stderr
    # Receive-time rate of the 1 kHz real-time stream, loose enough for a loaded 2-core VM
    # (hz takes every waiting message per wake, so the probe keeps up: 1002 Hz beside two busy
    # loops, where one executor callback per message gave 417 Hz).
    assert 700.0 < rates[-1] < 1300.0
