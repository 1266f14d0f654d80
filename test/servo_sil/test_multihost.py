"""Two hosts in network namespaces: the controller in one (``servo-sil exec``), the rest of the
graph in the other (``servo-sil run --external``), over a veth pair with 198.18.0.0/15 addresses.

Skips, with its reason, where namespaces cannot be made (no root, no CAP_NET_ADMIN, no iproute2).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from servo_control.registry import make_controller
from servo_sil.analysis.runs import load_run
from servo_sil.network.dds import STRICT_LOOPBACK_ENV, SocketInfo, process_sockets
from servo_sil.network.netns import (
    Host,
    NamespacePair,
    remote_controller_run,
    udp_round_trip,
    unavailable_reason,
)
from servo_sim.parameters import load_plant, load_simulation
from servo_sim.simulation import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from banner_check import assert_banner_agrees
from run_events import events_of, progress_at

pytestmark = [pytest.mark.ros, pytest.mark.timeout(600)]

#: Columns a recorded run shares with the offline one.
COMPARED = ("t", "x", "v", "x_ref", "v_ref", "e1", "e2", "s", "u", "K")


@pytest.fixture
def pair() -> Iterator[NamespacePair]:
    reason = unavailable_reason()
    if reason is not None:
        print(f"skipping the two-host test: {reason}")
        pytest.skip(reason)
    namespaces = NamespacePair().create()
    try:
        yield namespaces
    finally:
        namespaces.close()
        assert not namespaces.exist(), "the test's namespaces were left behind"


def domain_id() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])


@pytest.mark.parametrize("way", ["multicast", "peers"])
def test_controller_on_another_host(pair: NamespacePair, tmp_path: Path, way: str) -> None:
    lockstep = remote_controller_run(
        pair, tmp_path, f"lockstep_{way}", duration=2.0, way=way, domain_id=domain_id()
    )
    print(lockstep.output)
    assert lockstep.status == 0, lockstep.output + lockstep.node_output
    assert "WARNING: the graph is reachable from other hosts" in lockstep.output
    assert "WARNING: the graph is reachable from other hosts" in lockstep.node_output
    # Beyond loopback the graph receives (discovery and data on the veth): the network line
    # says so, as the node table shows it.
    assert "sockets beyond loopback that receive" in assert_banner_agrees(lockstep.output)
    assert any(
        line.startswith("| asmc_controller ") and "| external" in line
        for line in lockstep.output.splitlines()
    )
    # Every command crossed the veth (no shared memory between the namespaces).
    assert lockstep.veth_bytes > 2000 * 80, lockstep.veth_bytes

    settings = load_simulation({"duration": 2.0})
    offline = simulate(
        make_controller("asmc", settings.control_period), load_plant("nominal"), settings
    )
    trace = lockstep.trace()
    assert len(trace["t"]) == len(offline) == 2000
    for name in ("x", "v", "u"):
        np.testing.assert_array_equal(trace[name], offline[name])  # bit for bit
    assert set(trace["source"]) == {"asmc"}
    recorded = load_run(lockstep.bag)
    assert len(recorded.log) == 2000 and recorded.incomplete_samples == 0, recorded.missing
    for name in COMPARED:
        np.testing.assert_array_equal(recorded.log[name], offline[name], err_msg=name)

    realtime = remote_controller_run(
        pair,
        tmp_path,
        f"realtime_{way}",
        clock="realtime",
        duration=5.0,
        way=way,
        domain_id=domain_id(),
    )
    print(realtime.output)
    assert realtime.status == 0, realtime.output + realtime.node_output
    stats = realtime.stats
    assert stats is not None and stats["samples_published"] == 5000
    latency = stats["command_latency_s"]
    print(
        f"{way}, real time 5 s: {stats['samples_published']} samples,"
        f" {stats['commands_on_time']} commands on time, {stats['commands_late']} late,"
        f" {stats['commands_missing']} missing; command latency p50 {1e3 * latency['p50']:.3f}"
        f" / p99 {1e3 * latency['p99']:.3f} / max {1e3 * latency['max']:.3f} ms"
    )
    assert stats["commands_on_time"] + stats["commands_late"] + stats["commands_missing"] >= 5000
    assert latency["count"] > 0 and stats["commands_on_time"] > 0
    assert load_run(realtime.bag).missing["/joint_states"] == 0


def test_nothing_joins_without_discovery_beyond_loopback(
    pair: NamespacePair, tmp_path: Path
) -> None:
    """The default stays on loopback even between namespaces: the external never joins."""
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain_id()),
        SERVO_SIL_RUNS_ROOT=str(tmp_path / "runs"),
        FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
    )
    cli = [sys.executable, "-m", "servo_sil"]
    node = pair.start(
        pair.a,
        [*cli, "exec", "asmc_controller", "--domain-id", str(domain_id())],
        120,
        env,
        tmp_path / "node.log",
    )
    run = pair.start(
        pair.b,
        [
            *cli,
            "run",
            "--external",
            "asmc",
            "--no-bag",
            "--domain-id",
            str(domain_id()),
            "--duration",
            "0.5",
            "--set",
            "startup_timeout=4.0",
        ],
        120,
        env,
        tmp_path / "run.log",
    )
    try:
        status = run.wait(timeout=150)
    except subprocess.TimeoutExpired:
        status = None
    output = (tmp_path / "run.log").read_text()
    assert status == 1, output
    assert "external node asmc_controller did not join" in output
    assert "WARNING" not in output
    assert node.poll() is None  # still waiting, alone on its loopback


def test_a_delayed_link_delays(tmp_path: Path) -> None:
    """The bench's link delay (netem, else the user-space delay line) really delays: the UDP
    round trip grows by at least twice the one-way delay."""
    if (reason := unavailable_reason()) is not None:
        pytest.skip(reason)
    with NamespacePair() as plain:
        base = float(np.median(udp_round_trip(plain, count=200)))
    with NamespacePair(delay_ms=0.5) as delayed:
        assert delayed.link
        slow = float(np.median(udp_round_trip(delayed, count=200)))
        print(f"{delayed.link}: UDP round trip p50 {1e3 * slow:.3f} ms (veth {1e3 * base:.3f})")
    assert not delayed.exist()
    assert slow >= base + 2 * 0.5e-3


def run_sockets(run_dir: Path) -> dict[str, list[SocketInfo]]:
    """UDP/TCP sockets of every node process of a live run (its ``pids.json``), by node."""
    pids = json.loads((run_dir / "pids.json").read_text())
    return {name: process_sockets(pid) for name, pid in pids.items()}


def test_strict_loopback_binds_every_socket_to_loopback(
    pair: NamespacePair, tmp_path: Path
) -> None:
    """``SIL_STRICT_LOOPBACK=1`` (SYSTEM_DEFAULT + the loopback profile: allowed here, in the
    test's own namespaces) binds every socket of every node to 127.0.0.1, though the namespace
    has an interface beyond loopback (the veth, 198.18.x.x). The default (LOCALHOST + profile),
    run at the same time in the other namespace, shows what it removes: rmw_fastrtps's own UDPv4
    transport's sockets on 0.0.0.0 and on the veth's address (docs/network.md)."""
    runs: dict[str, tuple[Host, subprocess.Popen[bytes], Path]] = {}  # host, launcher, run
    for name, host, extra in (
        ("strict", pair.a, {STRICT_LOOPBACK_ENV: "1"}),
        ("default", pair.b, {}),
    ):
        env = dict(
            os.environ,
            **extra,
            SERVO_SIL_RUNS_ROOT=str(tmp_path / name / "runs"),
            SERVO_SIL_BAGS_ROOT=str(tmp_path / name / "bags"),
        )
        if not extra:
            env.pop(STRICT_LOOPBACK_ENV, None)
        # A free domain each (the per-domain lock is machine-wide, namespaces or not): without
        # the suite's ROS_DOMAIN_ID, which `run` would take for both.
        env.pop("ROS_DOMAIN_ID", None)
        command = [
            sys.executable,
            "-m",
            "servo_sil",
            "run",
            "--clock",
            "realtime",
            "--duration",
            "10",
            "--layout",
            "separate",
            "--name",
            name,
        ]
        proc = pair.start(host, command, 180, env, tmp_path / f"{name}.log")
        runs[name] = (host, proc, tmp_path / name / "runs" / name)
    seen: dict[str, dict[str, list[SocketInfo]]] = {}
    deadline = time.monotonic() + 150
    while len(seen) < len(runs) and time.monotonic() < deadline:
        if any(runs[name][1].poll() is not None for name in set(runs) - set(seen)):
            break  # a run ended before 10 %: its status and output are asserted below
        for name, (_host, _proc, run_dir) in runs.items():
            reached = any(progress_at(10)(event) for event in events_of(run_dir))
            if name not in seen and reached:
                seen[name] = run_sockets(run_dir)
        time.sleep(0.05)
    for name, (_host, proc, _log) in runs.items():
        assert proc.wait(timeout=120) == 0, (tmp_path / f"{name}.log").read_text()
    assert set(seen) == set(runs), "a run never reached 10 %"
    for name, found in seen.items():
        for node, sockets in found.items():
            print(f"{name}: {node}: {', '.join(map(str, sockets))}")
    assert len(seen["strict"]) == 4, seen  # simulator, reference, controller, recorder
    for node, sockets in seen["strict"].items():
        assert any(s.protocol == "udp" for s in sockets), f"{node}: no DDS socket read"
        assert [str(s) for s in sockets if not s.loopback] == [], node
    beyond = {s.address for sockets in seen["default"].values() for s in sockets if not s.loopback}
    assert beyond == {"0.0.0.0", pair.b.address}, beyond
    output = (tmp_path / "strict.log").read_text()
    assert "WARNING" not in output and "all on loopback" in output
    assert "on loopback; nothing beyond it" in assert_banner_agrees(output)
    default = assert_banner_agrees((tmp_path / "default.log").read_text())
    assert "send-only UDP sockets beyond loopback" in default and "rmw_fastrtps" in default
    assert default.endswith("nothing listens beyond loopback")
