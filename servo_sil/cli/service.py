"""``servo-sil service list|type``: the services of the live graph, like ``ros2 service``.

Same output as ros2cli (Jazzy): ``list`` prints one service name a line (``-t`` with its type in
brackets, ``-c`` only their number, ``--include-hidden-services`` the hidden ones too); ``type``
prints a service's type. Each command opens its own rclpy context on ``--domain-id`` (default:
``ROS_DOMAIN_ID``) and waits ``--spin-time`` for discovery.
"""

from __future__ import annotations

import argparse

from servo_sil.cli.verbs import add_list_verb, add_verb, add_verbs
from servo_sil.cli.verbs import run as run  # the verbs' dispatch
from servo_sil.errors import SilError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``service``."""
    verbs = add_verbs(parser)
    hidden = ("--include-hidden-services",)
    add_list_verb(verbs, run_list, "services", hidden, singular="service")
    p = add_verb(verbs, "type", run_type, "type of a service")
    p.add_argument("service_name", help="service, e.g. /servo_simulator/list_parameters")


def run_list(args: argparse.Namespace) -> int:
    """``service list``: names, with ``-t`` types, with ``-c`` the number."""
    from servo_sil.topic_tools.session import graph_listing

    hidden = args.include_hidden
    services = graph_listing(args.domain_id, args.spin_time, lambda s: s.services(hidden))
    if args.count:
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
