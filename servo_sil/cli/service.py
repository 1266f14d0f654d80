"""``servo-sil service list|type``: the services of the live graph, like ``ros2 service``.

Same output as ros2cli (Jazzy): ``list`` prints one service name a line (``-t`` with its type in
brackets, ``-c`` only their number, ``--include-hidden-services`` the hidden ones too); ``type``
prints a service's type. Each command opens its own rclpy context on ``--domain-id`` (default:
``ROS_DOMAIN_ID``) and waits ``--spin-time`` for discovery.
"""

from __future__ import annotations

import argparse

from servo_sil.cli.topic import add_graph_options
from servo_sil.cli.topic import run as run  # the verbs' dispatch, as for topic
from servo_sil.errors import SilError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``service``."""
    verbs = parser.add_subparsers(dest="verb", metavar="VERB")
    verbs.required = True
    p = verbs.add_parser("list", help="services of the graph", description="Services of the graph.")
    add_graph_options(p)
    p.add_argument("-t", "--show-types", action="store_true", help="also show each service's type")
    p.add_argument(
        "-c", "--count-services", action="store_true", help="only print the number of services"
    )
    p.add_argument(
        "--include-hidden-services", action="store_true", help="also list hidden services (_name)"
    )
    p.set_defaults(verb_handler=run_list)

    p = verbs.add_parser("type", help="type of a service", description="Type of a service.")
    add_graph_options(p)
    p.add_argument("service_name", help="service, e.g. /servo_simulator/list_parameters")
    p.set_defaults(verb_handler=run_type)


def run_list(args: argparse.Namespace) -> int:
    """``service list``: names, with ``-t`` types, with ``-c`` the number."""
    from servo_sil.topic_tools.session import graph_listing

    hidden = args.include_hidden_services
    services = graph_listing(args.domain_id, args.spin_time, lambda s: s.services(hidden))
    if args.count_services:
        print(len(services))
        return 0
    for name, types in services:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def run_type(args: argparse.Namespace) -> int:
    """``service type``: the service's type (one a line if it has several)."""
    from servo_sil.topic_tools.session import GraphSession

    with GraphSession(args.domain_id) as session:
        name = session.expand(args.service_name)
        session.wait_for_graph(args.spin_time)
        services = dict(session.services(include_hidden=True))
        if name not in services:
            seen = ", ".join(n for n, _ in session.services()) or "none"
            raise SilError(f"service {name} not found on domain {session.domain_id}; seen: {seen}")
    print(*services[name], sep="\n")
    return 0
