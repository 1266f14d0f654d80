"""Commands made of verbs, as ros2cli's are (``bag``, ``node``, ``service``, ``topic``).

Each verb is declared once by :func:`add_verb`: its help line, its description, the function
that runs it and, for a verb that inspects the live graph, ``--domain-id`` and ``--spin-time``;
the ``list`` verbs by :func:`add_list_verb`; :func:`run` calls the chosen verb's function.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from servo_sil.cli.arguments import add_domain_id_argument, non_negative_float


def add_graph_options(parser: argparse.ArgumentParser) -> None:
    """--domain-id and --spin-time of the commands that inspect a live graph."""
    from servo_sil.topic_tools.session import DEFAULT_SPIN_TIME

    add_domain_id_argument(parser, "ROS domain of the graph (default: ROS_DOMAIN_ID, else 0)")
    parser.add_argument(
        "--spin-time",
        type=non_negative_float,
        default=DEFAULT_SPIN_TIME,
        metavar="S",
        help="longest wait for discovery, s; ends earlier once the graph is stable"
        f" (default: {DEFAULT_SPIN_TIME})",
    )


def add_verbs(parser: argparse.ArgumentParser) -> Any:
    """The required VERB of a command (the object :func:`add_verb` adds verbs to)."""
    return parser.add_subparsers(dest="verb", metavar="VERB", required=True)


def add_verb(
    verbs: Any,
    name: str,
    handler: Callable[[argparse.Namespace], int | None],
    summary: str,
    description: str | None = None,
    graph: bool = True,
) -> argparse.ArgumentParser:
    """Verb ``name``: ``summary`` in the command's help, ``description`` in its own (default:
    the summary as a sentence), run by ``handler``; ``graph``: it inspects the live graph."""
    parser: argparse.ArgumentParser = verbs.add_parser(
        name, help=summary, description=description or f"{summary[:1].upper()}{summary[1:]}."
    )
    if graph:
        add_graph_options(parser)
    parser.set_defaults(verb_handler=handler)
    return parser


def add_list_verb(
    verbs: Any,
    handler: Callable[[argparse.Namespace], int | None],
    plural: str,
    hidden: tuple[str, ...],
    singular: str | None = None,
) -> argparse.ArgumentParser:
    """``list`` of the graph's ``plural`` (nodes, topics, services) with ros2cli's options:
    ``-t`` each one's type (when there is a ``singular`` to say it of), ``-c`` only their number
    (``args.count``), the ``hidden`` flags: also the hidden ones (``args.include_hidden``)."""
    parser = add_verb(verbs, "list", handler, f"{plural} of the graph")
    if singular is not None:
        parser.add_argument(
            "-t", "--show-types", action="store_true", help=f"also show each {singular}'s type"
        )
    parser.add_argument(
        "-c",
        f"--count-{plural}",
        dest="count",
        action="store_true",
        help=f"only print the number of {plural}",
    )
    parser.add_argument(
        *hidden,
        dest="include_hidden",
        action="store_true",
        help=f"also list hidden {plural} (_name)",
    )
    return parser


def run(args: argparse.Namespace) -> int:
    """Run the chosen verb."""
    return int(args.verb_handler(args) or 0)
