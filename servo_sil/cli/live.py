"""``servo-sil live``: serve a running graph to the Foxglove app (the foxglove_bridge stand-in).

``servo-sil live`` serves whatever graph runs on the domain until Ctrl-C; ``servo-sil run
--live`` starts the same bridge with the run. See :mod:`servo_sil.live.bridge_node`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from servo_sil.cli.arguments import namespace, non_negative_float, port_number, positive_float
from servo_sil.interfaces import namespace_arguments
from servo_sim.parameters import load_parameters


def live_defaults() -> dict[str, Any]:
    """The bridge's defaults (``config/live.yaml``)."""
    return load_parameters("live")


def add_bridge_options(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """``--address`` and ``--max-rate`` (``--live-address``, ... with ``prefix="live-"``)."""
    defaults = live_defaults()
    parser.add_argument(
        f"--{prefix}address",
        metavar="ADDR",
        default=str(defaults["address"]),
        help=f"bind address (default {defaults['address']}: this machine only; another address"
        " is served with a warning: anyone reaching it sees the graph and can set parameters)",
    )
    parser.add_argument(
        f"--{prefix}max-rate",
        type=non_negative_float,
        metavar="HZ",
        default=float(defaults["max_rate"]),
        help=f"at most HZ messages per topic and second (default {defaults['max_rate']:g}; 0: all)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``live`` (serve) and of its ``probe`` verb."""
    defaults = live_defaults()
    verbs = parser.add_subparsers(dest="verb", metavar="[probe]")
    probe = verbs.add_parser(
        "probe",
        help="watch a live view as the Foxglove app would, without the app",
        description="Connect to a live view, subscribe for a while, print what arrived per topic"
        " (--plot: draw it).",
    )
    probe.add_argument(
        "--url",
        default=f"ws://127.0.0.1:{defaults['port']}",
        help="the live view (default %(default)s)",
    )
    probe.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help="topics to subscribe (default: the state, reference, applied torque)",
    )
    probe.add_argument(
        "--duration",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="how long to watch, wall seconds (default 5)",
    )
    probe.add_argument("--plot", type=Path, metavar="PNG", help="draw what arrived")
    parser.add_argument(
        "--port",
        type=port_number,
        default=int(defaults["port"]),
        help=f"TCP port (default {defaults['port']}; 0: a free one, printed at start)",
    )
    add_bridge_options(parser)
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    parser.add_argument(
        "--namespace",
        type=namespace,
        default="",
        metavar="NS",
        help="the namespace of the graph whose clock the app follows (that of its run's"
        " --namespace; default: none, /clock)",
    )


def run_probe(args: argparse.Namespace) -> int:
    """``live probe``: the table of what arrived, and the plot."""
    from servo_sil.analysis.progress import format_value, markdown_table
    from servo_sil.live.probe import DEFAULT_TOPICS, plot_probe, probe

    result = probe(args.url, args.topics or DEFAULT_TOPICS, args.duration)
    rows = [(t, ty, n, format_value(r), span) for t, ty, n, r, span in result.rows()]
    print(markdown_table(("topic", "type", "messages", "rate (Hz)", "simulation time"), rows))
    if args.plot is not None:
        print(f"plot: {plot_probe(result, args.plot)}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C (or SIGTERM); ``probe``: watch one."""
    from servo_sil.live import require_live_extra

    require_live_extra("the live view")
    if args.verb == "probe":
        return run_probe(args)
    from servo_sil.live.bridge_node import bridge_arguments, main

    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    under = f", namespace {args.namespace}" if args.namespace else ""
    print(
        f"serving the graph of ROS_DOMAIN_ID={domain}{under} to the Foxglove app (Open connection,"
        " Foxglove WebSocket, at the address below); Ctrl-C stops",
        file=sys.stderr,
        flush=True,
    )
    ros_args = bridge_arguments(args.port, args.address, args.max_rate)
    ros_args += namespace_arguments(args.namespace)
    return main([sys.argv[0], "--ros-args", *ros_args])
