"""The start of a run, before any process: the run folder, each node's parameters, the process
commands and their environment, all derived from the :class:`~servo_sil.graph.spec.RunSpec`."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from servo_sil import events, interfaces
from servo_sil.graph.params_file import write_params_file
from servo_sil.graph.processes import node_command, ros_environment
from servo_sil.graph.spec import RunSpec, node_parameters
from servo_sil.graph.versions import run_versions

SIMULATOR_MODULE = "servo_sim.nodes.simulator"
REFERENCE_MODULE = "servo_sim.nodes.reference"
RECORDER_MODULE = "servo_sil.bag.recorder_node"
LIVE_MODULE = "servo_sil.live.bridge_node"
COMPOSED_MODULE = "servo_sil.graph.composed"


def controller_module(name: str) -> str:
    """Python module of a controller's node executable."""
    return f"servo_control.nodes.{name}"


def run_settings(spec: RunSpec, domain_id: int) -> dict[str, Any]:
    """What a run records (``settings.json``, the bag): its spec (every parameter value, what
    differs from the case), where it ran, the versions, and for the tools a flat summary
    (controller, case, clock, Ts, the schedule's steps)."""
    settings = spec.settings
    versions = run_versions()
    return {
        "run_name": spec.name,
        "controller": spec.controller,
        "controllers": spec.controllers,
        "case": spec.case,
        "clock_mode": spec.clock_mode,
        "layout": spec.layout,
        "control_period": settings.control_period,
        "substep": settings.substep,
        "duration": settings.duration,
        "schedule": [
            {**change.to_dict(), "step": change.step(settings.control_period)}
            for change in spec.schedule
        ],
        "ros_domain_id": domain_id,
        "namespace": spec.namespace,
        "network": spec.discovery.settings(),
        "external": list(spec.external),
        "git_revision": versions["git_revision"],
        "versions": versions,
        "started": datetime.now().isoformat(timespec="seconds"),
        "spec": {**spec.to_json(), "domain_id": domain_id},
    }


def write_launch_parameters(spec: RunSpec, settings: Mapping[str, Any], path: Path) -> Path:
    """One parameter file with a section per node: exactly the parameters that node is given
    (:func:`~servo_sil.graph.spec.node_parameters`)."""
    sections = {
        spec.names.node(node): {"ros__parameters": values}
        for node, values in node_parameters(spec, settings).items()
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(sections, sort_keys=False))
    return path


def write_run_folder(spec: RunSpec, domain_id: int) -> dict[str, Any]:
    """Fill the run folder (claimed empty: ``servo_sil.graph.claim``) with what the run records
    before it starts (``settings.json``, ``spec.json``, the parameter file of the nodes, a copy
    of ``--params-file``); returns the settings."""
    folder = spec.folder
    folder.path.mkdir(parents=True, exist_ok=True)
    settings = run_settings(spec, domain_id)
    folder.settings.write_text(json.dumps(settings, indent=2))
    folder.spec.write_text(json.dumps(settings["spec"], indent=2))
    if spec.gains:
        write_params_file(spec.gains, folder.params_file, str(spec.params_file))
    write_launch_parameters(spec, settings, folder.launch_params)
    return settings


def node_arguments(spec: RunSpec) -> dict[str, tuple[str, list[str]]]:
    """Module and ROS arguments of every node of the run, in start order."""
    arguments = ["--params-file", str(spec.folder.launch_params)]
    arguments += interfaces.namespace_arguments(spec.namespace)  # every node, the bridge too
    modules = {
        interfaces.RECORDER_NODE: RECORDER_MODULE,
        interfaces.REFERENCE_NODE: REFERENCE_MODULE,
        interfaces.SIMULATOR_NODE: SIMULATOR_MODULE,
        **{interfaces.controller_node_name(c): controller_module(c) for c in spec.controllers},
    }
    return {node: (modules[node], list(arguments)) for node in node_parameters(spec, {})}


def write_composed_spec(entries: Sequence[tuple[str, Sequence[str]]], path: Path) -> Path:
    """Write the node list of a composed process (node name, its ros args)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([{"node": n, "ros_args": list(a)} for n, a in entries], indent=2))
    return path


def node_commands(spec: RunSpec) -> dict[str, list[str]]:
    """Command line of every process of the run, in start order, the external controllers'
    left out (they are started elsewhere, by ``servo-sil exec``).

    ``separate``: one process per node. ``composed``: one :mod:`servo_sil.graph.composed`
    process, and the recorder in it or in a process of its own (``RunSpec.recorder_joins``,
    docs/graph.md).
    """
    nodes = {
        name: value
        for name, value in node_arguments(spec).items()
        if name not in spec.external_nodes
    }
    commands: dict[str, list[str]] = {}
    if spec.live is not None:  # first: listening before the graph starts
        from servo_sil.live.bridge_node import bridge_arguments

        live = spec.live
        arguments = bridge_arguments(live.port, live.address, live.max_rate, spec.folder.live_ready)
        arguments += interfaces.namespace_arguments(spec.namespace)
        commands[interfaces.LIVE_NODE] = node_command(LIVE_MODULE, arguments)
    if spec.layout == "separate":
        commands.update({name: node_command(module, a) for name, (module, a) in nodes.items()})
        return commands
    if interfaces.RECORDER_NODE in nodes and not spec.recorder_joins:
        module, arguments = nodes.pop(interfaces.RECORDER_NODE)
        commands[interfaces.RECORDER_NODE] = node_command(module, arguments)
    entries = [(name, arguments) for name, (_, arguments) in nodes.items()]
    composed = write_composed_spec(entries, spec.folder.composed)
    commands[interfaces.COMPOSED_PROCESS] = [*node_command(COMPOSED_MODULE), str(composed)]
    return commands


def run_environment(spec: RunSpec, domain_id: int) -> dict[str, str]:
    """The environment of the run's processes: the domain, discovery, log and count folders,
    the events folder, and in real time the SCHED_FIFO priority."""
    folder = spec.folder
    discovery = spec.discovery
    env = ros_environment(domain_id, folder.ros_log, discovery.range, peers=discovery.peers)
    env[interfaces.COUNTS_DIR_ENV] = str(folder.published)
    env[events.EVENTS_DIR_ENV] = str(folder.events)
    env.pop(interfaces.REALTIME_PRIORITY_ENV, None)
    if spec.clock_mode == "realtime":
        env[interfaces.REALTIME_PRIORITY_ENV] = str(spec.graph.realtime_priority)
    return env
