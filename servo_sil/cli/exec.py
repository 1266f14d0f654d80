"""``servo-sil exec EXECUTABLE``: one node of the graph, the ``ros2 run`` counterpart.

The node gets exactly the parameters ``servo-sil run`` would give it (the same config files and
generated parameter file, written to ``runs/<name>/``), the same environment rules (loopback only
unless ``--discovery-range`` or ``--peer`` open it, with a warning line) and runs in the
foreground until it ends or is stopped with SIGINT or SIGTERM. Typical use: the controller on a
target board, the rest of the graph on a workstation started with ``servo-sil run --external``.

The former spelling ``servo-sil node EXECUTABLE`` still works in this release, with a warning
(``servo-sil node`` now inspects nodes, like ``ros2 node``).
"""

from __future__ import annotations

import argparse
import os
import sys
from datetime import datetime

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.cli.arguments import add_domain_id_argument, add_set_argument, positive_float
from servo_sil.cli.run import add_namespace_argument, add_network_arguments, network_fields
from servo_sil.errors import SilError
from servo_sil.graph.overrides import parse_overrides
from servo_sil.graph.prepare import node_commands, run_environment, write_run_folder
from servo_sil.graph.spec import GraphRun, resolve
from servo_sim.parameters import CASES


def executables() -> list[str]:
    """Node executables of the package (console scripts of pyproject.toml), live bridge aside."""
    return [
        interfaces.RECORDER_NODE,
        interfaces.REFERENCE_NODE,
        *(interfaces.controller_node_name(name) for name in CONTROLLERS),
        interfaces.SIMULATOR_NODE,
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``exec``."""
    parser.add_argument(
        "executable",
        choices=executables(),
        metavar="EXECUTABLE",
        help=f"one of {', '.join(executables())}",
    )
    parser.add_argument("--case", choices=sorted(CASES), default="nominal")
    parser.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default="asmc",
        help="active controller (for the simulator, reference and recorder)",
    )
    parser.add_argument(
        "--clock",
        choices=interfaces.CLOCK_MODES,
        default="lockstep",
        help="the run's clock mode (realtime: controllers answer the newest state)",
    )
    parser.add_argument("--control-period", type=positive_float, help="Ts, s (config: 1e-3)")
    add_domain_id_argument(parser, "ROS_DOMAIN_ID of the run to join (default: $ROS_DOMAIN_ID)")
    add_namespace_argument(parser)
    add_network_arguments(parser)
    parser.add_argument("--name", help="folder under runs/ for its parameter file and ROS logs")
    add_set_argument(
        parser, "override a parameter the node declares, e.g. --set filter_time_constant=0.02"
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the command and environment, start nothing"
    )


def domain_of(args: argparse.Namespace) -> int:
    """``--domain-id``, else ``$ROS_DOMAIN_ID``; a clear error without either."""
    if args.domain_id is not None:
        return int(args.domain_id)
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        raise SilError(
            "give --domain-id N: the ROS_DOMAIN_ID that `servo-sil run` printed on its first line"
        )
    try:
        return int(text)
    except ValueError:
        raise SilError(f"ROS_DOMAIN_ID={text!r} is not a number; give --domain-id N") from None


def graph_run_for(args: argparse.Namespace) -> GraphRun:
    """The run whose ``args.executable`` node this is."""
    controller = args.executable.removesuffix("_controller")
    if controller not in CONTROLLERS:
        controller = args.controller
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return GraphRun(
        controller=controller,
        case=args.case,
        clock_mode=args.clock,
        record=args.executable == interfaces.RECORDER_NODE,
        layout="separate",  # one node, as in the separate layout
        name=args.name or f"node_{args.executable}_{stamp}_{os.getpid()}",
        control_period=args.control_period,
        domain_id=domain_of(args),
        **network_fields(args),
        overrides=parse_overrides(args.set),
        overwrite=True,  # a node started again writes its parameters again (like ros2 run)
    )


def run(args: argparse.Namespace) -> int:
    """Write the node's parameters, then become the node (exec), like ``ros2 run``."""
    spec = resolve(graph_run_for(args))
    assert spec.domain_id is not None
    write_run_folder(spec, spec.domain_id)
    command = node_commands(spec)[args.executable]
    discovery = spec.discovery
    env = run_environment(spec, spec.domain_id)
    under = f", namespace {spec.namespace}" if spec.namespace else ""
    print(
        f"node {args.executable}: ROS_DOMAIN_ID={spec.domain_id}{under}, {discovery.describe()},"
        f" {spec.case} parameters, {spec.clock_mode}; parameters in {spec.folder.launch_params}",
        flush=True,
    )
    if (warning := discovery.warning()) is not None:
        print(warning, flush=True)
    if args.dry_run:
        print(" ".join(command))
        return 0
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(command[0], command, env)
    except OSError as error:
        raise SilError(f"could not start {args.executable} ({command[0]}): {error}") from None
    return 1  # not reached
