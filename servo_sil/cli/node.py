"""``servo-sil node list|info``: the nodes of the live graph, like ``ros2 node`` (ros2cli, Jazzy).

Same output as ros2cli: ``list`` prints one fully qualified name a line (``-a`` hidden nodes too,
``-c`` only their number); ``info NODE`` prints the node's subscribers, publishers, service
servers and clients, and action servers and clients, each ``name: type``. Each command opens its
own rclpy context on ``--domain-id`` (default: ``ROS_DOMAIN_ID``) and waits ``--spin-time`` for
discovery. ``servo-sil node EXECUTABLE`` (the former ``ros2 run`` verb, now ``servo-sil exec``)
still works in this release, with a warning.
"""

from __future__ import annotations

import argparse
import sys

from servo_sil.cli.verbs import add_list_verb, add_verb, add_verbs
from servo_sil.cli.verbs import run as run  # the verbs' dispatch

#: ros2node's warning for names that more than one node has.
DUPLICATES_WARNING = (
    "WARNING: Be aware that there are nodes in the graph that share an exact name, which can"
    " have unintended side effects."
)
NONUNIQUE_WARNING = (
    'There are {count} nodes in the graph with the exact name "{name}". You are seeing'
    " information about only one of them."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``node``."""
    verbs = add_verbs(parser)
    add_list_verb(verbs, run_list, "nodes", hidden=("-a", "--all"))
    p = add_verb(
        verbs,
        "info",
        run_info,
        "topics, services and actions of a node",
        "Subscribers, publishers, service servers and clients, action servers and clients of a"
        " node, each with its type.",
    )
    p.add_argument("node_name", help="node, e.g. /servo_simulator (the leading / may be left out)")
    p.add_argument(
        "--include-hidden", action="store_true", help="also hidden topics, services and actions"
    )


def run_list(args: argparse.Namespace) -> int:
    """``node list``: fully qualified names, sorted; ``-c`` their number."""
    from servo_sil.topic_tools.session import graph_listing

    names = graph_listing(
        args.domain_id, args.spin_time, lambda s: s.node_names(include_hidden=args.include_hidden)
    )
    if args.count:
        print(len(names))
    elif names:
        if len(set(names)) < len(names):
            print(DUPLICATES_WARNING, file=sys.stderr)
        print(*names, sep="\n")
    return 0


def section_lines(entries: list[tuple[str, list[str]]]) -> str:
    """One ``    name: type`` line each (an empty section prints an empty line, as ros2cli)."""
    return "\n".join(f"    {name}: {', '.join(types)}" for name, types in entries)


def run_info(args: argparse.Namespace) -> int:
    """``node info``: the node's name, then its six sections."""
    from servo_sil.topic_tools.session import GraphSession, absolute_node_name

    name = absolute_node_name(args.node_name)
    with GraphSession(args.domain_id) as session:
        session.wait_for_graph(args.spin_time)
        count = session.node_names(include_hidden=True).count(name)
        interfaces = session.node_interfaces(name, include_hidden=args.include_hidden)
    if count > 1:
        print(NONUNIQUE_WARNING.format(count=count, name=name), file=sys.stderr)
    print(name)
    titles = ("Subscribers", "Publishers", "Service Servers", "Service Clients",
              "Action Servers", "Action Clients")  # fmt: skip
    for title, entries in zip(titles, interfaces, strict=True):
        print(f"  {title}:")
        print(section_lines(entries))
    return 0
