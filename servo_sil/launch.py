"""Start, watch and stop the SIL graph: the Python replacement for ``ros2 launch``.

One run = one process per node (recorder, reference, controllers, simulator), each with a clean
environment (loopback discovery unless asked, the run's own ROS_DOMAIN_ID, logs under the run
folder), parameters from ``config/`` plus one generated parameter file, stopped in order at the
end (simulator, controllers, reference, recorder last so the bag holds everything).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from servo_control.registry import CONTROLLERS, controller_kind, loop_parameters
from servo_sil import interfaces, shm
from servo_sil.commands.arguments import format_bytes, require_memory
from servo_sil.errors import SilError
from servo_sil.network import (
    RANGE_ENV,
    Discovery,
    SocketInfo,
    network_banner,
    open_sockets,
)
from servo_sil.overrides import applied, check_overrides
from servo_sil.params_file import gains_for, write_params_file
from servo_sil.processes import (
    ForcedStopError,
    ManagedProcess,
    ProcessGroup,
    StopRequestedError,
    StopSignals,
    node_command,
    reserve_domain,
    ros_environment,
)
from servo_sil.respawn import RespawnTiming, respawn_timing
from servo_sil.ros.graph_settings import GRAPH_FILE, graph_defaults
from servo_sil.run_folder import RunFolder
from servo_sil.trace import finish_trace, part_path
from servo_sim.parameters import (
    CASES,
    load_parameters,
    load_simulation,
    parameter_file,
)
from servo_sim.run_statistics import RunStatistics
from servo_sim.schedule import (
    ACTIVE_CONTROLLER,
    SIMULATOR_NODE,
    AppliedChange,
    ParameterChange,
    Schedule,
    check_schedule,
)
from servo_sim.simulation import sample_count

REPO_ROOT = Path(__file__).resolve().parents[1]
SIMULATOR_MODULE = "servo_sim.nodes.simulator"
REFERENCE_MODULE = "servo_sim.nodes.reference"
RECORDER_MODULE = "servo_sil.bag.recorder_node"
LIVE_MODULE = "servo_sil.live.bridge_node"
COMPOSED_MODULE = "servo_sil.composed"
#: Composed layout: whether the recorder joins the composed process by default, per clock mode
#: (``servo-sil bench`` measures both in lockstep, see docs/graph.md). In lockstep it joins: the
#: loop then publishes to no other process, which measured faster. In real time it keeps its own
#: process: writing and compressing a bag chunk in the loop's thread would delay that tick.
RECORDER_JOINS: dict[str, bool] = {"lockstep": True, "realtime": False}


def default_root(kind: str) -> Path:
    """``$SERVO_SIL_RUNS_ROOT`` / ``$SERVO_SIL_BAGS_ROOT``, else ``./runs`` and ``./bags``."""
    return Path(os.environ.get(f"SERVO_SIL_{kind.upper()}_ROOT", Path.cwd() / kind))


#: Memory the simulator's statistics grow by per step (latency and lateness samples, bytes).
SIMULATOR_BYTES_PER_STEP = 64
#: Disk per step: the trace (5 doubles streamed, then the .npz with its source strings).
TRACE_BYTES_PER_STEP = 112
#: Disk per step and controller of a bag: 145 B measured for a one-controller run (4.5 s,
#: 571 kB: state, reference, clock, applied torque, command, internals), counted per controller
#: as an upper bound.
BAG_BYTES_PER_STEP = 145


def controller_module(name: str) -> str:
    """Python module of a controller's node executable."""
    return f"servo_control.nodes.{name}"


@dataclass(frozen=True)
class LiveOptions:
    """The live view of a run (``--live``): port, bind address, per-topic rate limit (Hz)."""

    port: int
    address: str = "127.0.0.1"
    max_rate: float = 100.0


@dataclass
class GraphRun:
    """Everything that defines one SIL run (the ``servo-sil run`` options)."""

    controller: str = "asmc"
    case: str = "nominal"
    duration: float | None = None
    clock_mode: str = "lockstep"
    record: bool = True
    bag: Path | None = None
    name: str | None = None
    standby: tuple[str, ...] = ()
    switch_at: float | None = None
    switch_to: str | None = None
    control_period: float | None = None
    substep: float | None = None
    domain_id: int | None = None
    discovery_range: str | None = None
    peers: tuple[str, ...] = ()
    external: tuple[str, ...] = ()
    respawn: bool = False
    #: ``composed`` (simulator, reference and controllers in one process) or ``separate`` (one
    #: process per node); None: composed, or separate with ``respawn``.
    layout: str | None = None
    #: Composed layout: the recorder in the composed process too (True) or in its own (False);
    #: None: :data:`RECORDER_JOINS` of the clock mode.
    recorder_joins: bool | None = None
    #: Real time: SCHED_FIFO priority of the graph's node processes (0: normal); None:
    #: ``realtime_priority`` of config/graph.yaml.
    realtime_priority: int | None = None
    timeout: float | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Parameter changes at simulation times (``--set-at``); ``switch_at``/``switch_to`` add one.
    schedule: Schedule = field(default_factory=Schedule)
    live: LiveOptions | None = None
    params_file: Path | None = None
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    runs_root: Path = field(default_factory=lambda: default_root("runs"))
    bags_root: Path = field(default_factory=lambda: default_root("bags"))

    def __post_init__(self) -> None:
        controller_kind(self.controller)
        for other in (*self.standby, *([self.switch_to] if self.switch_to else [])):
            controller_kind(other)
        if self.case not in CASES:
            raise SilError(f"unknown case {self.case!r}; choose one of {', '.join(CASES)}")
        if self.clock_mode not in interfaces.CLOCK_MODES:
            raise SilError(
                f"unknown clock {self.clock_mode!r}; choose {', '.join(interfaces.CLOCK_MODES)}"
            )
        if self.layout is None:
            self.layout = "separate" if self.respawn else "composed"
        if self.layout not in interfaces.LAYOUTS:
            raise SilError(
                f"unknown layout {self.layout!r}; choose {', '.join(interfaces.LAYOUTS)}"
            )
        if self.respawn and self.layout == "composed":
            raise SilError(
                "--respawn restarts a dead controller process: use it with --layout separate"
            )
        if (self.switch_at is None) != (self.switch_to is None):
            raise SilError("--switch-at and --to go together")
        if self.switch_at is not None and self.switch_to is not None:
            switch = ParameterChange(
                float(self.switch_at), SIMULATOR_NODE, ACTIVE_CONTROLLER, self.switch_to
            )
            if switch not in self.schedule.changes:
                self.schedule = Schedule((*self.schedule.changes, switch))
        for target in self.schedule.switch_targets():
            if target not in CONTROLLERS:
                raise SilError(
                    f"--set-at {SIMULATOR_NODE}:{ACTIVE_CONTROLLER}={target}: unknown controller;"
                    f" choose one of {', '.join(CONTROLLERS)}"
                )
        if self.params_file is not None:
            self.gains = gains_for(self.params_file, self.controllers)
        if self.name is None:
            stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
            self.name = f"{self.controller}_{self.case}_{self.clock_mode}_{stamp}"
        self.overrides = check_overrides(self.overrides)
        # --substep, --control-period and --set together, before any node starts.
        load_simulation({**self.overrides, **self.simulation_overrides()})
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", self.name):
            raise SilError(f"run name {self.name!r}: use letters, digits, '_', '-', '.' only")
        self.discovery  # noqa: B018 - validates range and peers
        strangers = [name for name in self.external if name not in self.controllers]
        if strangers:
            raise SilError(
                f"--external {' '.join(strangers)}: not a controller of this run"
                f" ({', '.join(self.controllers)}); name the run's --controller, --standby or --to"
            )

    @property
    def discovery(self) -> Discovery:
        """Discovery of the run's nodes (loopback only unless a range or peers were given)."""
        return Discovery.from_options(self.discovery_range, self.peers)

    @property
    def external_nodes(self) -> list[str]:
        """Node names of the controllers that run elsewhere (started by ``servo-sil node``)."""
        return [interfaces.controller_node_name(name) for name in self.external]

    def check_resources(self) -> None:
        """Refuse a run whose statistics would not fit in memory or whose bag and trace would
        not fit on the disk (SilError saying how much and what to do)."""
        simulation = applied(load_parameters("simulation"), self.applied_overrides())
        steps = float(simulation["duration"]) / float(simulation["control_period"])
        hint = "shorten --duration (or lengthen --control-period)"
        what = f"a run of {steps:.3g} steps"
        require_memory(steps * SIMULATOR_BYTES_PER_STEP, f"{what} (simulator statistics)", hint)
        needed = steps * (
            TRACE_BYTES_PER_STEP + BAG_BYTES_PER_STEP * len(self.controllers) * self.record
        )
        folder = self.bag_dir if self.bag_dir is not None else self.run_dir
        existing = next((p for p in (folder, *folder.parents) if p.exists()), Path("/"))
        free = shutil.disk_usage(existing).free
        if needed > free:
            raise SilError(
                f"{what} would write about {format_bytes(needed)} (bag and trace) but"
                f" {existing} has {format_bytes(free)} free: {hint}, or --no-bag"
            )

    @property
    def controllers(self) -> list[str]:
        """Every controller process of the run, the active one first."""
        names = [self.controller, *self.standby, *self.schedule.switch_targets()]
        return list(dict.fromkeys(names))

    @property
    def run_dir(self) -> Path:
        return self.runs_root / str(self.name)

    @property
    def folder(self) -> RunFolder:
        """The run folder's files (:class:`servo_sil.run_folder.RunFolder`)."""
        return RunFolder(self.run_dir)

    @property
    def bag_dir(self) -> Path | None:
        if not self.record:
            return None
        return self.bag if self.bag is not None else self.bags_root / str(self.name)

    def simulation_overrides(self) -> dict[str, Any]:
        """Simulation settings given on the command line (options, then ``--set``)."""
        values: dict[str, Any] = {}
        if self.duration is not None:
            values["duration"] = float(self.duration)
        if self.control_period is not None:
            values["control_period"] = float(self.control_period)
            values.setdefault("substep", float(self.control_period))
        if self.substep is not None:
            values["substep"] = float(self.substep)
        return values

    def checked_schedule(self) -> list[AppliedChange]:
        """Every scheduled change tried in order on the run's initial parameters (what each will
        do); a :class:`ParameterError` names the first one that cannot be applied."""
        settings = load_simulation({**self.overrides, **self.simulation_overrides()})
        loop = loop_parameters(self.case, self.controllers, settings, self.overrides, self.gains)
        period = settings.control_period
        return check_schedule(self.schedule, loop, sample_count(settings.duration, period), period)

    def graph_overrides(self) -> dict[str, Any]:
        """Graph settings of the run: realtime controllers answer the newest state only."""
        return {"state_queue_depth": 1} if self.clock_mode == "realtime" else {}

    def applied_overrides(self) -> dict[str, Any]:
        """Every value the run sets in every node (``--set`` last: it wins, as in the nodes)."""
        return {**self.simulation_overrides(), **self.graph_overrides(), **self.overrides}


@dataclass
class RunOutcome:
    """What a finished run reports."""

    status: int
    stats: dict[str, Any] | None
    bag: Path | None
    run_dir: Path
    failures: list[str]
    respawns: list[str]
    startup_seconds: float | None = None
    total_seconds: float | None = None
    recording: dict[str, tuple[int, int]] | None = None
    #: Parameter changes as they took effect: from the bag (every node's), else the simulator's.
    changes: list[AppliedChange] = field(default_factory=list)
    #: Node -> where it ran ("this host, pid N" or "external").
    nodes: dict[str, str] = field(default_factory=dict)
    #: Node -> its UDP/TCP sockets, read once the graph had started (None: not read).
    sockets: dict[str, list[SocketInfo]] | None = None
    #: What the user should know that is not a failure (e.g. a lagging external node).
    notes: list[str] = field(default_factory=list)
    #: How fast each respawned controller took over again (servo_sil.respawn).
    respawn_timings: list[RespawnTiming] = field(default_factory=list)

    @property
    def statistics(self) -> RunStatistics | None:
        """The simulator's typed statistics record (None: the run wrote none)."""
        if not self.stats or "steps" not in self.stats:
            return None
        return RunStatistics.from_json(self.stats)

    @property
    def messages_lost(self) -> int | None:
        """Messages published on recorded topics that are not in the bag (None: no bag)."""
        if self.recording is None:
            return None
        return sum(max(0, published - recorded) for published, recorded in self.recording.values())

    @property
    def messages_foreign(self) -> int | None:
        """Messages in the bag that this graph did not publish: another graph on the domain."""
        if self.recording is None:
            return None
        return sum(max(0, recorded - published) for published, recorded in self.recording.values())


def published_counts(run_dir: Path) -> dict[str, int]:
    """Messages each node of a run published, per topic, summed over the node processes."""
    return interfaces.read_publish_counts(RunFolder(run_dir).published)


def recording_accounting(run_dir: Path, bag: Path) -> dict[str, tuple[int, int]]:
    """Topic -> (messages published by the graph, messages in the bag), for the bag's topics."""
    from servo_sil.bag.reader import read_information

    recorded = {
        entry["topic_metadata"]["name"]: int(entry["message_count"])
        for entry in read_information(bag).get("topics_with_message_count", [])
    }
    published = published_counts(run_dir)
    return {topic: (published.get(topic, 0), recorded.get(topic, 0)) for topic in sorted(
        set(recorded) | (set(published) & set(interfaces.run_topics(list(CONTROLLERS))))
    )}  # fmt: skip


def recorded_changes(bag: Path) -> list[AppliedChange]:
    """The parameter changes recorded in a bag (every node's), in the order they took effect."""
    from servo_sil.bag.reader import BagReader

    with BagReader(bag) as reader:
        if interfaces.PARAMETER_CHANGES_TOPIC not in reader.topics:
            return []
        changes = [
            AppliedChange.from_dict(json.loads(message.data))
            for _, _, message in reader.decoded([interfaces.PARAMETER_CHANGES_TOPIC])
        ]
    return sorted(changes, key=lambda change: (change.step, change.node))


def expected_graph(run: GraphRun) -> dict[str, list[int]]:
    """Topic -> [min publishers, min subscribers] the simulator waits for before t = 0."""
    recorder = 1 if run.record else 0
    n = len(run.controllers)
    graph = {
        interfaces.JOINT_STATE_TOPIC: [1, n + recorder],
        interfaces.REFERENCE_TOPIC: [1, n + recorder],
        interfaces.CLOCK_TOPIC: [1, 1 + recorder],
        interfaces.APPLIED_EFFORT_TOPIC: [1, recorder],
    }
    for name in run.controllers:
        graph[interfaces.command_topic(name)] = [1, 1 + recorder]
        graph[interfaces.internals_topic(name)] = [1, recorder]
    graph[interfaces.PARAMETER_CHANGES_TOPIC] = [1 + n, recorder]
    return graph


def git_revision() -> str | None:
    """The source tree's git revision (with ``-dirty``), or None outside a checkout."""
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=5, check=True,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def run_settings(run: GraphRun, domain_id: int) -> dict[str, Any]:
    """The settings stored with the bag: options, every parameter value, git revision."""
    values = run.applied_overrides()
    simulation = applied(load_parameters("simulation"), values)
    return {
        "run_name": run.name,
        "controller": run.controller,
        "controllers": run.controllers,
        "case": run.case,
        "clock_mode": run.clock_mode,
        "layout": run.layout,
        "control_period": simulation["control_period"],
        "substep": simulation["substep"],
        "duration": simulation["duration"],
        "switch_at": run.switch_at,
        "switch_to": run.switch_to,
        "schedule": [
            {**change.to_dict(), "step": change.step(simulation["control_period"])}
            for change in run.schedule
        ],
        "ros_domain_id": domain_id,
        "network": run.discovery.settings(),
        "external": list(run.external),
        "git_revision": git_revision(),
        "started": datetime.now().isoformat(timespec="seconds"),
        "parameters": {
            "plant": applied(load_parameters(CASES[run.case]), values),
            "simulation": simulation,
            "graph": applied(graph_defaults(), values),
            **{
                name: applied(
                    load_parameters(*controller_kind(name).parameter_files)
                    | run.gains.get(name, {}),
                    values,
                )
                for name in run.controllers
            },
            "params_file": None if run.params_file is None else str(run.params_file),
            "overrides": run.overrides,
        },
    }


def write_launch_parameters(run: GraphRun, settings: dict[str, Any], path: Path) -> Path:
    """One parameter file with the run's per-node settings (after the config files)."""
    sections: dict[str, Any] = {
        "/**": {"ros__parameters": run.applied_overrides()},
        f"/{interfaces.SIMULATOR_NODE}": {
            "ros__parameters": {
                "clock_mode": run.clock_mode,
                "active_controller": run.controller,
                "controllers": run.controllers,
                "schedule": run.schedule.for_node(interfaces.SIMULATOR_NODE).to_json(),
                "expected_graph": json.dumps(expected_graph(run)),
                "stats_file": str(run.folder.stats),
                "ready_file": str(run.folder.ready),
                "trace_file": str(run.folder.trace),
            }
        },
    }
    for name in run.controllers:
        node = interfaces.controller_node_name(name)
        if run.schedule.for_node(node):
            sections[f"/{node}"] = {
                "ros__parameters": {"schedule": run.schedule.for_node(node).to_json()}
            }
    if run.record:
        sections[f"/{interfaces.RECORDER_NODE}"] = {
            "ros__parameters": {
                "output": str(run.bag_dir),
                "topics": list(interfaces.run_topics(run.controllers)),
                "settings_json": json.dumps(settings),
            }
        }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(sections, sort_keys=False))
    return path


def node_arguments(run: GraphRun, launch_params: Path) -> dict[str, tuple[str, list[str]]]:
    """Module and ROS arguments of every node of the run, in start order."""
    common = [
        "--params-file", str(parameter_file("simulation")),
        "--params-file", str(parameter_file(GRAPH_FILE)),
    ]  # fmt: skip
    last = ["--params-file", str(launch_params)]
    tuned: list[str] = []
    if run.gains:  # the --params-file, validated and normalised: after config/, before --set
        copy = write_params_file(run.gains, run.folder.params_file, str(run.params_file))
        tuned = ["--params-file", str(copy)]
    sim_time = ["-p", "use_sim_time:=true"]
    nodes: dict[str, tuple[str, list[str]]] = {}
    if run.record:
        nodes[interfaces.RECORDER_NODE] = (RECORDER_MODULE, last)
    nodes[interfaces.REFERENCE_NODE] = (REFERENCE_MODULE, [*common, *last, *sim_time])
    for name in run.controllers:
        files = [
            arg
            for f in controller_kind(name).parameter_files
            for arg in ("--params-file", str(parameter_file(f)))
        ]
        nodes[interfaces.controller_node_name(name)] = (
            controller_module(name), [*common, *files, *tuned, *last, *sim_time]
        )  # fmt: skip
    nodes[interfaces.SIMULATOR_NODE] = (
        SIMULATOR_MODULE,
        ["--params-file", str(parameter_file(CASES[run.case])), *common, *last],
    )
    return nodes


def write_composed_spec(entries: Sequence[tuple[str, Sequence[str]]], path: Path) -> Path:
    """Write the node list of a composed process (node name, its ros args)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([{"node": n, "ros_args": list(a)} for n, a in entries], indent=2))
    return path


def main_process(run: GraphRun) -> str:
    """The process whose exit ends the run: the simulator's own, or the composed one."""
    return interfaces.COMPOSED_PROCESS if run.layout == "composed" else interfaces.SIMULATOR_NODE


def node_commands(run: GraphRun, launch_params: Path) -> dict[str, list[str]]:
    """Command line of every process of the run, in start order.

    ``separate``: one process per node. ``composed``: one :mod:`servo_sil.composed` process, and
    the recorder in it or in a process of its own (:data:`RECORDER_JOINS`, docs/graph.md).
    """
    nodes = {
        name: value
        for name, value in node_arguments(run, launch_params).items()
        if name not in run.external_nodes  # started elsewhere (servo-sil node), in any layout
    }
    commands: dict[str, list[str]] = {}
    if run.live is not None:  # first: listening before the graph starts
        from servo_sil.live.bridge_node import bridge_arguments

        commands[interfaces.LIVE_NODE] = node_command(LIVE_MODULE, bridge_arguments(
            run.live.port, run.live.address, run.live.max_rate, run.folder.live_ready
        ))  # fmt: skip
    if run.layout == "separate":
        commands.update(
            {name: node_command(module, args) for name, (module, args) in nodes.items()}
        )
        return commands
    joins = RECORDER_JOINS[run.clock_mode] if run.recorder_joins is None else run.recorder_joins
    if interfaces.RECORDER_NODE in nodes and not joins:
        module, args = nodes.pop(interfaces.RECORDER_NODE)
        commands[interfaces.RECORDER_NODE] = node_command(module, args)
    spec = write_composed_spec(
        [(name, args) for name, (_, args) in nodes.items()], run.folder.composed
    )
    commands[interfaces.COMPOSED_PROCESS] = [*node_command(COMPOSED_MODULE), str(spec)]
    return commands


def launch(
    run: GraphRun,
    say: Callable[[str], None] = print,
    on_started: Callable[[dict[str, ManagedProcess]], None] | None = None,
) -> RunOutcome:
    """Run the graph to completion (or Ctrl-C / SIGTERM / SIGHUP) and return what it reported.

    ``on_started(processes)`` is called once every node process has been started (tests use it
    to inject faults). The node PIDs are also written to ``<run dir>/pids.json``. The run's
    domain id is locked (``servo_sil.locks``) by this process and its nodes until the last of
    them exits; every node stops when this process dies (``processes.watch_lifeline``).
    """
    if run.bag_dir is not None and run.bag_dir.exists():
        raise SilError(f"bag folder {run.bag_dir} exists already: choose another --name or --bag")
    if run.schedule:
        run.checked_schedule()
    run.check_resources()
    domain = reserve_domain(run.domain_id, str(run.name))
    try:
        return _launch(run, domain.domain_id, domain.fd, say, on_started)
    finally:
        domain.release()


def _launch(
    run: GraphRun,
    domain_id: int,
    domain_fd: int | None,
    say: Callable[[str], None],
    on_started: Callable[[dict[str, ManagedProcess]], None] | None,
) -> RunOutcome:
    folder = run.folder
    folder.path.mkdir(parents=True, exist_ok=True)
    settings = run_settings(run, domain_id)
    folder.settings.write_text(json.dumps(settings, indent=2))
    folder.ready.unlink(missing_ok=True)  # the start signal of an earlier run of this name
    launch_params = write_launch_parameters(run, settings, folder.launch_params)
    discovery = run.discovery
    env = ros_environment(domain_id, folder.ros_log, discovery.range, peers=discovery.peers)
    env[interfaces.COUNTS_DIR_ENV] = str(folder.published)
    env.pop(interfaces.REALTIME_PRIORITY_ENV, None)
    if run.clock_mode == "realtime":
        priority = run.realtime_priority
        if priority is None:
            priority = int(graph_defaults()["realtime_priority"])
        env[interfaces.REALTIME_PRIORITY_ENV] = str(priority)
    commands = local_commands(run, node_commands(run, launch_params))
    sockets: dict[str, list[SocketInfo]] | None = None
    duration = float(settings["duration"])
    timeout = run.timeout if run.timeout is not None else 60.0 + 30.0 * duration
    failures: list[str] = []
    notes: list[str] = []
    respawns: list[str] = []
    restarted: list[tuple[str, float, ManagedProcess]] = []  # node, wall time, new process
    stats: dict[str, Any] | None = None
    started = time.monotonic()
    startup_seconds = None
    inherit = (domain_fd,) if domain_fd is not None else ()
    group = ProcessGroup(env, log_dir=folder.logs, inherit_fds=inherit)
    # Shared memory a killed earlier run on this domain left behind (this run holds its lock).
    shm.clean(shm.recorded(shm.registry(domain_id)), domain_id)
    segments: set[str] = set()
    status = 0
    with StopSignals() as signals:
        try:
            say(
                f"run {run.name}: {', '.join(run.controllers)} on {run.case} parameters,"
                f" {run.clock_mode}, {run.layout} layout, {duration:g} s,"
                f" ROS_DOMAIN_ID={domain_id}, {discovery.describe()}"
            )
            if (warning := discovery.warning()) is not None:
                say(warning)
            for line in external_instructions(run, domain_id):
                say(line)
            procs: dict[str, ManagedProcess] = {}
            for node, command in commands.items():
                with signals.deferred():
                    procs[node] = group.start(node, command)
            write_pids(run.run_dir, group)
            if run.live is not None:
                say(live_banner(run, procs[interfaces.LIVE_NODE]))
            if on_started is not None:
                on_started(dict(procs))
            main = main_process(run)
            simulator = procs[main]
            deadline = time.monotonic() + timeout
            progress_seen = 0
            while simulator.alive():
                if time.monotonic() > deadline:
                    failures.append(
                        f"{main} did not finish within {timeout:g} s (--timeout): stopped"
                    )
                    break
                fatal = False
                for node, proc in list(procs.items()):
                    if node == main or proc.alive():
                        continue
                    if node == interfaces.LIVE_NODE:  # the loop and the bag go on without it
                        failures.append(describe_exit(procs.pop(node)))
                        continue
                    is_controller = node.removesuffix("_controller") in CONTROLLERS
                    if is_controller and run.respawn and proc.popen.returncode != 2:
                        say(f"  {proc.name} exited with status {proc.popen.returncode}: respawning")
                        respawns.append(proc.name)
                        with signals.deferred():
                            procs[node] = group.start(f"{node}.{len(respawns)}", commands[node])
                        restarted.append((node, time.time(), procs[node]))
                        write_pids(run.run_dir, group)
                        segments |= track_shared_memory(run, domain_id, group)
                        continue
                    # A dead controller leaves the simulator's watchdog in charge; without the
                    # reference or the recorder, or before t = 0, the run cannot go on.
                    failures.append(describe_exit(procs.pop(node)))
                    fatal = fatal or not is_controller or startup_seconds is None
                if fatal:
                    break
                lines = log_lines(simulator)
                if startup_seconds is None and folder.started():
                    startup_seconds = time.monotonic() - started
                    segments |= track_shared_memory(run, domain_id, group)
                    sockets = open_sockets({p.name: p.pid for p in procs.values()}, domain_id)
                    say(network_banner(sockets, env.get(RANGE_ENV, "")))
                for line in [line for line in lines if "progress" in line][progress_seen:]:
                    say("  " + line.split("]: ", 1)[-1])
                    progress_seen += 1
                time.sleep(0.05)
            if simulator.popen.poll() not in (None, 0):
                failures.append(describe_exit(simulator))
        except StopRequestedError as stop:
            name = signal.Signals(stop.signum).name
            say(f"{name}: stopping the graph in order (twice more forces it)")
            status = stop.status
        finally:
            signals.stopping()
            try:
                stop_in_order(group)
            except ForcedStopError:
                killed = group.kill_all()
                say(f"forced stop: killed {', '.join(killed) or 'nothing'}")
                if run.bag_dir is not None:
                    say(f"the bag was not finalised: run `servo-sil bag repair {run.bag_dir}`")
                status = status or 137
            group.close()
    segments |= set(shm.recorded(folder.shm))
    if not any(proc.alive() for proc in group.processes):
        shm.clean(segments, domain_id)  # what killed nodes left in /dev/shm
    if not folder.trace.exists() and part_path(folder.trace).exists():
        finish_trace(folder.trace)  # the simulator was killed: keep the steps it streamed
    stats = folder.read_stats()
    for proc in group.processes:
        if proc.popen.returncode != 0 and not any(f.startswith(proc.name + " ") for f in failures):
            failures.append(describe_exit(proc))
    if startup_seconds is None:
        failures[:0] = missing_externals(run, failures)
    elif run.external:
        simulator_process = next(
            p for p in group.processes
            if p.name in (interfaces.SIMULATOR_NODE, interfaces.COMPOSED_PROCESS)
        )  # fmt: skip
        silent = silent_externals(run, log_lines(simulator_process))
        # Lockstep waits for every command: a watchdog to the end means the node is gone. In
        # real time a node that lags behind looks the same, so it is said, not counted a failure.
        (failures if run.clock_mode == "lockstep" else notes).extend(silent)
    from servo_sil.bag.writer import METADATA_FILE

    recording = None
    if run.bag_dir is not None and (run.bag_dir / METADATA_FILE).is_file():
        recording = without_external_topics(run, recording_accounting(run.run_dir, run.bag_dir))
        foreign = {t: pr for t, pr in recording.items() if pr[1] > pr[0]}
        if foreign:
            detail = ", ".join(f"{t} {r} recorded / {p} published" for t, (p, r) in foreign.items())
            failures.append(
                f"the bag holds messages this graph did not publish ({detail}): another graph"
                f" was live on ROS_DOMAIN_ID={domain_id} and mixed into this run; run again on"
                " a free domain (leave --domain-id out)"
            )
    elif run.bag_dir is not None and stats is not None:
        failures.append(f"the bag {run.bag_dir} was not finalised (no {METADATA_FILE})")
    changes = [AppliedChange.from_dict(c) for c in (stats or {}).get("changes", [])]
    if recording is not None and run.bag_dir is not None:
        changes = recorded_changes(run.bag_dir)
    simulator_log = log_lines(simulator) if restarted else []
    timings = [respawn_timing(node, at, log_lines(proc), simulator_log)
               for node, at, proc in restarted]  # fmt: skip
    if failures and status == 0:
        status = 1
    return RunOutcome(
        status, stats, run.bag_dir if run.record else None, run.run_dir, failures, respawns,
        startup_seconds, time.monotonic() - started, recording, changes,
        node_places(run, group), sockets, notes, timings,
    )  # fmt: skip


def live_banner(run: GraphRun, bridge: ManagedProcess) -> str:
    """Wait until the live bridge listens; the line that says where (SilError if it died)."""
    from servo_sil.live.bridge_node import wait_for_bridge

    ready = wait_for_bridge(run.folder.live_ready, 20.0, bridge)
    return (
        f"  live view: ws://{ready['address']}:{ready['port']} (Foxglove app: Open connection,"
        " Foxglove WebSocket)"
    )


def track_shared_memory(run: GraphRun, domain_id: int, group: ProcessGroup) -> set[str]:
    """The Fast DDS segments the run's nodes hold now, recorded (``servo_sil.shm``)."""
    held = shm.segments_held_by(proc.pid for proc in group.processes if proc.alive())
    known = set(shm.recorded(run.folder.shm)) | held
    shm.remember(known, run.folder.shm, shm.registry(domain_id))
    return known


def local_commands(run: GraphRun, commands: dict[str, list[str]]) -> dict[str, list[str]]:
    """The node commands this launcher starts: all but the external controllers'."""
    return {node: command for node, command in commands.items() if node not in run.external_nodes}


def without_external_topics(
    run: GraphRun, recording: dict[str, tuple[int, int]]
) -> dict[str, tuple[int, int]]:
    """The accounting without the external nodes' topics: what they published is not known here
    (their completeness shows in the bag itself: ``servo-sil bag info``, ``load_run``)."""
    topics = {t for name in run.external for t in interfaces.graph_topics([name])} - set(
        interfaces.graph_topics([])
    )
    return {topic: counts for topic, counts in recording.items() if topic not in topics}


def node_command_line(run: GraphRun, node: str, domain_id: int) -> str:
    """The ``servo-sil node`` command that starts ``node`` of this run on another host."""
    words = ["servo-sil", "node", node, "--domain-id", str(domain_id), "--case", run.case,
             "--clock", run.clock_mode]  # fmt: skip
    if run.control_period is not None:
        words += ["--control-period", f"{run.control_period:g}"]
    discovery = run.discovery
    if not discovery.loopback_only:
        words += ["--discovery-range", discovery.range]
    words += [f"--set {name}={value}" for name, value in run.overrides.items()]
    return " ".join(words)


def external_instructions(run: GraphRun, domain_id: int) -> list[str]:
    """What the run says about its external controllers before it waits for them."""
    if not run.external:
        return []
    timeout = graph_defaults(run.overrides)["startup_timeout"]
    lines = [
        f"waiting up to {timeout} s for the external node(s) {', '.join(run.external_nodes)};"
        " start each on its host with:"
    ]
    peer_hint = " --peer THIS_HOST" if run.discovery.peers else ""
    lines += [
        f"  {node_command_line(run, node, domain_id)}{peer_hint}" for node in run.external_nodes
    ]
    return lines


def missing_externals(run: GraphRun, failures: list[str]) -> list[str]:
    """One line per external controller whose command topic never got its publisher."""
    text = "\n".join(failures)
    return [
        f"external node {node} did not join the graph within startup_timeout"
        f" (no publisher on {interfaces.command_topic(name)}): is it running, on the same"
        " ROS_DOMAIN_ID, with discovery that reaches this host?"
        for name, node in zip(run.external, run.external_nodes, strict=True)
        if f"{interfaces.command_topic(name)}: 0/" in text
    ]


def silent_externals(run: GraphRun, simulator_log: list[str]) -> list[str]:
    """External controllers that stopped answering and never came back (the simulator's watchdog
    held zero torque to the end): the launcher cannot see their process, only that."""
    lost = []
    for name, node in zip(run.external, run.external_nodes, strict=True):
        events = [line for line in simulator_log
                  if f"no fresh command from {name} " in line or f"commands from {name} resumed"
                  in line]  # fmt: skip
        if events and "no fresh command" in events[-1]:
            where = events[-1].split(" at step ", 1)[-1].split(":", 1)[0]
            lost.append(
                f"external node {node} stopped answering in time at step {where} and never"
                " caught up: the watchdog held zero torque to the end of the run (the node died"
                " or lost its link" + ("" if run.clock_mode == "lockstep" else
                                       ", or lags by more than command_timeout") + ")"
            )  # fmt: skip
    return lost


def node_places(run: GraphRun, group: ProcessGroup) -> dict[str, str]:
    """Node -> where it ran: this host with its pid(s), or external."""
    host = socket.gethostname()
    places: dict[str, str] = {}
    for proc in group.processes:
        node = proc.name.split(".", 1)[0]
        places[node] = (f"{places[node]}, {proc.pid}" if node in places
                        else f"this host ({host}), pid {proc.pid}")  # fmt: skip
    for node in run.external_nodes:
        places[node] = "external (servo-sil node on its own host; not started by this run)"
    return places


def write_pids(run_dir: Path, group: ProcessGroup) -> None:
    """``pids.json``: every process the run started, by name (respawned ones included)."""
    pids = {proc.name: proc.pid for proc in group.processes}
    RunFolder(run_dir).pids.write_text(json.dumps(pids, indent=2))


def stop_in_order(group: ProcessGroup) -> None:
    """Simulator first, then controllers and reference, the recorder last (bag finalised)."""
    order = sorted(
        group.processes,
        key=lambda p: (
            0 if p.name.startswith((interfaces.SIMULATOR_NODE, interfaces.COMPOSED_PROCESS))
            else 2 if p.name.startswith(interfaces.RECORDER_NODE) else 1
        ),
    )  # fmt: skip
    recording = any(p.name.startswith(interfaces.RECORDER_NODE) and p.alive() for p in order)
    # With a recorder, each node waits for its acknowledgements before it exits
    # (node_support.wait_for_acknowledgements), and the recorder drains its queues
    # (recorder_node.drain): both bounded by RECORDER_DRAIN_LIMIT.
    grace = interfaces.RECORDER_DRAIN_LIMIT + 5.0 if recording else 5.0
    for proc in order:
        if proc.name.startswith(interfaces.RECORDER_NODE) and proc.alive():
            time.sleep(0.3)  # let the last messages of the graph reach the recorder
        group.stop(proc, grace=grace)


def describe_exit(proc: ManagedProcess) -> str:
    """'node exited with status N' plus the tail of its log, for the user."""
    code = proc.popen.returncode
    how = (
        f"was killed by signal {-code}"
        if code is not None and code < 0
        else f"exited with status {code}"
    )
    tail = proc.log_tail(8)
    where = f" (log: {proc.log_path})" if proc.log_path else ""
    return f"{proc.name} {how}{where}" + ("\n    " + tail.replace("\n", "\n    ") if tail else "")


def log_lines(proc: ManagedProcess) -> list[str]:
    """Lines of the simulator's log so far."""
    if proc.log_path is None or not proc.log_path.exists():
        return []
    return proc.log_path.read_text(errors="replace").splitlines()
