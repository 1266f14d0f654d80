"""Two hosts on one machine: network namespaces joined by a veth pair (the multi-host test, bench).

Each :class:`NamespacePair` has unique names, addresses from 198.18.0.0/15 (RFC 2544, set aside
for network tests), loopback up in each namespace and nothing else: traffic can only go between
its two namespaces, never over the machine's own interfaces. :meth:`NamespacePair.close` (also
on ``with`` exit) stops what still runs in them, by PID, and deletes both namespaces (which
deletes the veth pair).

Controller and graph run as two ``servo-sil`` commands, one per namespace, each under
``timeout``; :func:`remote_controller_run` is the scenario of the test and the bench section.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from servo_sil.errors import SilError
from servo_sil.graph.run_folder import RunFolder

#: RFC 2544 benchmarking range: the only addresses the namespaces get.
TEST_NETWORK = ipaddress.ip_network("198.18.0.0/15")

#: Discovery ways of the multi-host scenario.
DISCOVERY_WAYS = ("multicast", "peers")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def unavailable_reason() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if shutil.which("timeout") is None:
        return "the `timeout` command (coreutils) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN)"
    probe = f"silprobe{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Host:
    """One namespace of the pair: its name, veth end and address."""

    namespace: str
    interface: str
    address: str


def netem_command(host: Host, delay_ms: float) -> list[str]:
    """``tc`` that gives the host's side of the veth a one-way delay of ``delay_ms``."""
    qdisc = ["qdisc", "replace", "dev", host.interface, "root", "netem", "delay"]
    return ["tc", "-n", host.namespace, *qdisc, f"{delay_ms:g}ms"]


def netem_unavailable_reason(pair: NamespacePair) -> str | None:
    """Why ``tc netem`` cannot delay the pair's veth (None: it can); tried on the link itself."""
    if shutil.which("tc") is None:
        return "the `tc` command (iproute2) is not installed"
    for host in (pair.a, pair.b):
        tried = subprocess.run(netem_command(host, 0.0), capture_output=True, text=True, timeout=30)
        if tried.returncode != 0:
            return f"tc netem: {tried.stderr.strip() or 'failed'}"
    return None


@dataclass
class NamespacePair:
    """Two namespaces ``a`` and ``b`` joined by a link (see the module docstring).

    ``delay_ms`` None: a plain veth pair. A number: that one-way delay in each direction, by
    ``tc netem`` on the veth where the kernel has it, else by the user-space
    :mod:`servo_sil.network.delayline` between two TAP devices (``link`` says which).
    """

    delay_ms: float | None = None
    #: Wall-time bound of the delay-line process, s.
    line_seconds: float = 1800.0
    a: Host = field(init=False)
    b: Host = field(init=False)
    link: str = field(default="", init=False)
    netem_reason: str | None = field(default=None, init=False)
    processes: list[subprocess.Popen[Any]] = field(default_factory=list, init=False)
    _logs: list[IO[Any]] = field(default_factory=list, init=False)
    _line: subprocess.Popen[str] | None = field(default=None, init=False)
    created: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        tag = secrets.token_hex(3)
        # A random /30 of 198.18.0.0/15: unique enough that two pairs never share addresses.
        block = secrets.randbelow(TEST_NETWORK.num_addresses // 4) * 4
        first = TEST_NETWORK.network_address + block
        self.a = Host(f"sil-{tag}-a", f"sil{tag}a", str(first + 1))
        self.b = Host(f"sil-{tag}-b", f"sil{tag}b", str(first + 2))

    # -- life cycle ---------------------------------------------------------------------------
    def create(self) -> NamespacePair:
        """Make both namespaces, the veth pair, addresses, loopback up."""
        if (reason := unavailable_reason()) is not None:
            raise SilError(f"cannot make network namespaces: {reason}")
        try:
            for host in (self.a, self.b):
                _ip("netns", "add", host.namespace)
                self.created = True
            self._veth()
            self.link = "veth"
            if self.delay_ms is not None:
                self.netem_reason = netem_unavailable_reason(self)
                if self.netem_reason is None:
                    self._netem(self.delay_ms)
                    self.link = f"veth, tc netem delay {self.delay_ms:g} ms each way"
                else:
                    _ip("-n", self.a.namespace, "link", "del", self.a.interface)
                    self._tap_line(self.delay_ms)
                    self.link = (
                        f"user-space delay line (servo_sil.network.delayline),"
                        f" {self.delay_ms:g} ms each way"
                    )
            for host in (self.a, self.b):
                _ip(
                    "-n", host.namespace, "addr", "add", f"{host.address}/30", "dev", host.interface
                )
                _ip("-n", host.namespace, "link", "set", "lo", "up")
                _ip("-n", host.namespace, "link", "set", host.interface, "up")
                # Multicast (DDS discovery) leaves by the veth: the namespaces have no other route.
                _ip("-n", host.namespace, "route", "add", "224.0.0.0/4", "dev", host.interface)
        except subprocess.CalledProcessError as error:
            self.close()
            raise SilError(f"could not set up the namespaces: {error.stderr.strip()}") from None
        return self

    def _veth(self) -> None:
        _ip("link", "add", self.a.interface, "type", "veth", "peer", "name", self.b.interface)
        for host in (self.a, self.b):
            _ip("link", "set", host.interface, "netns", host.namespace)

    def _netem(self, delay_ms: float) -> None:
        for host in (self.a, self.b):
            subprocess.run(
                netem_command(host, delay_ms),
                capture_output=True,
                text=True,
                timeout=30,
                check=True,
            )

    def _tap_line(self, delay_ms: float) -> None:
        self._line = subprocess.Popen(
            [
                "timeout",
                "-k",
                "5",
                f"{self.line_seconds:g}",
                sys.executable,
                "-m",
                "servo_sil.network.delayline",
                self.a.interface,
                self.b.interface,
                f"{delay_ms:g}",
                f"{self.line_seconds:g}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        assert self._line.stdout is not None
        first = self._line.stdout.readline().strip()
        if first != "ready":
            stop_process(self._line, grace=2.0)
            raise SilError(f"the delay line did not start: {first} {self._line.stdout.read()}")
        for host in (self.a, self.b):
            _ip("link", "set", host.interface, "netns", host.namespace)

    def __enter__(self) -> NamespacePair:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop what runs in the namespaces (by PID), then delete them."""
        for proc in self.processes:
            stop_process(proc, grace=5.0)
        for log in self._logs:
            log.close()
        for host in (self.a, self.b):
            listed = _ip("netns", "pids", host.namespace, check=False)
            for pid in listed.stdout.split():
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            _ip("netns", "del", host.namespace, check=False)
        if self._line is not None:
            stop_process(self._line, grace=2.0)
            if self._line.stdout is not None:
                self._line.stdout.close()
        self.created = False

    def exist(self) -> bool:
        """Both namespaces are listed by ``ip netns``."""
        names = _ip("netns", "list", check=False).stdout
        return self.a.namespace in names and self.b.namespace in names

    # -- link ---------------------------------------------------------------------------------
    def set_multicast(self, enabled: bool) -> None:
        """Multicast on the veth (off: only unicast discovery, e.g. static peers, can work)."""
        for host in (self.a, self.b):
            _ip(
                "-n",
                host.namespace,
                "link",
                "set",
                "dev",
                host.interface,
                "multicast",
                "on" if enabled else "off",
            )

    def counter(self, host: Host, name: str) -> int:
        """One statistics counter of ``host``'s end of the link (tx_bytes, rx_dropped, ...)."""
        out = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                host.namespace,
                "cat",
                f"/sys/class/net/{host.interface}/statistics/{name}",
            ],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
        return int(out.stdout.strip())

    def tx_bytes(self, host: Host) -> int:
        """Bytes sent on ``host``'s end of the link so far."""
        return self.counter(host, "tx_bytes")

    def dropped(self) -> int:
        """Frames dropped at either end of the link so far (both directions)."""
        return sum(
            self.counter(host, f"{way}_dropped")
            for host in (self.a, self.b)
            for way in ("rx", "tx")
        )

    # -- processes ----------------------------------------------------------------------------
    def start(
        self,
        host: Host,
        command: Sequence[str],
        seconds: float,
        env: dict[str, str],
        log: Path,
    ) -> subprocess.Popen[Any]:
        """Run ``command`` in ``host``'s namespace under ``timeout seconds``; output to ``log``."""
        log.parent.mkdir(parents=True, exist_ok=True)
        out = open(log, "w")  # noqa: SIM115 - closed in close()
        self._logs.append(out)
        proc = subprocess.Popen(
            [
                "ip",
                "netns",
                "exec",
                host.namespace,
                "timeout",
                "-k",
                "10",
                f"{seconds:g}",
                *command,
            ],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        self.processes.append(proc)
        return proc


def stop_process(proc: subprocess.Popen[Any], grace: float = 10.0) -> int | None:
    """SIGINT (``timeout`` passes it on), then SIGTERM, then SIGKILL; the exit status."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=grace)
    return proc.poll()


_ECHO = """
import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("0.0.0.0", PORT))
while True:
    data, peer = s.recvfrom(64)
    s.sendto(data, peer)
"""

_PING = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(1.0)
times = []
for _ in range(COUNT):
    start = time.perf_counter()
    s.sendto(b"x", (sys.argv[1], PORT))
    try:
        s.recv(64)
    except OSError:
        continue
    times.append(time.perf_counter() - start)
    time.sleep(0.002)
print(json.dumps(times))
"""


def udp_round_trip(pair: NamespacePair, count: int = 500, port: int = 9999) -> list[float]:
    """Round-trip times (s) of ``count`` 1-byte UDP datagrams from ``a`` to ``b`` and back: what
    the link itself costs, without DDS (lost ones are left out)."""
    echo = subprocess.Popen(
        [
            "ip",
            "netns",
            "exec",
            pair.b.namespace,
            "timeout",
            "120",
            sys.executable,
            "-c",
            _ECHO.replace("PORT", str(port)),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(0.5)
        ping = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                pair.a.namespace,
                "timeout",
                "120",
                sys.executable,
                "-c",
                _PING.replace("PORT", str(port)).replace("COUNT", str(count)),
                pair.b.address,
            ],
            capture_output=True,
            text=True,
            timeout=150,
        )
    finally:
        stop_process(echo, grace=2.0)
    if ping.returncode != 0:
        raise SilError(f"the UDP round-trip probe failed: {ping.stderr.strip()}")
    return [float(t) for t in json.loads(ping.stdout)]


@dataclass
class RemoteRun:
    """What one run with the controller in the other namespace left behind."""

    status: int | None
    output: str
    node_output: str
    run_dir: Path
    bag: Path
    #: Bytes the controller's namespace sent over the link during the run.
    veth_bytes: int
    #: Frames the link dropped during the run (both ends, both directions).
    link_dropped: int = 0

    @property
    def stats(self) -> dict[str, Any] | None:
        return RunFolder(self.run_dir).read_stats()

    def trace(self) -> dict[str, Any]:
        import numpy as np

        with np.load(RunFolder(self.run_dir).trace) as data:
            return {name: data[name] for name in data.files}


def remote_controller_run(
    pair: NamespacePair,
    root: Path,
    name: str,
    controller: str = "asmc",
    clock: str = "lockstep",
    duration: float = 2.0,
    way: str = "multicast",
    domain_id: int = 1,
    timeout: float = 240.0,
) -> RemoteRun:
    """The controller in namespace ``a`` (``servo-sil exec``), the rest of the graph in ``b``
    (``servo-sil run --external``), discovering each other by ``way``: ``multicast`` (SUBNET on
    the veth) or ``peers`` (``--peer``, with multicast switched off on the veth)."""
    if way not in DISCOVERY_WAYS:
        raise SilError(f"discovery way {way!r}: choose {' or '.join(DISCOVERY_WAYS)}")
    pair.set_multicast(way == "multicast")
    node = f"{controller}_controller"
    env = dict(os.environ)
    env.update(
        {
            "ROS_DOMAIN_ID": str(domain_id),
            "SERVO_SIL_RUNS_ROOT": str(root / "runs"),
            "SERVO_SIL_BAGS_ROOT": str(root / "bags"),
        }
    )
    # Separate hosts share no memory, but the namespaces share /dev/shm: the controller's host
    # uses UDP only, so every sample to or from it crosses the link, while the graph's own host
    # keeps shared memory between its nodes, as on a real workstation.
    node_env = env | {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    cli = [sys.executable, "-m", "servo_sil"]
    common = ["--domain-id", str(domain_id), "--clock", clock]

    def discovery(other: Host) -> list[str]:
        return ["--discovery-range", "SUBNET"] if way == "multicast" else ["--peer", other.address]

    sent_before, dropped_before = pair.tx_bytes(pair.a), pair.dropped()
    controller_proc = pair.start(
        pair.a,
        [*cli, "exec", node, "--name", f"{name}_node", *common, *discovery(pair.b)],
        timeout + 30,
        node_env,
        root / f"{name}_node.log",
    )
    run_log = root / f"{name}_run.log"
    graph = pair.start(
        pair.b,
        [
            *cli,
            "run",
            "--controller",
            controller,
            "--external",
            controller,
            "--name",
            name,
            "--duration",
            f"{duration:g}",
            *common,
            *discovery(pair.a),
        ],
        timeout,
        env,
        run_log,
    )
    status: int | None
    try:
        status = graph.wait(timeout=timeout + 20)
    except subprocess.TimeoutExpired:
        status = stop_process(graph)
    time.sleep(0.2)
    sent, dropped = pair.tx_bytes(pair.a) - sent_before, pair.dropped() - dropped_before
    stop_process(controller_proc)
    return RemoteRun(
        status=status,
        output=run_log.read_text(errors="replace"),
        node_output=(root / f"{name}_node.log").read_text(errors="replace"),
        run_dir=root / "runs" / name,
        bag=root / "bags" / name,
        veth_bytes=sent,
        link_dropped=dropped,
    )
