"""``servo-sil topic`` against the real SIL graph (not a stand-in publisher)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from servo_sil import interfaces
from servo_sil.launch import GraphRun, launch, main_process

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_list_info_and_hz_on_the_live_graph(tmp_path: Path, layout: str) -> None:
    run = GraphRun(controller="asmc", duration=25.0, clock_mode="realtime", record=False,
                   layout=layout, runs_root=tmp_path / "runs",
                   bags_root=tmp_path / "bags")  # fmt: skip
    results: dict[str, subprocess.CompletedProcess[str]] = {}

    def inspect(processes: dict) -> None:
        domain = json.loads((run.run_dir / "settings.json").read_text())["ros_domain_id"]
        base = [sys.executable, "-m", "servo_sil", "topic"]
        env = os.environ | {"ROS_DOMAIN_ID": str(domain)}

        def worker(key: str, args: list[str]) -> None:
            log = processes[main_process(run)].log_path
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and "starting:" not in (
                log.read_text(errors="replace") if log.exists() else ""
            ):
                time.sleep(0.05)
            results[key] = subprocess.run(
                [*base, *args], env=env, capture_output=True, text=True, timeout=60
            )

        for key, args in (
            ("list", ["list", "-t", "--spin-time", "8"]),
            ("info", ["info", interfaces.JOINT_STATE_TOPIC, "-v", "--spin-time", "8"]),
            ("hz", ["hz", interfaces.JOINT_STATE_TOPIC, "--duration", "2"]),
        ):
            threading.Thread(target=worker, args=(key, args), daemon=True).start()

    outcome = launch(run, say=print, on_started=inspect)
    assert outcome.status == 0, outcome.failures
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
    # Receive-time rate of the 1 kHz real-time stream, loose enough for a loaded 2-core VM.
    assert 700.0 < rates[-1] < 1300.0
