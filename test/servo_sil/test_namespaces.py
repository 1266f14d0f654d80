"""Two graphs under different namespaces on one ROS_DOMAIN_ID run side by side without seeing
each other (``servo-sil run --namespace``): each bag holds its own graph only, each equals the
offline run bit for bit, no foreign-graph failure."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_control.registry import make_controller
from servo_sil.analysis.runs import load_run
from servo_sil.bag.reader import BagReader
from servo_sil.graph.collect import recording_accounting
from servo_sil.graph.run_folder import RunFolder
from servo_sil.interfaces import GraphNames, run_topics
from servo_sim.parameters import load_plant, load_simulation
from servo_sim.simulation import simulate

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

COMPARED = ("t", "x", "v", "x_ref", "v_ref", "e1", "e2", "s", "u", "K")
#: (namespace, controller, case, duration): the first runs long enough to overlap the second.
GRAPHS = (("/robot1", "asmc", "nominal", 40.0), ("/lab/robot2", "dsmc", "perturbed", 2.0))


def start_run(tmp_path: Path, env: dict[str, str], namespace: str, *options: str) -> Any:
    name = namespace.strip("/").replace("/", "_")
    command = [sys.executable, "-m", "servo_sil", "run", "--namespace", namespace, *options]
    command += ["--clock", "lockstep", "--layout", "composed", "--name", name]
    command += ["--bag", str(tmp_path / "bags" / name)]
    log = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed below
    popen = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    return name, popen, log


def wait_until_stepping(run_dir: Path, popen: Any, timeout: float = 120.0) -> None:
    """Until the run in ``run_dir`` has started stepping (or its process ended)."""
    deadline = time.monotonic() + timeout
    while not RunFolder(run_dir).started() and popen.poll() is None:
        assert time.monotonic() < deadline, f"{run_dir.name} did not start stepping"
        time.sleep(0.05)


def test_two_namespaced_graphs_share_a_domain_without_seeing_each_other(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    env = {**ros_env, "SERVO_SIL_RUNS_ROOT": str(tmp_path / "runs")}
    domain = env["ROS_DOMAIN_ID"]
    started = []
    try:
        for namespace, controller, case, duration in GRAPHS:
            if started:  # the second graph starts while the first steps (a loaded machine)
                wait_until_stepping(tmp_path / "runs" / started[0][0], started[0][1])
            started.append(
                start_run(
                    tmp_path, env, namespace, "--controller", controller, "--case", case,
                    "--duration", str(duration), "--domain-id", domain,
                )
            )  # fmt: skip
        for _, popen, _ in started:
            popen.wait(timeout=240)
    finally:
        for _, popen, log in started:
            if popen.poll() is None:
                popen.kill()
                popen.wait()
            log.close()
    intervals = []
    for (namespace, controller, case, duration), (name, popen, _) in zip(
        GRAPHS, started, strict=True
    ):
        output = (tmp_path / f"{name}.log").read_text()
        assert popen.returncode == 0, output
        assert f"ROS_DOMAIN_ID={domain}, namespace {namespace}" in output
        assert "FAILED" not in output and "another graph" not in output, output
        names = GraphNames(namespace)
        bag = tmp_path / "bags" / name
        with BagReader(bag) as reader:  # its own graph's topics, nothing else
            assert set(reader.topics) == set(run_topics([controller], namespace))
        run_dir = tmp_path / "runs" / name
        accounting, _, finished = recording_accounting(run_dir, bag, names)
        assert finished
        assert accounting and all(p == r for p, r in accounting.values()), accounting
        settings = load_simulation({"duration": duration})
        offline = simulate(
            make_controller(controller, settings.control_period), load_plant(case), settings
        )
        recorded = load_run(bag)
        assert recorded.metadata["namespace"] == namespace
        assert len(recorded.log) == len(offline) and recorded.incomplete_samples == 0
        for column in COMPARED:
            np.testing.assert_array_equal(recorded.log[column], offline[column], err_msg=column)
        stats = json.loads(RunFolder(run_dir).stats.read_text())
        start = float(stats["first_step_wall_time"])
        intervals.append((start, start + float(stats["wall_seconds"])))
    (a0, a1), (b0, b1) = intervals
    assert a0 < b1 and b0 < a1, f"the two graphs did not step at the same time: {intervals}"


def test_a_second_run_under_the_same_namespace_and_domain_is_refused(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    from servo_sil.errors import SilError
    from servo_sil.graph.processes import reserve_domain
    from servo_sil.locks import DomainInUseError, DomainLock

    domain = int(ros_env["ROS_DOMAIN_ID"])
    folder = tmp_path / "locks"
    with DomainLock(domain, folder, "/robot1").acquire("first"):
        other = DomainLock(domain, folder, "/robot2").acquire("second")  # another namespace
        other.release()
        with pytest.raises(DomainInUseError):
            DomainLock(domain, folder, "/robot1").acquire("third")
    assert os.path.exists(folder / f"domain-{domain}~robot1.lock")
    with reserve_domain(domain, "one", "/robot1"):
        with pytest.raises(SilError, match=rf"ROS_DOMAIN_ID={domain} \(namespace /robot1\) is in"):
            reserve_domain(domain, "two", "/robot1")
        reserve_domain(domain, "three", "/robot2").release()
