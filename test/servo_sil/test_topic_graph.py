"""``servo-sil topic``, ``node`` and ``service`` against the real SIL graph (not a stand-in)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from servo_sil import interfaces

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_events import started, wait_for_event
from stop_run import STOPPED_STATUS, StopWhen, inspected_run, run_domain, servo_sil

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

#: The inspection commands the test runs against the live graph (hz alone, the others at once).
COMMANDS = {
    "list": ["topic", "list", "-t", "--spin-time", "8"],
    "info": ["topic", "info", interfaces.GraphNames().joint_states, "-v", "--spin-time", "8"],
    "hz": ["topic", "hz", interfaces.GraphNames().joint_states, "--duration", "3"],
    "nodes": ["node", "list", "--spin-time", "8"],
    "node info": ["node", "info", interfaces.SIMULATOR_NODE, "--spin-time", "8"],
    "services": ["service", "list", "-t", "--spin-time", "8"],
}
#: Services every node of the graph has (rclpy's parameter and type-description services).
NODE_SERVICES = {
    "describe_parameters": "rcl_interfaces/srv/DescribeParameters",
    "get_parameter_types": "rcl_interfaces/srv/GetParameterTypes",
    "get_parameters": "rcl_interfaces/srv/GetParameters",
    "get_type_description": "type_description_interfaces/srv/GetTypeDescription",
    "list_parameters": "rcl_interfaces/srv/ListParameters",
    "set_parameters": "rcl_interfaces/srv/SetParameters",
    "set_parameters_atomically": "rcl_interfaces/srv/SetParametersAtomically",
}


@pytest.mark.parametrize("layout", ["composed", "separate"])
def test_topic_node_and_service_verbs_on_the_live_graph(tmp_path: Path, layout: str) -> None:
    """The run is long enough for the commands on a loaded machine (300 s) and is stopped in
    order once every command has ended."""
    run = inspected_run(tmp_path, layout)
    results: dict[str, subprocess.CompletedProcess[str]] = {}

    def inspect(processes: dict) -> None:
        env = os.environ | {"ROS_DOMAIN_ID": str(run_domain(run))}

        def one(key: str) -> None:
            results[key] = servo_sil(COMMANDS[key], env)

        def worker() -> None:
            wait_for_event(run.run_dir, started, timeout=60)
            one("hz")  # alone: the other two probes' start-up would load the cores it rates on
            others = [threading.Thread(target=one, args=(key,)) for key in COMMANDS if key != "hz"]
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
    # (hz takes every waiting message per wake, so the probe keeps up beside two busy loops).
    assert 700.0 < rates[-1] < 1300.0
    nodes = [interfaces.SIMULATOR_NODE, interfaces.REFERENCE_NODE, "asmc_controller"]
    assert results["nodes"].stdout.splitlines() == sorted(f"/{n}" for n in nodes)
    simulator = f"/{interfaces.SIMULATOR_NODE}"
    lines = results["node info"].stdout.splitlines()
    sections = [i for i, line in enumerate(lines) if re.fullmatch(r"  [A-Z][A-Za-z ]+:", line)]
    assert lines[0] == simulator and [lines[i] for i in sections] == [
        "  Subscribers:", "  Publishers:", "  Service Servers:", "  Service Clients:",
        "  Action Servers:", "  Action Clients:",
    ]  # fmt: skip
    publishers = lines[sections[1] + 1 : sections[2]]
    assert f"    {interfaces.GraphNames().joint_states}: sensor_msgs/msg/JointState" in publishers
    assert "    /servo/asmc/effort_command: sensor_msgs/msg/JointState" in lines[1 : sections[1]]
    servers = lines[sections[2] + 1 : sections[3]]
    assert servers == [f"    {simulator}/{n}: {t}" for n, t in NODE_SERVICES.items()]
    assert lines[sections[3] + 1 :] == ["", "  Action Servers:", "", "  Action Clients:", ""]
    services = results["services"].stdout.splitlines()
    assert services == [f"/{node}/{n} [{t}]" for node in sorted(nodes)
                        for n, t in NODE_SERVICES.items()]  # fmt: skip
