"""``servo-sil param list|get|set|describe``: a node's parameters through the standard services.

The stand-in for ``ros2 param`` (not installable here): it calls ``/<node>/list_parameters``,
``get_parameters``, ``set_parameters`` and ``describe_parameters`` of the live graph, so e.g.
``servo-sil param set servo_simulator active_controller smc`` swaps controllers at runtime.
"""

from __future__ import annotations

import argparse
from typing import Any

from servo_sil.cli.arguments import add_domain_id_argument, positive_float
from servo_sil.errors import SilError
from servo_sil.ros.parameter_values import (
    DOUBLE_TYPE,
    TYPE_NAMES,
    parameter_service,
    parameter_value,
    python_value,
)
from servo_sim.schedule import parse_value as parse_value  # one parser for every command line


def _add_common(parser: argparse.ArgumentParser, suppress: bool) -> None:
    """--domain-id and --timeout; on the verbs with SUPPRESS, so ``param set N P V --domain-id 3``
    works like ``param --domain-id 3 set N P V`` (a verb's default must not undo the other)."""
    default: dict[str, Any] = {"default": argparse.SUPPRESS} if suppress else {}
    add_domain_id_argument(parser, "ROS_DOMAIN_ID (default: the environment's)", **default)
    parser.add_argument(
        "--timeout",
        type=positive_float,
        metavar="S",
        help="wait this long for the node's parameter services (default 10)",
        **(default or {"default": 10.0}),
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``param``; the options go before or after the verb and its arguments."""
    _add_common(parser, suppress=False)
    verbs = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    listing = verbs.add_parser("list", help="names of a node's parameters")
    listing.add_argument("node")
    get = verbs.add_parser("get", help="value of one parameter")
    get.add_argument("node")
    get.add_argument("name")
    describe = verbs.add_parser("describe", help="type, description, range, read-only")
    describe.add_argument("node")
    describe.add_argument("name")
    set_ = verbs.add_parser("set", help="set one parameter (the node may refuse it, with a reason)")
    set_.add_argument("node")
    set_.add_argument("name")
    set_.add_argument("value", help="YAML scalar or list, e.g. smc, 0.02, 10, [smc, asmc]")
    for verb in (listing, get, describe, set_):
        _add_common(verb, suppress=True)


def call(session: Any, node: str, service: str, request: Any, timeout: float) -> Any:
    """Call ``/<node>/<service>`` and return the response, or a SilError saying why not."""
    import rclpy

    name = f"/{node.lstrip('/')}/{service}"
    client = session.node.create_client(parameter_service(service), name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise SilError(
                f"no parameter service {name} within {timeout:g} s: is node {node} running on"
                f" domain {session.domain_id} (ROS_DOMAIN_ID or --domain-id)?"
            )
        future = client.call_async(request)
        rclpy.spin_until_future_complete(
            session.node, future, executor=session.executor, timeout_sec=timeout
        )
        if future.result() is None:
            raise SilError(f"{name} did not answer within {timeout:g} s")
        return future.result()
    finally:
        session.node.destroy_client(client)


def run(args: argparse.Namespace) -> int:
    """Run one verb and print its result like ``ros2 param``."""
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import (
        DescribeParameters,
        GetParameters,
        ListParameters,
        SetParameters,
    )

    from servo_sil.topic_tools.session import GraphSession

    with GraphSession(args.domain_id) as session:
        if args.verb == "list":
            response = call(
                session, args.node, "list_parameters", ListParameters.Request(), args.timeout
            )
            for name in sorted(response.result.names):
                print(f"  {name}")
            return 0
        if args.verb == "get":
            response = call(
                session,
                args.node,
                "get_parameters",
                GetParameters.Request(names=[args.name]),
                args.timeout,
            )
            value = response.values[0] if response.values else None
            if value is None or value.type == 0:
                raise SilError(f"node {args.node} has no parameter {args.name}")
            print(f"{TYPE_NAMES.get(value.type, '?').capitalize()} value is: {python_value(value)}")
            return 0
        if args.verb == "describe":
            request = DescribeParameters.Request(names=[args.name])
            response = call(session, args.node, "describe_parameters", request, args.timeout)
            (d,) = response.descriptors
            print(f"Parameter name: {d.name}\n  Type: {TYPE_NAMES.get(d.type, 'not set')}")
            print(f"  Description: {d.description}\n  Read only: {d.read_only}")
            if d.additional_constraints:
                print(f"  Constraints: {d.additional_constraints}")
            for r in d.floating_point_range:
                print(f"  Range: [{r.from_value:g}, {r.to_value:g}]")
            return 0
        value = parse_value(args.value)
        if isinstance(value, int) and not isinstance(value, bool):
            # ``5000`` for a double parameter means 5000.0 (ros2 param set would refuse it).
            request = DescribeParameters.Request(names=[args.name])
            described = call(session, args.node, "describe_parameters", request, args.timeout)
            if described.descriptors and described.descriptors[0].type == DOUBLE_TYPE:
                value = float(value)
        request = SetParameters.Request(
            parameters=[Parameter(name=args.name, value=parameter_value(value))]
        )
        (result,) = call(session, args.node, "set_parameters", request, args.timeout).results
        if not result.successful:
            print(f"Setting parameter failed: {result.reason}")
            return 1
        print("Set parameter successful")
        return 0
