"""The running graph: start its processes, wait until the simulator steps, supervise to the end.

:class:`Supervisor` holds the run's processes and what it saw of them (:class:`Supervision`):
every death with its process and cause (:class:`Death`), the respawns, the start-up time and
why supervision ended (:attr:`Supervision.ended_by`). Each :meth:`Supervisor.poll` looks once:
the deadline, the processes, the events the nodes reported (:mod:`servo_sil.events`).
"""

from __future__ import annotations

import json
import signal
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.events import Event, EventReader, Progress, SimulationStarted
from servo_sil.graph.processes import ManagedProcess, ProcessGroup, StopSignals
from servo_sil.graph.spec import RunSpec
from servo_sil.network import shm
from servo_sil.network.dds import SocketInfo, network_banner, open_sockets

#: How long the supervisor waits between two looks at the graph, s.
POLL_INTERVAL = 0.05
#: Exit status of a node that refused its start-up (``run_nodes``): respawning it cannot help.
STARTUP_REFUSED = 2

#: Why the supervision ended (:attr:`Supervision.ended_by`).
FINISHED = "finished"
TIMEOUT = "timeout"
FATAL = "fatal"
SIGNAL = "signal"


@dataclass(frozen=True)
class Death:
    """A process of the run that ended before the run did."""

    process: str
    node: str
    returncode: int | None
    description: str
    respawned: bool = False
    fatal: bool = False

    @property
    def signal_name(self) -> str | None:
        """``SIGKILL`` for a process killed by a signal, else None."""
        code = self.returncode
        if code is None or code >= 0:
            return None
        try:
            return signal.Signals(-code).name
        except ValueError:
            return f"signal {-code}"


@dataclass(frozen=True)
class Restart:
    """A controller the supervisor restarted: when (wall clock) and its new process."""

    node: str
    at: float
    process: ManagedProcess


@dataclass
class Supervision:
    """What the supervisor saw, for the stop and the figures."""

    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    deaths: list[Death] = field(default_factory=list)
    restarts: list[Restart] = field(default_factory=list)
    startup_seconds: float | None = None
    sockets: dict[str, list[SocketInfo]] | None = None
    segments: set[str] = field(default_factory=set)
    events: list[Event] = field(default_factory=list)
    #: FINISHED, TIMEOUT, FATAL (a death the run cannot go on without), SIGNAL; None: running.
    ended_by: str | None = None
    #: The signal that stopped the run (``SIGINT``, ...), with ended_by SIGNAL.
    signal_name: str | None = None

    @property
    def respawns(self) -> list[str]:
        """Names of the processes that died and were restarted."""
        return [death.process for death in self.deaths if death.respawned]


def describe_exit(proc: ManagedProcess) -> str:
    """'node exited with status N' plus the tail of its log, for the user."""
    code = proc.popen.returncode
    killed = code is not None and code < 0
    how = f"was killed by signal {-code}" if killed else f"exited with status {code}"
    tail = proc.log_tail(8)
    where = f" (log: {proc.log_path})" if proc.log_path else ""
    return f"{proc.name} {how}{where}" + ("\n    " + tail.replace("\n", "\n    ") if tail else "")


class Supervisor:
    """The processes of one run and their supervision (see the module docstring)."""

    def __init__(
        self,
        spec: RunSpec,
        group: ProcessGroup,
        domain_id: int,
        say: Callable[[str], None],
        signals: StopSignals | None = None,
    ) -> None:
        self.spec = spec
        self.group = group
        self.domain_id = domain_id
        self.say = say
        self.signals = signals or StopSignals()
        self.procs: dict[str, ManagedProcess] = {}
        self.commands: dict[str, list[str]] = {}
        self.record = Supervision()
        self.reader = EventReader(spec.folder.events)
        self.started = time.monotonic()
        self.deadline = self.started + spec.timeout

    # -- start ---------------------------------------------------------------------------------
    def start(self, commands: Mapping[str, list[str]]) -> dict[str, ManagedProcess]:
        """Start every process (a stop signal waits until each is registered)."""
        self.commands = dict(commands)
        for node, command in self.commands.items():
            with self.signals.deferred():
                self.procs[node] = self.group.start(node, command)
        self.write_pids()
        return dict(self.procs)

    def write_pids(self) -> None:
        """``pids.json``: every process the run started, by name (respawned ones included)."""
        pids = {proc.name: proc.pid for proc in self.group.processes}
        self.spec.folder.pids.write_text(json.dumps(pids, indent=2))

    @property
    def main(self) -> ManagedProcess:
        """The process whose exit ends the run."""
        return self.procs[self.spec.main_process]

    # -- supervise -----------------------------------------------------------------------------
    def poll(self) -> bool:
        """Look once at the graph; False once the run has ended (:attr:`Supervision.ended_by`)."""
        record = self.record
        if record.ended_by is not None:
            return False
        if not self.main.alive():
            record.ended_by = record.ended_by or FINISHED
            return False
        if time.monotonic() > self.deadline:
            timeout = self.spec.timeout
            record.failures.append(
                f"{self.spec.main_process} did not finish within {timeout:g} s (--timeout): stopped"
            )
            record.ended_by = TIMEOUT
            return False
        if self.check_processes():
            record.ended_by = FATAL
            return False
        self.take_events()
        return True

    def wait_until_ready(self) -> bool:
        """Supervise until the simulator steps (True) or the run ended before (False)."""
        while self.record.startup_seconds is None:
            if not self.poll():
                return False
            time.sleep(POLL_INTERVAL)
        return True

    def supervise(self) -> None:
        """Supervise to the end of the run; the main process's failure is a failure."""
        while self.poll():
            time.sleep(POLL_INTERVAL)
        self.take_events()
        if self.main.popen.poll() not in (None, 0):
            self.record.failures.append(describe_exit(self.main))

    def stopped_by(self, signum: int) -> None:
        """Note that a stop signal ended the supervision."""
        self.record.ended_by = SIGNAL
        self.record.signal_name = signal.Signals(signum).name
        self.say(f"{self.record.signal_name}: stopping the graph in order (twice more forces it)")

    def check_processes(self) -> bool:
        """Handle every process that died since the last look; True if the run cannot go on (the
        reference or the recorder died, or a controller before t = 0)."""
        fatal = False
        for node, proc in list(self.procs.items()):
            if node == self.spec.main_process or proc.alive():
                continue
            death = self._death(node, proc)
            self.record.deaths.append(death)
            if death.respawned:
                self._respawn(node, proc)
                continue
            self.record.failures.append(death.description)
            del self.procs[node]
            fatal = fatal or death.fatal
        return fatal

    def _death(self, node: str, proc: ManagedProcess) -> Death:
        code = proc.popen.returncode
        is_controller = node.removesuffix("_controller") in CONTROLLERS
        respawn = is_controller and self.spec.respawn and code != STARTUP_REFUSED
        # A dead controller leaves the simulator's watchdog in charge; without the reference or
        # the recorder, or before t = 0, the run cannot go on. The live view is not needed.
        fatal = node != interfaces.LIVE_NODE and (
            not is_controller or self.record.startup_seconds is None
        )
        return Death(proc.name, node, code, describe_exit(proc), respawn, fatal and not respawn)

    def _respawn(self, node: str, proc: ManagedProcess) -> None:
        self.say(f"  {proc.name} exited with status {proc.popen.returncode}: respawning")
        count = len(self.record.respawns)
        with self.signals.deferred():
            self.procs[node] = self.group.start(f"{node}.{count}", self.commands[node])
        self.record.restarts.append(Restart(node, time.time(), self.procs[node]))
        self.write_pids()
        self.track_shared_memory()

    def take_events(self) -> None:
        """Read what the nodes reported since the last look: the start, progress."""
        for event in self.reader.new():
            self.record.events.append(event)
            if isinstance(event, SimulationStarted) and self.record.startup_seconds is None:
                self.record.startup_seconds = time.monotonic() - self.started
                self.track_shared_memory()
                self.record.sockets = open_sockets(
                    {proc.name: proc.pid for proc in self.procs.values()}, self.domain_id
                )
                self.say(network_banner(self.record.sockets, self.spec.discovery.range))
            elif isinstance(event, Progress):
                self.say("  " + event.describe())

    def track_shared_memory(self) -> None:
        """The Fast DDS segments the run's nodes hold now, recorded (``servo_sil.network.shm``)."""
        alive = (proc.pid for proc in self.group.processes if proc.alive())
        folder = self.spec.folder.shm
        known = set(shm.recorded(folder)) | shm.segments_held_by(alive)
        shm.remember(known, folder, shm.registry(self.domain_id))
        self.record.segments |= known

    # -- where each node ran -------------------------------------------------------------------
    def node_places(self) -> dict[str, str]:
        """Node -> where it ran: this host with its pid(s), or external."""
        host = socket.gethostname()
        places: dict[str, str] = {}
        for proc in self.group.processes:
            node = proc.name.split(".", 1)[0]
            here = f"this host ({host}), pid {proc.pid}"
            places[node] = f"{places[node]}, {proc.pid}" if node in places else here
        for node in self.spec.external_nodes:
            places[node] = "external (servo-sil exec on its own host; not started by this run)"
        return places


def live_banner(spec: RunSpec, bridge: ManagedProcess) -> str:
    """Wait until the live bridge listens; the line that says where (SilError if it died)."""
    from servo_sil.live.bridge_node import wait_for_bridge

    ready = wait_for_bridge(spec.folder.live_ready, 20.0, bridge)
    return (
        f"  live view: ws://{ready['address']}:{ready['port']} (Foxglove app: Open connection,"
        " Foxglove WebSocket)"
    )


def banner(spec: RunSpec, domain_id: int) -> str:
    """The run's first line: what runs, how, on which domain (and why that one) and network."""
    chosen = "" if spec.domain_id is not None else " (a free one: ROS_DOMAIN_ID is not set)"
    namespace = f", namespace {spec.namespace}" if spec.namespace else ""
    return (
        f"run {spec.name}: {', '.join(spec.controllers)} on {spec.case} parameters,"
        f" {spec.clock_mode}, {spec.layout} layout, {spec.duration:g} s,"
        f" ROS_DOMAIN_ID={domain_id}{chosen}{namespace}, {spec.discovery.describe()}"
    )


def process_events(events: list[Event], proc: ManagedProcess) -> list[Event]:
    """The events one process reported."""
    return [event for event in events if event.pid == proc.pid]
