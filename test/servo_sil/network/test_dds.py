"""Loopback by default (every socket of a live run), the multi-host options, external nodes."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from servo_sil.cli.run import nodes_table
from servo_sil.errors import SilError
from servo_sil.graph.launch import launch
from servo_sil.graph.processes import ros_environment
from servo_sil.graph.spec import GraphRun, resolve
from servo_sil.network.dds import (
    PEERS_ENV,
    PROFILE_ENV,
    RANGE_ENV,
    SEND_ONLY,
    STRICT_LOOPBACK_ENV,
    Discovery,
    SocketInfo,
    _address,
    ensure_loopback,
    network_banner,
    process_sockets,
    profiles_file,
    rtps_ports,
    socket_cell,
    socket_role,
    strict_loopback,
)

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO / "test" / "servo_sil"))
from banner_check import assert_banner_agrees  # noqa: E402
from run_events import progress_at, wait_for_event  # noqa: E402

# -- settings -------------------------------------------------------------------------------------


def test_default_is_loopback_only_through_the_profile() -> None:
    env = Discovery().apply({"ROS_STATIC_PEERS": "10.0.0.1", "ROS_LOCALHOST_ONLY": "1"})
    assert env[RANGE_ENV] == "LOCALHOST"  # the machine rule; the profile narrows the rest
    strict = Discovery().apply({STRICT_LOOPBACK_ENV: "1"})
    assert strict[RANGE_ENV] == "SYSTEM_DEFAULT"  # rmw_fastrtps then leaves transports to the XML
    assert all(env[name] == str(profiles_file()) for name in PROFILE_ENV)
    assert PEERS_ENV not in env and "ROS_LOCALHOST_ONLY" not in env
    assert Discovery().warning() is None
    text = profiles_file().read_text()
    assert "<interfaceWhiteList>" in text and "127.0.0.1" in text


def test_multi_host_options_open_the_graph_and_say_so() -> None:
    subnet = Discovery.from_options("SUBNET")
    env = subnet.apply({})
    assert env[RANGE_ENV] == "SUBNET" and PEERS_ENV not in env
    network = Path(env[PROFILE_ENV[0]])
    assert network != profiles_file()
    text = network.read_text()
    assert "participant" not in text and "interfaceWhiteList" not in text
    assert "heartbeatPeriod" in text and 'xmlns="http://www.eprosima.com' in text
    assert "reachable from other hosts" in subnet.warning()
    peers = Discovery.from_options(None, ["198.18.0.2", "board.local"])
    env = peers.apply({})
    assert env[RANGE_ENV] == "SUBNET" and env[PEERS_ENV] == "198.18.0.2;board.local"
    assert "198.18.0.2" in peers.warning()
    localhost_peer = Discovery.from_options("LOCALHOST", ["198.18.0.2"]).apply({})
    assert localhost_peer[RANGE_ENV] == "LOCALHOST"  # Jazzy: loopback discovery plus that peer


def table_of(sockets: dict[str, list[SocketInfo]]) -> str:
    rows = "\n".join(
        f"| {name} | this host | {socket_cell(found)} |" for name, found in sockets.items()
    )
    return f"| node | ran on | UDP/TCP sockets |\n|---|---|---|\n{rows}"


def roled(domain: int, *texts: str) -> list[SocketInfo]:
    """Sockets from ``udp 0.0.0.0:7400``-style texts, with their roles."""
    found = []
    for text in texts:
        protocol, rest = text.split()
        address, port = rest.rsplit(":", 1)
        state = "0A" if protocol.startswith("tcp") and port != "55000" else "01"
        info = SocketInfo(protocol, address, int(port), "", state if "tcp" in protocol else "")
        found.append(dataclasses.replace(info, role=socket_role(info, domain)))
    return found


@pytest.mark.parametrize(
    ("mode", "sockets", "says"),
    [
        ("LOCALHOST", ["udp 127.0.0.1:7000", "udp 127.0.0.1:17660", "udp 0.0.0.0:43126",
                       "udp 192.0.2.2:50952"], "2 send-only UDP sockets beyond loopback"),
        ("SYSTEM_DEFAULT", ["udp 127.0.0.1:7004", "udp 127.0.0.1:17660"],
         "all 2 sockets in 1 process"),
        ("SUBNET", ["udp 0.0.0.0:17650", "udp 0.0.0.0:17651", "udp 198.18.0.2:17660",
                    "udp 0.0.0.0:43126"], "3 sockets beyond loopback that receive"),
        ("SUBNET", ["tcp 0.0.0.0:7410", "tcp 198.18.0.2:55000", "udp 127.0.0.1:17660"],
         "2 sockets beyond loopback that receive: tcp 0.0.0.0:7410 (listening), tcp"),
    ],
)  # fmt: skip
def test_the_network_line_is_derived_from_the_socket_table(mode, sockets, says) -> None:
    domain = 41  # RTPS ports 17650 (discovery multicast), 17651, 17660 + 2p, 17661 + 2p
    assert {17650, 17651, 17660, 17661, 17662} <= rtps_ports(domain)
    table = {"a": roled(domain, *sockets)}
    banner = network_banner(table, mode)
    assert says in banner, banner
    assert assert_banner_agrees(f"{banner}\n{table_of(table)}") == banner
    assert ("rmw_fastrtps" in banner) == (mode == "LOCALHOST" and "send-only" in banner)
    assert ("nothing listens beyond loopback" in banner) == ("receive" not in banner and
                                                            "all " not in banner)  # fmt: skip


def test_bad_peer_and_range_are_refused() -> None:
    with pytest.raises(SilError, match="host name or an IP"):
        Discovery.from_options(None, ["a host;rm"])
    with pytest.raises(SilError, match="choose one of"):
        Discovery("EVERYWHERE")


def test_ensure_loopback_keeps_a_chosen_wider_range() -> None:
    env = {RANGE_ENV: "LOCALHOST"}
    ensure_loopback(env)
    assert env[RANGE_ENV] == "LOCALHOST" and env[PROFILE_ENV[0]] == str(profiles_file())
    env = {RANGE_ENV: "LOCALHOST", STRICT_LOOPBACK_ENV: "1"}
    ensure_loopback(env)
    assert env[RANGE_ENV] == "SYSTEM_DEFAULT"
    env = {RANGE_ENV: "SUBNET"}
    ensure_loopback(env)
    assert env == {RANGE_ENV: "SUBNET"}


def test_proc_addresses() -> None:
    assert _address("0100007F") == "127.0.0.1"
    assert _address("0200000A") == "10.0.0.2"
    assert _address("00000000000000000000000001000000") == "::1"
    assert SocketInfo("udp6", "::ffff:127.0.0.1", 1).loopback
    assert not SocketInfo("udp", "0.0.0.0", 1).loopback
    assert not SocketInfo("udp", "192.0.2.2", 1).loopback


def test_process_sockets_reads_a_socket_of_this_process() -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        assert SocketInfo("udp", "127.0.0.1", port) in process_sockets(os.getpid())


# -- live runs ------------------------------------------------------------------------------------


def non_loopback_interface() -> bool:
    return any(name != "lo" for name in os.listdir("/sys/class/net"))


def at_progress(run_dir: Path, percent: int, action: Callable[[], None]) -> None:
    """Run ``action`` in a thread once the simulator reports ``percent`` progress (within 90 s)."""

    def worker() -> None:
        if wait_for_event(run_dir, progress_at(percent), timeout=90) is not None:
            action()

    threading.Thread(target=worker, daemon=True).start()


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_every_socket_of_a_live_run_is_on_loopback(tmp_path: Path) -> None:
    """Under LOCALHOST (these machines' rule) rmw_fastrtps adds one UDPv4 transport with no
    allow-list: one socket on 0.0.0.0 and at most one on an external address per process; the
    profile keeps every other socket on loopback (SIL_STRICT_LOOPBACK=1 removes those two)."""
    run = GraphRun(
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
        duration=3.0,
        clock_mode="realtime",
        name="lo",
    )
    seen: dict[str, list[SocketInfo]] = {}

    def read_sockets(processes: dict) -> None:
        def read() -> None:
            for name, proc in processes.items():
                seen[name] = process_sockets(proc.pid)

        at_progress(run.run_dir, 30, read)

    said: list[str] = []

    def say(line: str) -> None:
        print(line)
        said.append(line)

    outcome = launch(run, say=say, on_started=read_sockets)
    assert outcome.status == 0, outcome.failures
    assert len(seen) >= 2, seen  # every process of the run, in either layout
    domain = int(re.search(r"ROS_DOMAIN_ID=(\d+)", said[0]).group(1))
    for name, sockets in seen.items():
        assert any(s.protocol == "udp" for s in sockets), f"{name}: no DDS socket read"
        beyond = [s for s in sockets if not s.loopback]
        if strict_loopback():
            assert beyond == [], name
        else:
            wildcard = [s for s in beyond if s.address == "0.0.0.0"]
            assert len(wildcard) <= 1 and len(beyond) - len(wildcard) <= 1, [str(s) for s in beyond]
            # Neither is a port DDS receives on: both are rmw_fastrtps's send sockets.
            assert {socket_role(s, domain) for s in beyond} <= {SEND_ONLY}, [str(s) for s in beyond]
    # The run read them too; its network line says what the node table shows.
    assert outcome.sockets is not None and outcome.sockets
    banner = assert_banner_agrees("\n".join([*said, nodes_table(outcome)]))
    assert "loopback only" not in said[0]
    if not strict_loopback() and any(not s.loopback for f in seen.values() for s in f):
        assert "send-only UDP sockets beyond loopback" in banner and "rmw_fastrtps" in banner
        assert banner.endswith("nothing listens beyond loopback")


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_plain_localhost_range_would_not_be_enough(tmp_path: Path) -> None:
    """What the profile fixes: rmw_fastrtps's own LOCALHOST setting binds 0.0.0.0 sockets."""
    if not non_loopback_interface():
        pytest.skip("this host has only loopback: nothing to tell apart")
    env = os.environ | {RANGE_ENV: "LOCALHOST"}
    for name in PROFILE_ENV:
        env.pop(name, None)
    code = "import rclpy, time; rclpy.init(); n = rclpy.create_node('probe'); time.sleep(30)"
    probe = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        deadline = time.monotonic() + 30
        sockets: list[SocketInfo] = []
        while time.monotonic() < deadline and len(sockets) < 3:
            time.sleep(0.2)
            sockets = process_sockets(probe.pid)
    finally:
        probe.kill()
        probe.wait()
    assert sockets, "the probe opened no socket"
    assert any(not s.loopback for s in sockets), [str(s) for s in sockets]


def node_process(tmp_path: Path, domain_id: int, *options: str) -> subprocess.Popen[str]:
    """``servo-sil exec asmc_controller`` on this host (loopback), output to a log file."""
    command = [
        sys.executable,
        "-m",
        "servo_sil",
        "exec",
        "asmc_controller",
        "--domain-id",
        str(domain_id),
        *options,
    ]
    env = ros_environment(domain_id) | {"SERVO_SIL_RUNS_ROOT": str(tmp_path / "node_runs")}
    log = open(tmp_path / "node.log", "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_external_controller_joins_and_its_death_is_reported(tmp_path: Path) -> None:
    domain_id = int(os.environ["ROS_DOMAIN_ID"])
    node = node_process(tmp_path, domain_id)
    try:
        run = GraphRun(
            runs_root=tmp_path / "runs",
            bags_root=tmp_path / "bags",
            duration=2.0,
            name="ext",
            external=("asmc",),
            domain_id=domain_id,
        )

        def kill_midway(processes: dict) -> None:
            # Late in the run: in lockstep each step without it waits command_timeout (50 ms).
            at_progress(run.run_dir, 90, lambda: os.kill(node.pid, signal.SIGKILL))

        outcome = launch(run, say=print, on_started=kill_midway)
    finally:
        stop(node)
    assert "asmc_controller" not in json.loads((outcome.run_dir / "pids.json").read_text())
    assert outcome.nodes["asmc_controller"].startswith("external")
    assert all(
        place.startswith("this host")
        for node, place in outcome.nodes.items()
        if node != "asmc_controller"
    )
    stats = outcome.stats
    assert stats is not None and stats["steps"] == 2000  # the run went on: the watchdog
    assert stats["watchdog_steps"] > 0 and stats["commands_on_time"] >= 1000
    assert outcome.status == 1
    assert any(
        "external node asmc_controller stopped answering in time" in f for f in outcome.failures
    )
    settings = json.loads((outcome.run_dir / "settings.json").read_text())
    assert settings["external"] == ["asmc"] and settings["network"]["loopback_only"]


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_missing_external_controller_is_named(tmp_path: Path) -> None:
    run = GraphRun(
        runs_root=tmp_path / "runs",
        bags_root=tmp_path / "bags",
        duration=0.5,
        external=("asmc",),
        overrides={"startup_timeout": 2.0},
        record=False,
    )
    outcome = launch(run, say=print)
    assert outcome.status != 0 and outcome.stats is None
    assert outcome.failures[0].startswith("external node asmc_controller did not join")


def test_external_run_prints_an_exec_command_line_the_cli_accepts(tmp_path: Path) -> None:
    from servo_sil.cli import build_parser
    from servo_sil.graph.externals import external_instructions
    from servo_sil.graph.spec import resolve

    run = GraphRun(runs_root=tmp_path, external=("asmc",), case="perturbed", clock_mode="realtime")
    lines = external_instructions(resolve(run), 42)
    words = lines[1].split()
    assert words[:5] == ["servo-sil", "exec", "asmc_controller", "--domain-id", "42"], lines
    args = build_parser("exec").parse_args(words[1:])
    assert (args.executable, args.domain_id, args.case, args.clock) == (
        "asmc_controller", 42, "perturbed", "realtime"
    )  # fmt: skip


def test_external_must_be_a_controller_of_the_run(tmp_path: Path) -> None:
    with pytest.raises(SilError, match="not a controller of this run"):
        resolve(GraphRun(runs_root=tmp_path, external=("smc",)))


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_exec_command_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    node = node_process(tmp_path, int(os.environ["ROS_DOMAIN_ID"]), "--set", "band_width=0.05")
    log = tmp_path / "node.log"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "ready" not in log.read_text():
            time.sleep(0.05)
        assert "band_width=0.05" in log.read_text()
        assert stop(node, signal.SIGTERM) == 0, log.read_text()
    finally:
        stop(node, signal.SIGKILL)
    assert "Traceback" not in log.read_text()


def test_exec_command_without_domain_is_an_error(tmp_path: Path) -> None:
    env = os.environ.copy()
    env.pop("ROS_DOMAIN_ID", None)
    result = subprocess.run(
        [sys.executable, "-m", "servo_sil", "exec", "asmc_controller"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "--domain-id" in result.stderr


def test_exec_dry_run_prints_the_run_parameters(tmp_path: Path) -> None:
    env = os.environ | {"SERVO_SIL_RUNS_ROOT": str(tmp_path)}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "servo_sil",
            "exec",
            "dsmc_controller",
            "--domain-id",
            "7",
            "--clock",
            "realtime",
            "--peer",
            "198.18.0.1",
            "--dry-run",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    out = result.stdout.splitlines()
    assert out[1].startswith("WARNING: the graph is reachable from other hosts")
    assert "servo_control.nodes.dsmc" in out[2] and "launch_params.yaml" in out[2]
    path = next(tmp_path.glob("node_dsmc_controller_*/launch_params.yaml"))
    params = yaml.safe_load(path.read_text())["/dsmc_controller"]["ros__parameters"]
    assert params["state_queue_depth"] == 1  # what `run --clock realtime` gives a controller
    assert params["surface_slope"] == 10.0 and params["control_period"] == 1e-3  # its whole law
