"""The running graph: start its processes, wait until the simulator steps, supervise to the end.

:class:`Supervisor` holds the run's processes and what it saw of them (:class:`Supervision`):
every death with its process and cause (:class:`Death`), the respawns, the start-up time and
why supervision ended (:attr:`Supervision.ended_by`). Each :meth:`Supervisor.poll` looks once:
the deadline, the processes, the events the nodes reported (:mod:`servo_sil.events`).
"""

from __future__ import annotations

import dataclasses
import json
import signal
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.events import (
    Event,
    EventReader,
    NodeFailed,
    NodeReady,
    NodeStopped,
    Progress,
    SimulationStarted,
)
from servo_sil.graph.processes import ManagedProcess, ProcessGroup, StopSignals
from servo_sil.graph.spec import RunSpec
from servo_sil.network import shm
from servo_sil.network.dds import SocketInfo, network_banner, open_sockets

#: How long the supervisor waits between two looks at the graph, s.
POLL_INTERVAL = 0.05
#: Exit status of a node that refused its start-up (``run_nodes``): respawning it cannot help.
STARTUP_REFUSED = 2
#: Polls between two looks at the shared memory the nodes hold (respawned ones included).
SHM_POLLS = 10

#: Why the supervision ended (:attr:`Supervision.ended_by`).
FINISHED = "finished"
TIMEOUT = "timeout"
FATAL = "fatal"
SIGNAL = "signal"


@dataclass(frozen=True)
class Death:
    """A process of the run that ended before the run did, as the launcher found it: which
    process and node, its pid and exit status, when (wall clock, and the simulator's step then),
    what it reported of its end (:class:`~servo_sil.events.NodeFailed`, ``NodeStopped``)."""

    process: str
    node: str
    pid: int
    returncode: int | None
    log: Path | None = None
    log_tail: str = ""
    respawned: bool = False
    fatal: bool = False
    #: ``time.time()`` when the launcher found it dead, and seconds since the launch then.
    wall_time: float = 0.0
    since_launch: float = 0.0
    #: The simulator's step then (None: not stepping yet) and its simulated time, s.
    step: int | None = None
    sim_time: float | None = None
    fault: NodeFailed | None = None
    stopped_on: str | None = None

    @property
    def signal_name(self) -> str | None:
        """``SIGKILL`` for a process killed by a signal, else None."""
        code = self.returncode
        return None if code is None or code >= 0 else signal_name(-code)

    @property
    def failed(self) -> bool:
        """It ended badly: a status other than 0, a signal, a fault it reported. A node that
        stopped on a stop signal it was sent (exit status 0) has not failed."""
        return self.returncode != 0 or self.fault is not None

    def verb(self) -> str:
        """``was killed by SIGKILL``, ``refused to start``, ``exited with status 1``."""
        if self.fault is not None:
            return "refused to start" if self.fault.starting else "failed"
        if (name := self.signal_name) is not None:
            return f"was killed by {name}"
        if self.stopped_on is not None and self.returncode == 0:
            return f"stopped on {self.stopped_on} (not sent by this run; exit status 0)"
        return f"exited with status {self.returncode}"

    def detail(self) -> str:
        """What the node said of its fault (with the OS error's name), or ""."""
        if self.fault is None:
            return ""
        return self.fault.describe().partition(": ")[2]

    def how(self) -> str:
        """``was killed by SIGKILL``, ``refused to start: inertia must be > 0 ...``."""
        detail = self.detail()
        return self.verb() + (f": {detail}" if detail else "")

    @property
    def description(self) -> str:
        """What happened, for the summary: who, how, when, and for a status its log's tail."""
        place = "" if self.process == self.node else f"{self.process}, "
        who = f"{self.node} ({place}pid {self.pid})"
        detail = self.detail()
        text = f"{who} {self.verb()}{self.when()}" + (f": {detail}" if detail else "")
        log = f" (log: {self.log})" if self.log else ""
        # The log's tail tells why a process exited with a status; a signal, a reported fault
        # or a stop say it themselves.
        bad_status = self.returncode not in (None, 0) and self.signal_name is None
        tail = self.log_tail if bad_status and self.fault is None else ""
        return text + log + ("\n    " + tail.replace("\n", "\n    ") if tail else "")

    def when(self) -> str:
        """`` at step 4012 (t = 4.012 s; 15:40:02 wall clock, 7.3 s after the launch)``."""
        clock = time.strftime("%H:%M:%S", time.localtime(self.wall_time))
        wall = f"{clock} wall clock, {self.since_launch:.1f} s after the launch"
        if self.step is None:
            return f" before the first step ({wall})"
        t = "" if self.sim_time is None else f"t = {self.sim_time:.3f} s; "
        return f" at step {self.step} ({t}{wall})"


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
    #: The death that ended the run (FATAL, or the main process's own bad end).
    ending: Death | None = None

    @property
    def respawns(self) -> list[str]:
        """Names of the processes that died and were restarted."""
        return [death.process for death in self.deaths if death.respawned]


def describe_exit(proc: ManagedProcess) -> str:
    """'node exited with status N' plus the tail of its log, for the user."""
    code = proc.popen.returncode
    killed = code is not None and code < 0
    how = f"was killed by {signal_name(-code)}" if killed else f"exited with status {code}"
    tail = proc.log_tail(8)
    where = f" (log: {proc.log_path})" if proc.log_path else ""
    return f"{proc.name} {how}{where}" + ("\n    " + tail.replace("\n", "\n    ") if tail else "")


def signal_name(number: int) -> str:
    """``SIGKILL`` for 9 (``signal 64`` for a number without a name)."""
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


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
        self._polls = 0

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
        self._polls += 1
        if self._polls % SHM_POLLS == 0:
            self.track_shared_memory()
        if not self.main.alive():
            record.ended_by = record.ended_by or FINISHED
            self.take_events()
            main = self.death_of(self.spec.main_process, self.main)
            if main.failed or main.stopped_on is not None:
                record.deaths.append(main)
                record.ending = main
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
        """Supervise to the end of the run (its deaths are the figures phase's failures)."""
        while self.poll():
            time.sleep(POLL_INTERVAL)
        self.take_events()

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
            self.take_events()  # what it reported of its end
            death = self.death_of(node, proc)
            self.record.deaths.append(death)
            if death.respawned:
                self._respawn(node, death)
                continue
            del self.procs[node]
            if death.fatal and not fatal:
                self.record.ending = death
            fatal = fatal or death.fatal
        return fatal

    def death_of(self, node: str, proc: ManagedProcess) -> Death:
        """The record of a process found dead just now (see :class:`Death`)."""
        code = proc.popen.returncode
        fault = next(
            (e for e in self.record.events if isinstance(e, NodeFailed) and e.pid == proc.pid),
            None,
        )
        stop = next(
            (e for e in self.record.events if isinstance(e, NodeStopped) and e.pid == proc.pid),
            None,
        )
        if fault is not None and not fault.node:  # a process of one node: named by the launcher
            fault = dataclasses.replace(fault, node=node)
        is_controller = node.removesuffix("_controller") in CONTROLLERS
        refused = code == STARTUP_REFUSED or (fault is not None and fault.starting)
        respawn = is_controller and self.spec.respawn and not refused
        # A dead controller leaves the simulator's watchdog in charge; without the reference or
        # the recorder, or before t = 0, the run cannot go on. The live view is not needed.
        fatal = node != interfaces.LIVE_NODE and (
            not is_controller or self.record.startup_seconds is None
        )
        now = time.time()
        step = self.simulator_step()
        return Death(
            process=proc.name,
            node=fault.node if fault is not None and fault.node else node,
            pid=proc.pid,
            returncode=code,
            log=proc.log_path,
            log_tail=proc.log_tail(8),
            respawned=respawn,
            fatal=fatal and not respawn,
            wall_time=now,
            since_launch=time.monotonic() - self.started,
            step=step,
            sim_time=None if step is None else step * self.spec.settings.control_period,
            fault=fault,
            stopped_on=None if stop is None else stop.signal,
        )

    def simulator_step(self) -> int | None:
        """The step the simulator is at: the states it published (its ledger, which a killed
        simulator keeps), minus the final one; None before the first."""
        if self.record.startup_seconds is None:
            return None
        states = self.spec.folder.states_published(self.spec.names)
        return None if states is None else states - 1

    def _respawn(self, node: str, death: Death) -> None:
        self.say(f"  {death.process} {death.verb()}{death.when()}: respawning")
        count = len(self.record.respawns)
        with self.signals.deferred():
            self.procs[node] = self.group.start(f"{node}.{count}", self.commands[node])
        self.record.restarts.append(Restart(node, time.time(), self.procs[node]))
        self.write_pids()

    def take_events(self) -> None:
        """Read what the nodes reported since the last look: the start, progress, faults."""
        for event in self.reader.new():
            self.record.events.append(event)
            if isinstance(event, SimulationStarted) and self.record.startup_seconds is None:
                self.record.startup_seconds = time.monotonic() - self.started
                self.track_shared_memory()
                self.record.sockets = open_sockets(
                    {proc.name: proc.pid for proc in self.procs.values()}, self.domain_id
                )
                self.say(network_banner(self.record.sockets, self.spec.discovery.range))
            elif isinstance(event, NodeReady):
                self.track_shared_memory()  # a respawned controller's participant exists now
            elif isinstance(event, Progress):
                self.say("  " + event.describe())

    def track_shared_memory(self) -> None:
        """The Fast DDS segments the run's nodes hold now (respawned ones too), recorded
        (``servo_sil.network.shm``) so that the end of the run removes what killed ones left."""
        alive = (proc.pid for proc in self.group.processes if proc.alive())
        held = shm.segments_held_by(alive)
        if held <= self.record.segments:
            return
        folder = self.spec.folder.shm
        self.record.segments |= held | set(shm.recorded(folder))
        shm.remember(self.record.segments, folder, shm.registry(self.domain_id))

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
