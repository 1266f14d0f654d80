"""``servo-sil run``: the SIL node graph, one process per node, with a summary at the end."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.analysis.progress import format_value, markdown_table
from servo_sil.cli.arguments import (
    add_domain_id_argument,
    add_loop_arguments,
    namespace,
    port_number,
    positive_float,
    schedule_from_args,
)
from servo_sil.cli.live import add_bridge_options, live_defaults
from servo_sil.errors import SilError
from servo_sil.graph.collect import RunOutcome
from servo_sil.graph.launch import launch
from servo_sil.graph.overrides import parse_overrides
from servo_sil.graph.processes import exported_domain_id
from servo_sil.graph.spec import (
    GraphRun,
    LiveOptions,
    RunSpec,
    read_spec_file,
    recorded_spec,
    resolve,
    spec_from_json,
)
from servo_sil.live import require_live_extra
from servo_sil.network.dds import DISCOVERY_RANGES, socket_cell
from servo_sim.run_statistics import TimingSummary
from servo_sim.schedule import ACTIVE_CONTROLLER


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``run``."""
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="asmc")
    add_loop_arguments(parser)
    parser.add_argument("--clock", choices=interfaces.CLOCK_MODES, default="lockstep")
    parser.add_argument("--bag", type=Path, help="bag folder (default: bags/<run name>/)")
    parser.add_argument("--no-bag", action="store_true", help="do not record")
    parser.add_argument(
        "--name",
        help="run name: runs/NAME/ and bags/NAME/ (default: controller_case_clock_time); a name"
        " in use is refused",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the earlier run of --name whole (its run folder and bag are removed"
        " first; refused while that run is live)",
    )
    add_domain_arguments(parser)
    add_network_arguments(parser)
    parser.add_argument(
        "--external",
        nargs="+",
        default=[],
        choices=sorted(CONTROLLERS),
        metavar="CONTROLLER",
        help="do not start these controllers: they run elsewhere (servo-sil exec"
        " CONTROLLER_controller); the run waits startup_timeout for them",
    )
    add_layout_argument(parser)
    parser.add_argument(
        "--respawn",
        action="store_true",
        help="restart a controller that dies (needs --layout separate)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="real time: SCHED_FIFO priority of the graph's processes if the OS grants it"
        " (root or CAP_SYS_NICE; config/graph.yaml: 20); 0: normal priority",
    )
    parser.add_argument(
        "--timeout", type=positive_float, help="give up after this many wall seconds"
    )
    parser.add_argument(
        "--live",
        nargs="?",
        type=port_number,
        const=int(live_defaults()["port"]),
        metavar="PORT",
        help="serve the graph to the Foxglove app while it runs (Foxglove WebSocket on PORT,"
        f" default {live_defaults()['port']}; see servo-sil live)",
    )
    add_bridge_options(parser, prefix="live-")
    again = parser.add_mutually_exclusive_group()
    again.add_argument(
        "--spec",
        type=Path,
        metavar="FILE",
        help="run a recorded run again exactly: its runs/<name>/spec.json (only --name, --bag,"
        " --no-bag, --domain-id, --namespace, --timeout and --overwrite may go with it)",
    )
    again.add_argument(
        "--from-bag",
        type=Path,
        metavar="BAG",
        help="run the run a bag recorded again exactly (its spec; options as with --spec)",
    )


def add_domain_arguments(parser: argparse.ArgumentParser) -> None:
    """``--domain-id`` and ``--namespace`` (run, demo; exec has its own ``--domain-id``)."""
    add_domain_id_argument(
        parser,
        "ROS_DOMAIN_ID of the run (default: the exported ROS_DOMAIN_ID, as every ROS tool;"
        " a free one when it is not set)",
    )
    add_namespace_argument(parser)


def add_namespace_argument(parser: argparse.ArgumentParser) -> None:
    """``--namespace NS`` (run, demo, exec)."""
    parser.add_argument(
        "--namespace",
        type=namespace,
        default="",
        metavar="NS",
        help="run every node and topic under this namespace (/NS/joint_states, /NS/servo_simulator"
        "...; like --ros-args -r __ns:=/NS): two graphs under different namespaces share a domain"
        " without seeing each other",
    )


def run_domain_id(args: argparse.Namespace) -> int | None:
    """``--domain-id``, else the exported ``ROS_DOMAIN_ID``; None (a free one) without either."""
    return args.domain_id if args.domain_id is not None else exported_domain_id()


def add_layout_argument(parser: argparse.ArgumentParser) -> None:
    """``--layout {composed,separate}`` (run, demo, bench)."""
    parser.add_argument(
        "--layout",
        choices=interfaces.LAYOUTS,
        default=None,
        help="composed: simulator, reference and controllers in one process (fast, the"
        " default); separate: one process per node (fault isolation, --respawn; the default"
        " with --respawn)",
    )


def add_network_arguments(parser: argparse.ArgumentParser) -> None:
    """``--discovery-range`` and ``--peer`` (run and node)."""
    parser.add_argument(
        "--discovery-range",
        choices=DISCOVERY_RANGES,
        default=None,
        help="open discovery beyond loopback: SUBNET (multicast on every interface) or"
        " SYSTEM_DEFAULT (Fast DDS defaults); default: discovery on loopback (the run's network"
        " line says which sockets are beyond loopback and whether any receives)",
    )
    parser.add_argument(
        "--peer",
        action="append",
        default=[],
        metavar="HOST",
        help="discover HOST by unicast (ROS_STATIC_PEERS; for networks without multicast);"
        " repeat for more hosts. Alone it implies --discovery-range SUBNET",
    )


def network_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The run's namespace and discovery (:func:`add_namespace_argument`,
    :func:`add_network_arguments`) as fields of a :class:`GraphRun`."""
    return {
        "namespace": args.namespace,
        "discovery_range": args.discovery_range,
        "peers": tuple(args.peer),
    }


def graph_run_from_args(args: argparse.Namespace) -> GraphRun:
    """What the options ask for (checked by :func:`servo_sil.graph.spec.resolve`)."""
    return GraphRun(
        controller=args.controller,
        case=args.case,
        duration=args.duration,
        clock_mode=args.clock,
        record=not args.no_bag,
        bag=args.bag,
        name=args.name,
        standby=tuple(args.standby),
        schedule=schedule_from_args(args),
        control_period=args.control_period,
        substep=args.substep,
        domain_id=run_domain_id(args),
        **network_fields(args),
        external=tuple(args.external),
        respawn=args.respawn,
        layout=args.layout,
        realtime_priority=args.rt_priority,
        timeout=args.timeout,
        overrides=parse_overrides(args.set),
        live=None
        if args.live is None
        else LiveOptions(args.live, args.live_address, args.live_max_rate),
        params_file=None if args.params_file is None else Path(args.params_file),
        overwrite=args.overwrite,
    )


#: Options that may go with ``--spec`` / ``--from-bag`` (where the rerun goes, not what it does).
RERUN_OPTIONS = (
    "spec", "from_bag", "name", "bag", "no_bag", "domain_id", "namespace", "timeout",
    "overwrite", "command",
)  # fmt: skip


def option_defaults() -> dict[str, Any]:
    """Every option of ``run`` with its default value."""
    parser = argparse.ArgumentParser(allow_abbrev=False)
    add_arguments(parser)
    return vars(parser.parse_args([]))


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The checked spec of the options, or of the recorded run ``--spec``/``--from-bag`` names."""
    if args.spec is None and args.from_bag is None:
        return resolve(graph_run_from_args(args))
    parser_defaults = option_defaults()
    given = [
        name
        for name, value in vars(args).items()
        if name not in RERUN_OPTIONS and name in parser_defaults and value != parser_defaults[name]
    ]
    if given:
        option = "--" + given[0].replace("_", "-")
        raise SilError(
            f"{option}: a rerun takes every setting from the recorded spec; leave {option} out"
            " (only --name, --bag, --no-bag, --domain-id, --namespace, --timeout and --overwrite"
            " go with"
            " --spec/--from-bag)"
        )
    data = read_spec_file(args.spec) if args.spec is not None else recorded_spec(args.from_bag)
    spec = spec_from_json(
        data,
        name=args.name,
        bag=args.bag,
        domain_id=run_domain_id(args),
        namespace=args.namespace,
        overwrite=args.overwrite,
    )
    changes: dict[str, Any] = {}
    if args.no_bag:
        changes["record"] = False
    if args.timeout is not None:
        changes["timeout"] = args.timeout
    return dataclasses.replace(spec, **changes) if changes else spec


def percentiles_ms(summary: TimingSummary | None) -> str:
    """``p50 / p99 / max`` of a latency summary (seconds) in milliseconds."""
    if summary is None:
        return "-"
    return " / ".join(f"{1e3 * value:.3f}" for value in (summary.p50, summary.p99, summary.max))


#: The multiplexer's counts in the end-of-run table: field of MuxStatistics -> row.
MUX_COUNTS = {
    "commands_on_time": "commands on time",
    "commands_late": "commands late",
    "commands_missing": "commands missing",
    "commands_refused": "commands refused (non-finite)",
    "commands_clamped": "commands clamped",
    "watchdog_steps": "zero-torque (watchdog) steps",
}


def summary_table(outcome: RunOutcome) -> str:
    """The end-of-run table: steps, speed, command accounting, latencies."""
    s = outcome.statistics
    rows: list[tuple[str, Any, str]] = []
    cause = outcome.stop_cause
    if s is not None and s.stopped_at is not None:
        rows.append(
            (
                "stopped early",
                f"stopped at t = {s.stopped_at:.3f} s ({cause or s.stopped_by}): figures up to"
                " there",
                "s",
            )
        )
    elif s is None and outcome.steps_run is not None and cause is not None:
        traced = outcome.steps_traced
        kept = "" if traced is None else f"; its trace keeps the first {traced} steps"
        rows.append(
            (
                "stopped early",
                f"stopped at step {outcome.steps_run} ({cause}), the last state it published:"
                f" no statistics{kept}",
                "1",
            )
        )
    if s is not None:
        m = s.mux
        rows += [
            ("steps", s.steps, "1"),
            ("simulated time", s.simulated_seconds, "s"),
            ("wall time (stepping)", s.wall_seconds, "s"),
            ("real-time factor", s.real_time_factor, "x"),
            ("process layout", s.layout, ""),
            ("scheduling of the stepping thread", s.scheduling or "-", ""),
        ]
    rows.append(("startup (launch to first step)", outcome.startup_seconds, "s"))
    if s is not None:
        rows += [
            *((label, getattr(m, count), "1") for count, label in MUX_COUNTS.items()),
            ("command latency p50 / p99 / max", percentiles_ms(s.command_latency), "ms"),
            ("publish lateness p50 / p99 / max", percentiles_ms(s.publish_lateness), "ms"),
        ]
    if outcome.recording is not None:
        recorded = sum(r for _, r in outcome.recording.values())
        unfinished = " (unfinished bag: what its file holds)" if outcome.bag_unfinished else ""
        rows.append((f"messages recorded{unfinished}", recorded, "1"))
        rows.append(("messages lost (published - recorded)", outcome.messages_lost, "1"))
        if outcome.messages_foreign:
            rows.append(
                ("messages recorded but not published: ERROR", outcome.messages_foreign, "1")
            )
    for switch in s.mux.switches if s is not None else []:
        rows.append((f"switch to {switch.to}", f"t = {switch.t:.3f} ({switch.reason})", "s"))
    for change in outcome.changes:
        if change.name != ACTIVE_CONTROLLER:
            rows.append(
                (
                    f"{change.node}:{change.name} {change.old} -> {change.new}",
                    f"t = {change.t:.3f}, step {change.step} ({change.source})",
                    "s",
                )
            )
    for refused in s.changes_refused if s is not None else []:
        rows.append(("scheduled change refused", refused, ""))
    return markdown_table(
        ("figure", "value", "unit"), [(a, format_value(b), c) for a, b, c in rows]
    )


def nodes_table(outcome: RunOutcome) -> str:
    """Which node ran where, with its DDS sockets as read once the graph had started."""
    rows = []
    for node, place in outcome.nodes.items():
        found = (outcome.sockets or {}).get(node)
        rows.append((node, place, "-" if found is None else socket_cell(found)))
    return markdown_table(("node", "ran on", "UDP/TCP sockets"), rows)


def report(outcome: RunOutcome, say: Any = print) -> None:
    """Print the loop's health, the summary, where things are, and what failed."""
    for line in outcome.headline:
        say(line)
    say(summary_table(outcome))
    if outcome.nodes:
        say(nodes_table(outcome))
    if outcome.bag is not None:
        say(f"bag: {outcome.bag}")
    say(f"logs and statistics: {outcome.run_dir}")
    for timing in outcome.respawn_timings:
        say(timing.describe())
    for note in outcome.notes:
        say(f"note: {note}")
    for failure in outcome.failures:
        say(f"FAILED: {failure}")


def run(args: argparse.Namespace) -> int:
    """Run the graph once and report."""
    spec = spec_from_args(args)
    if spec.live is not None:
        require_live_extra("--live")
    outcome = launch(spec)
    report(outcome)
    return outcome.status
