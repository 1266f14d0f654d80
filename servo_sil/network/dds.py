"""Where the graph's DDS traffic may go: loopback only by default, other hosts only on request.

Jazzy's ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` only confines *discovery*: rmw_fastrtps then
replaces the transports with shared memory plus a UDPv4 transport that has no interface
allow-list, so every participant still opens a socket bound to ``0.0.0.0`` and one bound to an
external address (measured: docs/network.md). The graph's default is ``LOCALHOST`` all the same:
these machines' rule is that every process creating an rclpy context runs with it. The Fast DDS
profile in ``config/fastdds_profiles.xml`` (shared memory plus UDPv4 on 127.0.0.1, unicast
discovery to 127.0.0.1, no multicast) narrows what it can under that setting; the two sockets rmw
adds stay. ``SIL_STRICT_LOOPBACK=1`` (for machines without that rule, e.g. a full Jazzy install)
runs the graph with ``SYSTEM_DEFAULT`` instead, so that rmw_fastrtps leaves the transports to the
profile and every socket is bound to loopback (the socket test checks both).

The multi-host options lift that explicitly: ``--discovery-range SUBNET`` (multicast discovery on
every interface) and ``--peer HOST`` (Jazzy's ``ROS_STATIC_PEERS``, unicast discovery of named
hosts, for networks without multicast). Both use a copy of the profile without its participant
part, and :meth:`Discovery.warning` says that the graph can be reached from other hosts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import ipaddress
import os
import re
import socket
import struct
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, MutableMapping
from dataclasses import dataclass
from pathlib import Path

from servo_sil.errors import SilError
from servo_sim.parameters import config_dir

#: Fast DDS profile of the graph's nodes, in config/ (writer heartbeat, loopback participant).
FASTDDS_PROFILES = "fastdds_profiles.xml"
FASTDDS_NAMESPACE = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"
#: Both names Fast DDS 2.x reads the profile file from.
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")

RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PEERS_ENV = "ROS_STATIC_PEERS"
#: Settings that would change discovery behind our back (ROS 1-era localhost flag, Fast DDS
#: discovery server): dropped so the options below are the whole story.
FOREIGN_DISCOVERY_ENV = ("ROS_LOCALHOST_ONLY", "ROS_DISCOVERY_SERVER")

LOOPBACK = "LOCALHOST"
#: ``1``: the strict loopback setting (``SYSTEM_DEFAULT`` + the loopback profile), see above.
STRICT_LOOPBACK_ENV = "SIL_STRICT_LOOPBACK"


def strict_loopback(env: Mapping[str, str] | None = None) -> bool:
    """Whether ``SIL_STRICT_LOOPBACK=1`` asks for every socket on loopback (see the module)."""
    return (os.environ if env is None else env).get(STRICT_LOOPBACK_ENV, "") == "1"


#: Values of ``--discovery-range`` (Jazzy's names).
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")

_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.\-]{0,252})")


def profiles_file() -> Path:
    """The graph's Fast DDS profile file in ``config/``."""
    return config_dir() / FASTDDS_PROFILES


def network_profiles_file(source: Path | None = None) -> Path:
    """The profile file without its participant profiles: Fast DDS's own transports and
    discovery (every interface), the writer settings kept.

    Written once per content into the temporary folder (the content's hash names it).
    """
    source = source or profiles_file()
    ET.register_namespace("", FASTDDS_NAMESPACE)
    tree = ET.parse(source)
    root = tree.getroot()
    for tag in ("participant", "transport_descriptors"):
        for element in root.findall(f"{{{FASTDDS_NAMESPACE}}}{tag}"):
            root.remove(element)
    text = ET.tostring(root, encoding="unicode", xml_declaration=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"servo_sil_fastdds_network_{digest}.xml"
    if not path.is_file() or path.read_text() != text:
        partial = path.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(text)
        partial.replace(path)
    return path


def check_peer(host: str) -> str:
    """A ``--peer`` value: a host name or an IPv4/IPv6 address (no port: DDS derives them)."""
    host = host.strip()
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not _HOST.fullmatch(host) or ".." in host:
        raise SilError(
            f"--peer {host!r}: give a host name or an IP address (e.g. 192.168.1.20 or board.local)"
        )
    return host


@dataclass(frozen=True)
class Discovery:
    """How far the graph's participants look for each other.

    Attributes
    ----------
    range : str
        ``LOCALHOST`` (default: loopback only, strictly), ``SUBNET`` (multicast discovery on
        every interface) or ``SYSTEM_DEFAULT`` (Fast DDS's defaults).
    peers : tuple of str
        Hosts discovered by unicast (``ROS_STATIC_PEERS``). Peers with the default range open
        the graph on ``SUBNET``, Jazzy's default range, since peers are other hosts.
    """

    range: str = LOOPBACK
    peers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.range not in DISCOVERY_RANGES:
            raise SilError(
                f"discovery range {self.range!r}: choose one of {', '.join(DISCOVERY_RANGES)}"
            )
        object.__setattr__(self, "peers", tuple(check_peer(p) for p in self.peers))

    @classmethod
    def from_options(cls, discovery_range: str | None, peers: Iterable[str] = ()) -> Discovery:
        """From ``--discovery-range`` (None: not given) and ``--peer``: peers alone mean SUBNET."""
        peers = tuple(peers)
        if discovery_range is None:
            discovery_range = "SUBNET" if peers else LOOPBACK
        return cls(discovery_range, peers)

    @property
    def loopback_only(self) -> bool:
        """Nothing of the graph is reachable from another host."""
        return self.range == LOOPBACK and not self.peers

    def apply(self, env: MutableMapping[str, str]) -> MutableMapping[str, str]:
        """Set the discovery and transport variables of ``env`` (a node's environment)."""
        for name in (*FOREIGN_DISCOVERY_ENV, PEERS_ENV):
            env.pop(name, None)
        loopback_profile = profiles_file()
        if self.loopback_only and loopback_profile.is_file():
            # rmw_fastrtps leaves the transports to the profile only outside LOCALHOST/SUBNET.
            env[RANGE_ENV] = "SYSTEM_DEFAULT" if strict_loopback(env) else LOOPBACK
            for name in PROFILE_ENV:
                env[name] = str(loopback_profile)
            return env
        env[RANGE_ENV] = self.range
        if self.peers:
            env[PEERS_ENV] = ";".join(self.peers)
        if loopback_profile.is_file():
            for name in PROFILE_ENV:
                env[name] = str(network_profiles_file(loopback_profile))
        return env

    def describe(self) -> str:
        """One phrase for the run's first line and its settings."""
        if self.loopback_only:
            return "discovery on loopback"
        parts = {
            "SUBNET": "multicast discovery on every interface (SUBNET)",
            "SYSTEM_DEFAULT": "Fast DDS default discovery (SYSTEM_DEFAULT)",
            "LOCALHOST": "loopback discovery (LOCALHOST)",
        }
        text = parts[self.range]
        if self.peers:
            text += f" and static peers {', '.join(self.peers)}"
        return text

    def warning(self) -> str | None:
        """The warning line of a graph reachable from other hosts (None when loopback only)."""
        if self.loopback_only:
            return None
        return (
            f"WARNING: the graph is reachable from other hosts: {self.describe()};"
            " DDS traffic is unauthenticated and unencrypted (see README, Running across machines)"
        )

    def settings(self) -> dict[str, object]:
        """What the run's settings record."""
        return {
            "discovery_range": self.range,
            "static_peers": list(self.peers),
            "loopback_only": self.loopback_only,
        }


def ensure_loopback(env: MutableMapping[str, str] | None = None) -> None:
    """Before ``rclpy.init`` in a process of ours: loopback only unless discovery was chosen.

    An unset range, or ``LOCALHOST`` without static peers, becomes the loopback setting;
    anything else (a multi-host choice made by the launcher or the user) is left as it is.
    """
    env = os.environ if env is None else env
    chosen = env.get(RANGE_ENV)
    if chosen in (None, "", LOOPBACK) and not env.get(PEERS_ENV):
        Discovery().apply(env)


# -- sockets of live processes (the loopback test, the run's check) ------------------------------


#: Roles of a socket beyond loopback (:func:`socket_role`).
SEND_ONLY = "send-only"
LISTENING = "listening"
CONNECTED = "connected"

#: RTPS well-known ports (the DDS interoperability spec's defaults, which Fast DDS uses): port
#: base, domain gain, participant gain, offsets of discovery multicast, user multicast,
#: discovery unicast and user unicast.
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN, RTPS_PARTICIPANT_GAIN = 7400, 250, 2
RTPS_OFFSETS = (0, 1, 10, 11)
#: Participant ids whose unicast ports count (rmw_fastrtps probes 32 under LOCALHOST).
RTPS_PARTICIPANTS = 120

#: TCP state LISTEN in ``/proc/net/tcp``.
_TCP_LISTEN = "0A"


def rtps_ports(domain_id: int) -> frozenset[int]:
    """Every port a DDS participant of ``domain_id`` receives on (discovery and user data)."""
    base = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    multicast = {base + RTPS_OFFSETS[0], base + RTPS_OFFSETS[1]}
    unicast = {base + offset + RTPS_PARTICIPANT_GAIN * p for p in range(RTPS_PARTICIPANTS)
               for offset in RTPS_OFFSETS[2:]}  # fmt: skip
    return frozenset(multicast | unicast)


@dataclass(frozen=True)
class SocketInfo:
    """One socket of a process: protocol (udp, udp6, tcp, tcp6), local address and port; for a
    socket beyond loopback read by :func:`open_sockets`, its ``role``: ``send-only`` (UDP on an
    ephemeral port, no RTPS port: DDS sends from it and never reads it), ``listening`` (a TCP
    listener, or UDP on a port DDS receives on) or ``connected`` (a TCP connection)."""

    protocol: str
    address: str
    port: int
    role: str = ""
    tcp_state: str = ""

    @property
    def loopback(self) -> bool:
        address = ipaddress.ip_address(self.address)
        mapped = getattr(address, "ipv4_mapped", None)
        return bool((mapped or address).is_loopback)

    def __str__(self) -> str:
        return f"{self.protocol} {self.address}:{self.port}"


def _address(hex_address: str) -> str:
    """An address of ``/proc/net/{udp,tcp}[6]`` (host byte order words) as text."""
    raw = bytes.fromhex(hex_address)
    words = b"".join(
        struct.pack("<I", struct.unpack(">I", raw[i : i + 4])[0]) for i in range(0, len(raw), 4)
    )
    family = socket.AF_INET if len(raw) == 4 else socket.AF_INET6
    return socket.inet_ntop(family, words)


def socket_inodes(pid: int) -> set[str]:
    """Inodes of the sockets process ``pid`` holds open."""
    inodes: set[str] = set()
    try:
        names = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return inodes
    for name in names:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{name}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    return inodes


def process_sockets(pid: int) -> list[SocketInfo]:
    """Every UDP and TCP socket of process ``pid`` with its local address (Linux ``/proc``)."""
    inodes = socket_inodes(pid)
    found: list[SocketInfo] = []
    for protocol in ("udp", "udp6", "tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{protocol}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[9] in inodes:
                address, port = fields[1].split(":")
                state = fields[3] if protocol.startswith("tcp") else ""
                found.append(SocketInfo(protocol, _address(address), int(port, 16), "", state))
    return sorted(found, key=lambda s: (s.protocol, s.address, s.port))


def socket_role(info: SocketInfo, domain_id: int) -> str:
    """What a socket beyond loopback is for (see :class:`SocketInfo`); empty on loopback."""
    if info.loopback:
        return ""
    if info.protocol.startswith("tcp"):
        return LISTENING if info.tcp_state == _TCP_LISTEN else CONNECTED
    return LISTENING if info.port in rtps_ports(domain_id) else SEND_ONLY


def open_sockets(
    pids: Mapping[str, int], domain_id: int | None = None
) -> dict[str, list[SocketInfo]]:
    """Process name -> its sockets, for the processes still alive; with ``domain_id``, each
    socket beyond loopback carries its role (:func:`socket_role`)."""
    found = {
        name: process_sockets(pid) for name, pid in pids.items() if Path(f"/proc/{pid}").exists()
    }
    if domain_id is None:
        return found
    return {
        name: [dataclasses.replace(s, role=socket_role(s, domain_id)) for s in sockets]
        for name, sockets in found.items()
    }


def socket_cell(found: list[SocketInfo]) -> str:
    """The sockets column of a run's node table: ``4, all on loopback`` or, beyond loopback,
    each role with its sockets: ``6, 2 beyond loopback: 2 send-only (0.0.0.0, 192.0.2.2)``."""
    beyond = [s for s in found if not s.loopback]
    if not beyond:
        return f"{len(found)}, all on loopback"
    groups = []
    for role in dict.fromkeys(s.role or "unclassified" for s in beyond):
        members = [s for s in beyond if (s.role or "unclassified") == role]
        names = {s.address if role == SEND_ONLY else f"{s.address}:{s.port}" for s in members}
        groups.append(f"{len(members)} {role} ({', '.join(sorted(names))})")
    return f"{len(found)}, {len(beyond)} beyond loopback: {'; '.join(groups)}"


def network_banner(sockets: Mapping[str, list[SocketInfo]], discovery_range: str) -> str:
    """The run's network line, derived from the sockets its processes hold (the node table's
    column): what is beyond loopback and whether anything listens there."""
    total = sum(len(found) for found in sockets.values())
    beyond = [s for found in sockets.values() for s in found if not s.loopback]
    where = f"{len(sockets)} process{'es' if len(sockets) != 1 else ''}"
    if not beyond:
        return f"network: all {total} sockets in {where} on loopback; nothing beyond it"
    send = [s for s in beyond if s.role == SEND_ONLY]
    other = [s for s in beyond if s.role != SEND_ONLY]
    parts = []
    if send:
        addresses = ", ".join(sorted({s.address for s in send}))
        origin = (
            ", opened by rmw_fastrtps's own UDPv4 transport under"
            f" {RANGE_ENV}=LOCALHOST (docs/network.md; {STRICT_LOOPBACK_ENV}=1 binds every socket"
            " to loopback where that rule does not apply)"
            if discovery_range == LOOPBACK
            else ""
        )
        parts.append(
            f"{len(send)} {SEND_ONLY} UDP sockets beyond loopback ({addresses}; DDS sends from"
            f" them, never reads them){origin}"
        )
    if other:
        listed = ", ".join(sorted({f"{s} ({s.role or 'unclassified'})" for s in other}))
        parts.append(f"{len(other)} sockets beyond loopback that receive: {listed}")
    else:
        parts.append("nothing listens beyond loopback")
    return f"network: {total} sockets in {where}; " + "; ".join(parts)
