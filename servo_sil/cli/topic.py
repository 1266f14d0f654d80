"""``servo-sil topic``: ``list``, ``info``, ``echo``, ``hz`` on the live graph, like ``ros2 topic``.

The ``ros2`` command line cannot be installed from wheels, so these verbs reproduce the output of
ros2cli (Jazzy) on the same DDS graph. Each command opens its own rclpy context on
``--domain-id`` (default: ``ROS_DOMAIN_ID``), waits for discovery (at most ``--spin-time``,
less once the graph is stable), and shuts down at the end; ``echo`` and ``hz`` end by themselves
with ``--once``/``-n``/``--timeout`` and ``--duration``, and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from servo_sil.cli.arguments import (
    non_negative_int,
    positive_float,
    positive_int,
)
from servo_sil.cli.verbs import add_list_verb, add_verb, add_verbs
from servo_sil.cli.verbs import run as run  # the verbs' dispatch
from servo_sil.errors import SilError

#: With --duration, hz gives up when no message arrived this long after subscribing.
HZ_FIRST_MESSAGE_TIMEOUT = 10.0
#: hz's subscription queue, messages (2 s of a 1 kHz topic).
HZ_QUEUE_DEPTH = 2000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Verbs of ``topic`` and their options."""
    from servo_sil.topic_tools.formatting import DEFAULT_TRUNCATE_LENGTH
    from servo_sil.topic_tools.rates import DEFAULT_HZ_WINDOW

    verbs = add_verbs(parser)
    p = add_list_verb(verbs, run_list, "topics", ("--include-hidden-topics",), singular="topic")
    p.add_argument(
        "-v", "--verbose", action="store_true", help="publisher and subscriber counts per topic"
    )

    p = add_verb(
        verbs,
        "info",
        run_info,
        "type, publishers, subscribers (and QoS with -v) of a topic",
        "Type, publisher and subscription counts of a topic; with -v each endpoint's node, GID"
        " and QoS.",
    )
    p.add_argument("topic_name", help="topic, e.g. /joint_states")
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="node name, namespace, type hash, GID and QoS of every publisher and subscriber",
    )

    p = add_verb(
        verbs,
        "echo",
        run_echo,
        "print the messages of a topic",
        "Print the messages of a topic as YAML ('---' after each) or CSV. The subscription's"
        " QoS matches the publishers' (reliable, transient-local) unless told otherwise.",
    )
    p.add_argument("topic_name", help="topic, e.g. /joint_states")
    p.add_argument(
        "message_type",
        nargs="?",
        help="type, e.g. sensor_msgs/msg/JointState (default: the type on the graph)",
    )
    p.add_argument("--once", action="store_true", help="print the first message and exit")
    p.add_argument(
        "-n", "--count", type=positive_int, metavar="N", help="print N messages and exit"
    )
    p.add_argument(
        "--timeout",
        type=positive_float,
        metavar="S",
        help="stop after S seconds; with --once or -n, fewer messages than asked is an error",
    )
    p.add_argument("--csv", action="store_true", help="one comma-separated line per message")
    p.add_argument(
        "--field",
        metavar="F",
        help="print one field, e.g. position, header.stamp, points[0].positions",
    )
    p.add_argument("--no-arr", action="store_true", help="don't print array fields")
    p.add_argument("--no-str", action="store_true", help="don't print string fields")
    p.add_argument(
        "-f", "--full-length", action="store_true", help="don't truncate arrays and strings"
    )
    p.add_argument(
        "-l",
        "--truncate-length",
        type=non_negative_int,
        default=DEFAULT_TRUNCATE_LENGTH,
        metavar="N",
        help=f"truncate arrays and strings after N (default: {DEFAULT_TRUNCATE_LENGTH})",
    )
    p.add_argument("--flow-style", action="store_true", help="YAML collections in flow style")
    p.add_argument(
        "--qos-reliability",
        choices=("reliable", "best_effort"),
        help="override the reliability (default: what every publisher offers)",
    )
    p.add_argument(
        "--qos-durability",
        choices=("volatile", "transient_local"),
        help="override the durability (default: what every publisher offers)",
    )
    p.add_argument("--qos-depth", type=positive_int, default=5, metavar="N", help="queue depth")

    p = add_verb(
        verbs,
        "hz",
        run_hz,
        "publishing rate of a topic",
        "Average rate and min/max/std dev of the period, printed every second, then a summary"
        " over the whole run.",
    )
    p.add_argument("topic_name", help="topic, e.g. /joint_states")
    p.add_argument(
        "-w",
        "--window",
        type=positive_int,
        default=DEFAULT_HZ_WINDOW,
        metavar="N",
        help=f"messages in the sliding window (default: {DEFAULT_HZ_WINDOW})",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="measure for S seconds from the first message, print the summary and exit"
        " (default: until Ctrl-C)",
    )
    p.add_argument(
        "--timeout",
        type=positive_float,
        metavar="S",
        help="longest wait for the first message, s (default: no limit, or"
        f" {HZ_FIRST_MESSAGE_TIMEOUT:g} s with --duration)",
    )
    p.add_argument(
        "--use-header-stamp",
        action="store_true",
        help="periods from header.stamp (simulated time) instead of receive times",
    )


def _emit(text: str) -> None:
    """Write and flush, so that a pipe or a log file sees each message at once."""
    sys.stdout.write(text)
    sys.stdout.flush()


def _session(args: argparse.Namespace):  # -> GraphSession
    from servo_sil.topic_tools.session import GraphSession

    return GraphSession(args.domain_id)


# ---------------------------------------------------------------------------------------------


def run_list(args: argparse.Namespace) -> int:
    """``topic list``: names, with ``-t`` types, with ``-v`` counts, with ``-c`` the number."""
    with _session(args) as session:
        session.wait_for_graph(args.spin_time)
        topics = session.topics(include_hidden=args.include_hidden)
        counts = (
            {
                name: (session.node.count_publishers(name), session.node.count_subscribers(name))
                for name, _ in topics
            }
            if args.verbose
            else {}
        )
    if args.count:
        print(len(topics))
        return 0
    if args.verbose:
        for title, role, index in (("Published", "publisher", 0), ("Subscribed", "subscriber", 1)):
            print(f"{title} topics:")
            for name, types in topics:
                count = counts[name][index]
                if count:
                    plural = "s" if count > 1 else ""
                    print(f" * {name} [{', '.join(types)}] {count} {role}{plural}")
            print()
        return 0
    for name, types in topics:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def run_info(args: argparse.Namespace) -> int:
    """``topic info``: type and counts; with ``-v`` every endpoint with GID and QoS."""
    with _session(args) as session:
        topic = session.expand(args.topic_name)
        session.wait_for_graph(args.spin_time, topic, complete=True)
        types = session.topic_types(topic)
        publishers = session.node.get_publishers_info_by_topic(topic)
        subscriptions = session.node.get_subscriptions_info_by_topic(topic)
    end = "\n\n" if args.verbose else "\n"
    print(f"Type: {types[0] if len(types) == 1 else types}", end=end)
    print(f"Publisher count: {len(publishers)}", end=end)
    if args.verbose:
        for info in publishers:
            print(info, end=end)
    print(f"Subscription count: {len(subscriptions)}", end=end)
    if args.verbose:
        for info in subscriptions:
            print(info, end=end)
    return 0


def _resolve_type(session: Any, topic: str, given: str | None) -> type:
    from servo_sil.topic_tools.fields import message_class

    if given is not None:
        return message_class(given)
    types = session.topic_types(topic)
    if len(types) != 1:
        raise SilError(f"topic {topic} has more than one type ({', '.join(types)}); name one")
    return message_class(types[0])


def run_echo(args: argparse.Namespace) -> int:
    """``topic echo``: decoded messages until ``--once``/``-n``/``--timeout`` or Ctrl-C."""
    from servo_sil.ros.qos import Asked
    from servo_sil.topic_tools.fields import check_field_path, parse_field_path, select_field
    from servo_sil.topic_tools.formatting import FormatOptions, value_to_text
    from servo_sil.topic_tools.session import compatible_qos

    steps = parse_field_path(args.field) if args.field is not None else None
    options = FormatOptions(
        truncate_length=None if args.full_length else args.truncate_length,
        no_arr=args.no_arr,
        no_str=args.no_str,
    )
    wanted = 1 if args.once else args.count
    if args.flow_style and args.csv:
        raise SilError("--flow-style and --csv exclude each other")
    with _session(args) as session:
        topic = session.expand(args.topic_name)
        session.wait_for_graph(args.spin_time, topic)
        cls = _resolve_type(session, topic, args.message_type)
        if steps is not None:
            check_field_path(cls, steps)
        qos, warnings = compatible_qos(
            session.publisher_profiles(topic),
            depth=args.qos_depth,
            asked=Asked(reliability=args.qos_reliability, durability=args.qos_durability),
        )
        for warning in warnings:
            print(f"warning: {warning}", file=sys.stderr)
        received = 0

        def on_message(msg: Any) -> None:
            nonlocal received
            if wanted is not None and received >= wanted:
                return
            received += 1
            value = select_field(msg, steps) if steps is not None else msg
            text = value_to_text(value, options, csv=args.csv, flow=args.flow_style)
            _emit(text + "\n" if args.csv else text + "---\n")

        session.node.create_subscription(cls, topic, on_message, qos)
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        try:
            while wanted is None or received < wanted:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                session.spin_once(0.1)
        except KeyboardInterrupt:
            return 0
        if wanted is not None and received < wanted:
            publishers = session.node.count_publishers(topic)
            raise SilError(
                f"received {received} of {wanted} message(s) on {topic} within {args.timeout} s"
                f" ({publishers} publisher(s); subscribed {qos.reliability.name},"
                f" {qos.durability.name})"
            )
    return 0


def run_hz(args: argparse.Namespace) -> int:
    """``topic hz``: rate every second, a summary at the end (``--duration`` or Ctrl-C)."""
    from servo_sil.ros.hot_loop import HotInput, HotLoop
    from servo_sil.ros.qos import Asked
    from servo_sil.ros.stamps import header_stamp_ns
    from servo_sil.topic_tools.fields import type_name_of
    from servo_sil.topic_tools.rates import RateMeter, has_header_stamp
    from servo_sil.topic_tools.session import compatible_qos

    meter = RateMeter(args.window)
    with _session(args) as session:
        topic = session.expand(args.topic_name)
        session.wait_for_graph(args.spin_time, topic)
        cls = _resolve_type(session, topic, None)
        if args.use_header_stamp and not has_header_stamp(cls):
            raise SilError(f"--use-header-stamp: {type_name_of(cls)} has no header.stamp")
        # Volatile: latched samples would arrive in a burst and fake a rate. Deep: a probe the
        # host starves for a while catches up instead of losing what came meanwhile.
        qos, _ = compatible_qos(
            session.publisher_profiles(topic),
            depth=HZ_QUEUE_DEPTH,
            asked=Asked(allow_transient_local=False),
        )
        # Taken by a WaitSet, every waiting message per wake (not one executor callback each,
        # which costs a few hundred us here): at 1 kHz a loaded host then rates the publisher,
        # not this probe. Receive times use raw bytes, so nothing is decoded.
        loop = HotLoop(session.context, session.executor)
        if args.use_header_stamp:
            handler, raw = (lambda msg: meter.add(header_stamp_ns(msg))), False
        else:
            handler, raw = (lambda _raw: meter.add(time.monotonic_ns())), True
        loop.add(HotInput(session.node, cls, topic, qos, handler, raw=raw))
        subscribed = time.monotonic()
        first_wait = (
            args.timeout
            if args.timeout is not None
            else (HZ_FIRST_MESSAGE_TIMEOUT if args.duration is not None else None)
        )
        start: float | None = None  # measurement starts at the first message
        end: float | None = None
        next_print = 0.0
        printed_at = 0
        try:
            while end is None or time.monotonic() < end:
                loop.poll(0.05)
                now = time.monotonic()
                if start is None:
                    if meter.messages == 0:
                        if first_wait is not None and now - subscribed >= first_wait:
                            break
                        continue
                    start, next_print = now, now + 1.0
                    end = None if args.duration is None else start + args.duration
                if now >= next_print:
                    next_print += 1.0 * max(1, int((now - next_print) // 1.0) + 1)
                    stats = meter.window_stats()
                    if stats is not None and meter.messages > printed_at:
                        printed_at = meter.messages
                        _emit(stats.format() + "\n")
        except KeyboardInterrupt:
            pass
        finally:
            loop.destroy()
        elapsed = 0.0 if start is None else time.monotonic() - start
        waited = time.monotonic() - subscribed
        publishers = session.node.count_publishers(topic)
    total = meter.total_stats()
    if total is None:
        raise SilError(
            f"{meter.messages} message(s) on {topic} in {waited:.1f} s, too few for a rate"
            f" ({publishers} publisher(s) on domain {session.domain_id})"
        )
    clock = "header stamps" if args.use_header_stamp else "receive times"
    _emit(
        f"summary: {meter.messages} messages on {topic} in {elapsed:.3f} s ({clock}"
        f"{f', {meter.resets} time reset(s)' if meter.resets else ''})\n{total.format()}\n"
    )
    return 0
