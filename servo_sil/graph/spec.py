"""One run of the graph, resolved and checked once: :class:`RunSpec`.

:class:`GraphRun` holds what was asked (the ``servo-sil run`` options, or a test's keywords);
:func:`resolve` turns it into a :class:`RunSpec`: the closed loop (:class:`LoopSpec`: plant,
settings, every law, the schedule), the graph settings, the clock, the process layout, the
network, the bag and the live view. Every refusal of bad input happens in :func:`resolve`,
before any process starts, in one line that names the option or parameter, the value and what
is allowed. The spec is immutable; :meth:`RunSpec.to_json` is what ``runs/<name>/spec.json`` and
the bag hold, and :func:`rerun` makes a spec from it again, so a recorded run can be run again
exactly (``servo-sil run --spec FILE``, ``--from-bag BAG``).

Each node gets its part of the spec and nothing else (:func:`node_parameters`): the simulator the
plant, the settings, the multiplexer's and its graph settings; a controller its law's
parameters, the sample period and its graph settings; the reference the sample period, the
duration and its graph settings; the recorder where to write and the spec itself.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from types import MappingProxyType
from typing import Any

from servo_control.registry import CONTROLLERS, controller_kind
from servo_sil import interfaces
from servo_sil.errors import SilError
from servo_sil.graph.overrides import check_overrides
from servo_sil.graph.params_file import gains_for
from servo_sil.graph.run_folder import RunFolder
from servo_sil.memory import format_bytes, require_memory
from servo_sil.network.dds import Discovery
from servo_sil.ros.graph_settings import NODE_SETTINGS, GraphSettings, graph_defaults
from servo_sim.loop_spec import LoopSpec, resolve_loop
from servo_sim.parameters import CASES, ParameterError, SimulationSettings, build
from servo_sim.schedule import (
    ACTIVE_CONTROLLER,
    SIMULATOR_NODE,
    ParameterChange,
    Scalar,
    Schedule,
)

#: Version of the JSON form of a spec (``spec.json``, the bag's ``spec``).
SPEC_FORMAT = 1

#: Composed layout: whether the recorder joins the composed process by default, per clock mode
#: (``servo-sil bench`` measures both in lockstep, see docs/graph.md). In lockstep it joins: the
#: loop then publishes to no other process, which measured faster. In real time it keeps its own
#: process: writing and compressing a bag chunk in the loop's thread would delay that tick.
RECORDER_JOINS: dict[str, bool] = {"lockstep": True, "realtime": False}

#: Memory the simulator's statistics grow by per step (latency and lateness samples, bytes).
SIMULATOR_BYTES_PER_STEP = 64
#: Disk per step: the trace (5 doubles streamed, then the .npz with its source strings).
TRACE_BYTES_PER_STEP = 112
#: Disk per step and controller of a bag: 145 B measured for a one-controller run (4.5 s,
#: 571 kB: state, reference, clock, applied torque, command, internals), counted per controller
#: as an upper bound.
BAG_BYTES_PER_STEP = 145

#: A run's name: a plain folder name under runs/ and bags/ (a letter, digit or '_' first, so
#: never '.', '..', a hidden name or an option; at most 100 characters).
NAME_PATTERN = r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}"


def default_root(kind: str) -> Path:
    """``$SERVO_SIL_RUNS_ROOT`` / ``$SERVO_SIL_BAGS_ROOT``, else ``./runs`` and ``./bags``."""
    return Path(os.environ.get(f"SERVO_SIL_{kind.upper()}_ROOT", Path.cwd() / kind))


@dataclass(frozen=True)
class LiveOptions:
    """The live view of a run (``--live``): port, bind address, per-topic rate limit (Hz)."""

    port: int
    address: str = "127.0.0.1"
    max_rate: float = 100.0


class Placement:
    """Where a run goes: its folder under ``runs_root``, its bag (``bag``, else under
    ``bags_root``; none without ``record``); ``overwrite``: an earlier run of the name is
    replaced whole (:mod:`servo_sil.graph.claim`), else the name is refused."""

    name: str | None
    record: bool
    bag: Path | None
    runs_root: Path
    bags_root: Path
    overwrite: bool

    @property
    def run_dir(self) -> Path:
        return self.runs_root / str(self.name)

    @property
    def folder(self) -> RunFolder:
        """The run folder's files (:class:`servo_sil.graph.run_folder.RunFolder`)."""
        return RunFolder(self.run_dir)

    @property
    def bag_dir(self) -> Path | None:
        if not self.record:
            return None
        return self.bag if self.bag is not None else self.bags_root / str(self.name)


@dataclass
class GraphRun(Placement):
    """What was asked for one SIL run (the ``servo-sil run`` options); :func:`resolve` checks it
    and makes the :class:`RunSpec` the launcher runs."""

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
    #: The graph's namespace (``--namespace``): every node and topic under it; "": none.
    namespace: str = ""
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
    #: ``--set``: values by parameter name, for every node that declares the name.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Parameter changes at simulation times (``--set-at``); ``switch_at``/``switch_to`` add one.
    schedule: Schedule = field(default_factory=Schedule)
    live: LiveOptions | None = None
    params_file: Path | None = None
    runs_root: Path = field(default_factory=lambda: default_root("runs"))
    bags_root: Path = field(default_factory=lambda: default_root("bags"))
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.name is None:
            stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
            base = f"{self.controller}_{self.case}_{self.clock_mode}_{stamp}"
            self.name = free_name(base, self.runs_root, self.bags_root)

    def spec(self) -> RunSpec:
        """The checked spec of this run (:func:`resolve`)."""
        return resolve(self)


@dataclass(frozen=True)
class RunSpec(Placement):
    """Everything that defines one SIL run, resolved and checked (see the module docstring).

    ``overrides`` keeps the ``--set`` values as given (their effect is in ``loop`` and
    ``graph``); ``gains`` the ``--params-file``'s, by law, with its path in ``params_file``.
    The last group says where the run goes, not what it does: a rerun gets a new name and
    domain.
    """

    loop: LoopSpec
    graph: GraphSettings
    clock_mode: str
    layout: str
    recorder_joins: bool
    respawn: bool
    external: tuple[str, ...]
    discovery: Discovery
    record: bool
    live: LiveOptions | None
    timeout: float
    overrides: Mapping[str, Scalar]
    gains: Mapping[str, Mapping[str, float]]
    params_file: str | None
    name: str
    runs_root: Path
    bags_root: Path
    bag: Path | None = None
    domain_id: int | None = None
    namespace: str = ""
    overwrite: bool = False

    def __post_init__(self) -> None:
        if not re.fullmatch(NAME_PATTERN, self.name):
            raise SilError(f"run name {self.name!r}: use letters, digits, '_', '-', '.' only")
        try:  # "robot1" -> "/robot1"; "" and "/": none
            object.__setattr__(self, "namespace", interfaces.check_namespace(self.namespace))
        except ValueError as error:
            raise SilError(f"--namespace: {error}") from None
        object.__setattr__(self, "overrides", MappingProxyType(dict(self.overrides)))
        object.__setattr__(
            self, "gains", MappingProxyType({k: dict(v) for k, v in self.gains.items()})
        )

    # -- what runs ---------------------------------------------------------------------------
    @property
    def controller(self) -> str:
        """The law active from t = 0."""
        return self.loop.active

    @property
    def controllers(self) -> list[str]:
        """Every controller process of the run, the active one first."""
        return list(self.loop.controllers)

    @property
    def case(self) -> str:
        return self.loop.case

    @property
    def settings(self) -> SimulationSettings:
        return self.loop.settings

    @property
    def schedule(self) -> Schedule:
        return self.loop.schedule

    @property
    def duration(self) -> float:
        return self.loop.settings.duration

    @property
    def names(self) -> interfaces.GraphNames:
        """The full names of the run's topics and nodes (under its namespace)."""
        return interfaces.GraphNames(self.namespace)

    @property
    def external_nodes(self) -> list[str]:
        """Node names of the controllers that run elsewhere (started by ``servo-sil exec``)."""
        return [interfaces.controller_node_name(name) for name in self.external]

    @property
    def main_process(self) -> str:
        """The process whose exit ends the run: the simulator's own, or the composed one."""
        composed = self.layout == "composed"
        return interfaces.COMPOSED_PROCESS if composed else interfaces.SIMULATOR_NODE

    # -- the JSON form -----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """Plain data: ``spec.json``, the bag's ``spec`` (read back by :func:`rerun`)."""
        return {
            "format": SPEC_FORMAT,
            "name": self.name,
            "loop": self.loop.to_json(),
            "graph": dataclasses.asdict(self.graph),
            "clock_mode": self.clock_mode,
            "layout": self.layout,
            "recorder_joins": self.recorder_joins,
            "respawn": self.respawn,
            "external": list(self.external),
            "network": {"range": self.discovery.range, "peers": list(self.discovery.peers)},
            "record": self.record,
            "live": None if self.live is None else dataclasses.asdict(self.live),
            "timeout": self.timeout,
            "overrides": dict(self.overrides),
            "gains": {name: dict(values) for name, values in self.gains.items()},
            "params_file": self.params_file,
            "domain_id": self.domain_id,
            "namespace": self.namespace,
        }


# -- resolve -----------------------------------------------------------------------------------
def _choice(what: str, value: str, choices: tuple[str, ...] | list[str]) -> str:
    if value not in choices:
        raise SilError(f"unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


def _schedule_of(run: GraphRun) -> Schedule:
    """``--set-at`` changes plus the one of ``--switch-at T --to C``."""
    if (run.switch_at is None) != (run.switch_to is None):
        raise SilError("--switch-at and --to go together")
    schedule = run.schedule
    if run.switch_at is not None and run.switch_to is not None:
        switch = ParameterChange(
            float(run.switch_at), SIMULATOR_NODE, ACTIVE_CONTROLLER, run.switch_to
        )
        if switch not in schedule.changes:
            schedule = Schedule((*schedule.changes, switch))
    for target in schedule.switch_targets():
        if target not in CONTROLLERS:
            raise SilError(
                f"--set-at {SIMULATOR_NODE}:{ACTIVE_CONTROLLER}={target}: unknown controller;"
                f" choose one of {', '.join(CONTROLLERS)}"
            )
    return schedule


def option_values(run: GraphRun) -> dict[str, Any]:
    """Values by parameter name the options give (``--duration``, ``--control-period``,
    ``--substep``, ``--rt-priority``, real time's newest-state queue), then ``--set``: it wins."""
    values: dict[str, Any] = {}
    if run.duration is not None:
        values["duration"] = float(run.duration)
    if run.control_period is not None:
        values["control_period"] = float(run.control_period)
        values["substep"] = float(run.control_period)
    if run.substep is not None:
        values["substep"] = float(run.substep)
    if run.clock_mode == "realtime":
        values["state_queue_depth"] = 1  # realtime controllers answer the newest state only
    if run.realtime_priority is not None:
        values["realtime_priority"] = int(run.realtime_priority)
    return {**values, **run.overrides}


def resolve(run: GraphRun) -> RunSpec:
    """The checked :class:`RunSpec` of what ``run`` asks (see the module docstring).

    Raises
    ------
    SilError, ParameterError
        The first thing that is wrong, in one line: an unknown controller, case, clock or
        layout, a parameter value outside its range, a scheduled change that cannot be applied,
        a run that would not fit in memory or on the disk, a bag folder that exists already.
    """
    for name in (run.controller, *run.standby):
        controller_kind(name)
    case = _choice("case", run.case, list(CASES))
    clock = _choice("clock", run.clock_mode, interfaces.CLOCK_MODES)
    layout = _choice(
        "layout", run.layout or ("separate" if run.respawn else "composed"), interfaces.LAYOUTS
    )
    if run.respawn and layout == "composed":
        raise SilError(
            "--respawn restarts a dead controller process: use it with --layout separate"
        )
    schedule = _schedule_of(run)
    gains = gains_for(run.params_file, [run.controller, *run.standby, *schedule.switch_targets()])
    overrides = check_overrides(run.overrides)
    values = option_values(dataclasses.replace(run, overrides=overrides))
    loop = resolve_loop(case, [run.controller, *run.standby], values, gains, schedule)
    graph = build(GraphSettings, graph_defaults(values), "config/graph.yaml")
    name = check_name(str(run.name))  # after the parameter file's warnings, before anything
    strangers = [c for c in run.external if c not in loop.controllers]
    if strangers:
        raise SilError(
            f"--external {' '.join(strangers)}: not a controller of this run"
            f" ({', '.join(loop.controllers)}); name the run's --controller, --standby or --to"
        )
    joins = RECORDER_JOINS[clock] if run.recorder_joins is None else run.recorder_joins
    spec = RunSpec(
        loop=loop,
        graph=graph,
        clock_mode=clock,
        layout=layout,
        recorder_joins=joins,
        respawn=run.respawn,
        external=tuple(run.external),
        discovery=Discovery.from_options(run.discovery_range, run.peers),
        record=run.record,
        live=run.live,
        timeout=run.timeout if run.timeout is not None else 60.0 + 30.0 * loop.settings.duration,
        overrides=overrides,
        gains=gains,
        params_file=None if run.params_file is None else str(run.params_file),
        name=name,
        runs_root=run.runs_root,
        bags_root=run.bags_root,
        bag=run.bag,
        domain_id=run.domain_id,
        namespace=run.namespace,
        overwrite=run.overwrite,
    )
    check_resources(spec)
    return spec


def free_name(base: str, runs_root: Path, bags_root: Path) -> str:
    """``base``, or ``base_2``, ``base_3``, ... for a generated name whose run or bag folder
    exists (two runs started in one second); the claim at the start is what is atomic."""
    name, count = base, 1
    while (runs_root / name).exists() or (bags_root / name).exists():
        count += 1
        name = f"{base}_{count}"
    return name


def check_name(name: str) -> str:
    """``name`` if it is a plain run name (:data:`NAME_PATTERN`), else SilError."""
    if not re.fullmatch(NAME_PATTERN, name):
        raise SilError(
            f"run name {name!r}: use letters, digits, '_', '-' and '.', starting with a letter,"
            " a digit or '_' (at most 100 characters)"
        )
    return name


def check_resources(spec: RunSpec) -> None:
    """Refuse a run whose name is used (its run or bag folder exists; unless ``overwrite``),
    whose statistics would not fit in memory or whose bag and trace would not fit on the disk
    (SilError saying how much and what to do). The claim of the name is atomic only when the
    run starts (:mod:`servo_sil.graph.claim`); this refuses it before anything is done."""
    if not spec.overwrite and spec.run_dir.exists():
        raise SilError(
            f"run name {spec.name!r} is used already ({spec.run_dir} exists): choose another"
            " --name, or --overwrite to replace that run (its folder and bag)"
        )
    if not spec.overwrite and spec.bag_dir is not None and spec.bag_dir.exists():
        raise SilError(
            f"bag folder {spec.bag_dir} exists already: choose another --name or --bag, or"
            " --overwrite to replace it"
        )
    steps = spec.settings.duration / spec.settings.control_period
    hint = "shorten --duration (or lengthen --control-period)"
    what = f"a run of {steps:.3g} steps"
    require_memory(steps * SIMULATOR_BYTES_PER_STEP, f"{what} (simulator statistics)", hint)
    needed = steps * (
        TRACE_BYTES_PER_STEP + BAG_BYTES_PER_STEP * len(spec.controllers) * spec.record
    )
    folder = spec.bag_dir if spec.bag_dir is not None else spec.run_dir
    existing = next((p for p in (folder, *folder.parents) if p.exists()), Path("/"))
    free = shutil.disk_usage(existing).free
    if needed > free:
        raise SilError(
            f"{what} would write about {format_bytes(needed)} (bag and trace) but"
            f" {existing} has {format_bytes(free)} free: {hint}, or --no-bag"
        )


# -- a recorded spec, again --------------------------------------------------------------------
def _rerun_place(
    data: Mapping[str, Any], name: str | None, runs_root: Path | None, bags_root: Path | None
) -> tuple[str, Path, Path]:
    """The name and folders of a rerun (default name: the recorded one, ``_rerun`` and a time
    stamp)."""
    runs_root = runs_root or default_root("runs")
    bags_root = bags_root or default_root("bags")
    if name is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        name = free_name(f"{data['name']}_rerun_{stamp}", runs_root, bags_root)
    return name, runs_root, bags_root


def spec_from_json(
    data: Mapping[str, Any],
    name: str | None = None,
    runs_root: Path | None = None,
    bags_root: Path | None = None,
    bag: Path | None = None,
    domain_id: int | None = None,
    namespace: str = "",
    overwrite: bool = False,
) -> RunSpec:
    """The spec of a recorded run's ``spec`` (``spec.json``, the bag), under a new ``name``
    (default: the recorded one with ``_rerun`` and a time stamp), checked as :func:`resolve`
    checks options. Where it runs (domain, namespace) is the caller's, not the record's."""
    if data.get("format") != SPEC_FORMAT:
        raise SilError(
            f"not a run spec of format {SPEC_FORMAT} (got format {data.get('format')!r}): record"
            " the run again with this version"
        )
    try:
        loop = LoopSpec.from_json(data["loop"])
        # A spec recorded before a setting existed runs with the setting's default.
        graph = build(GraphSettings, {**graph_defaults(), **data["graph"]}, "spec graph")
        network = data.get("network") or {}
        live = data.get("live")
        name, runs_root, bags_root = _rerun_place(data, name, runs_root, bags_root)
        spec = RunSpec(
            loop=loop,
            graph=graph,
            clock_mode=_choice("clock", str(data["clock_mode"]), interfaces.CLOCK_MODES),
            layout=_choice("layout", str(data["layout"]), interfaces.LAYOUTS),
            recorder_joins=bool(data["recorder_joins"]),
            respawn=bool(data["respawn"]),
            external=tuple(data.get("external", ())),
            discovery=Discovery(
                str(network.get("range", "LOCALHOST")), tuple(network.get("peers", ()))
            ),
            record=bool(data["record"]),
            live=None if live is None else LiveOptions(**live),
            timeout=float(data["timeout"]),
            overrides=check_overrides(data.get("overrides", {})),
            gains=data.get("gains", {}),
            params_file=data.get("params_file"),
            name=name,
            runs_root=runs_root,
            bags_root=bags_root,
            bag=bag,
            domain_id=domain_id,
            namespace=namespace,
            overwrite=overwrite,
        )
    except (KeyError, TypeError, ValueError) as error:
        if isinstance(error, ParameterError):
            raise
        raise SilError(f"not a run spec: missing or malformed {error}") from None
    check_name(spec.name)
    check_resources(spec)
    return spec


def read_spec_file(path: Path) -> dict[str, Any]:
    """The JSON of a ``spec.json`` (SilError for a missing or malformed file)."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as error:
        raise SilError(f"--spec {path}: {error.strerror}") from None
    except ValueError as error:
        raise SilError(f"--spec {path}: not JSON ({error})") from None
    if not isinstance(data, dict):
        raise SilError(f"--spec {path}: not a run spec (a JSON object)")
    return data


def recorded_spec(bag: Path) -> dict[str, Any]:
    """The spec a bag's run recorded (SilError if the bag has none: recorded before specs)."""
    from servo_sil.bag.reader import read_settings

    settings = read_settings(bag) or {}
    spec = settings.get("spec")
    if not isinstance(spec, dict):
        raise SilError(
            f"{bag}: the bag holds no run spec (recorded by an older version); rerun it from its"
            " options instead"
        )
    return spec


# -- each node its part --------------------------------------------------------------------
def expected_graph(spec: RunSpec) -> dict[str, list[int]]:
    """Topic (full name) -> [min publishers, min subscribers] the simulator waits for before
    t = 0."""
    recorder = 1 if spec.record else 0
    n = len(spec.controllers)
    names = spec.names
    graph = {
        names.joint_states: [1, n + recorder],
        names.reference: [1, n + recorder],
        names.clock: [1, 1 + recorder],
        names.applied_effort: [1, recorder],
    }
    for name in spec.controllers:
        graph[names.command(name)] = [1, 1 + recorder]
        graph[names.internals(name)] = [1, recorder]
    graph[names.parameter_changes] = [1 + n, recorder]
    return graph


def _graph_values(spec: RunSpec, node_kind: str) -> dict[str, Any]:
    values = dataclasses.asdict(spec.graph)
    return {name: values[name] for name in NODE_SETTINGS[node_kind]}


def simulator_parameters(spec: RunSpec) -> dict[str, Any]:
    """The simulator's part: plant, settings, multiplexer, schedule, files, graph settings."""
    folder = spec.folder
    return {
        **dataclasses.asdict(spec.loop.plant),
        **dataclasses.asdict(spec.settings),
        **_graph_values(spec, "simulator"),
        "publish_rate": 0.0,  # the joint states every control period
        "use_sim_time": False,  # the simulator makes the simulation time
        "clock_mode": spec.clock_mode,
        "active_controller": spec.controller,
        "controllers": spec.controllers,
        "schedule": spec.schedule.for_node(interfaces.SIMULATOR_NODE).to_json(),
        "expected_graph": json.dumps(expected_graph(spec)),
        "stats_file": str(folder.stats),
        "ready_file": str(folder.ready),
        "trace_file": str(folder.trace),
    }


def controller_parameters(spec: RunSpec, name: str) -> dict[str, Any]:
    """Controller ``name``'s part: its law, the sample period, its graph settings, schedule."""
    node = interfaces.controller_node_name(name)
    return {
        **dataclasses.asdict(spec.loop.laws[name]),
        "control_period": spec.settings.control_period,
        **_graph_values(spec, "controller"),
        "use_sim_time": True,
        "schedule": spec.schedule.for_node(node).to_json(),
    }


def reference_parameters(spec: RunSpec) -> dict[str, Any]:
    """The reference's part: the sample period, the duration, its graph settings."""
    return {
        "control_period": spec.settings.control_period,
        "duration": spec.settings.duration,
        **_graph_values(spec, "reference"),
        "use_sim_time": True,
    }


def recorder_parameters(spec: RunSpec, settings: Mapping[str, Any]) -> dict[str, Any]:
    """The recorder's part: the bag folder, the topics, the run's settings (with its spec)."""
    return {
        "output": str(spec.bag_dir),
        "topics": list(spec.names.run_topics(spec.controllers)),
        "settings_json": json.dumps(dict(settings)),
    }


def node_parameters(spec: RunSpec, settings: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Node name -> the parameters it is given, in start order (recorder first when recording).

    ``settings`` is what the bag records (:func:`servo_sil.graph.launch.run_settings`).
    """
    nodes: dict[str, dict[str, Any]] = {}
    if spec.record:
        nodes[interfaces.RECORDER_NODE] = recorder_parameters(spec, settings)
    nodes[interfaces.REFERENCE_NODE] = reference_parameters(spec)
    for name in spec.controllers:
        nodes[interfaces.controller_node_name(name)] = controller_parameters(spec, name)
    nodes[interfaces.SIMULATOR_NODE] = simulator_parameters(spec)
    return nodes
