"""``servo-sil replay BAG``: republish a recorded bag with its original timing (``ros2 bag play``).

The options are those of ``ros2 bag play`` that make sense here; see
:mod:`servo_sil.bag.player_node` for the schedule, ``--clock`` and pausing.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import fields
from pathlib import Path

from servo_sil.bag.player_node import DISCOVERY_FIRST
from servo_sil.cli.arguments import add_domain_id_argument, non_negative_float, positive_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``replay``."""
    parser.add_argument("bag", type=Path, help="bag folder")
    parser.add_argument(
        "-r", "--rate", type=positive_float, default=1.0, help="speed factor (default 1: recorded)"
    )
    parser.add_argument("-l", "--loop", action="store_true", help="replay again and again")
    parser.add_argument("--topics", nargs="+", metavar="T", help="replay only these topics")
    parser.add_argument("--exclude", nargs="+", default=[], metavar="T", help="skip these topics")
    parser.add_argument(
        "--start-offset",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="skip the first S seconds of the bag",
    )
    parser.add_argument(
        "--clock",
        dest="clock_hz",
        type=positive_float,
        nargs="?",
        const=100.0,
        metavar="HZ",
        help="publish /clock so use_sim_time nodes follow: the recorded /clock if the bag has"
        " one (always replayed then), else generated from the log times at HZ (default 100)",
    )
    parser.add_argument(
        "--start-paused",
        action="store_true",
        help="start paused; resume with Enter or by setting parameter /bag_player paused false",
    )
    parser.add_argument(
        "-d", "--delay", type=non_negative_float, default=0.0, metavar="S", help="wait S s first"
    )
    parser.add_argument(
        "--wait-for-subscribers",
        action="store_true",
        help="start once each topic of --topics has a subscriber (without --topics: once any"
        " topic has one), at most --wait-timeout s",
    )
    parser.add_argument("--wait-timeout", type=positive_float, default=10.0, metavar="S")
    parser.add_argument(
        "--discovery-wait",
        type=non_negative_float,
        default=DISCOVERY_FIRST,
        metavar="S",
        help="discovery before the first message (default %(default)g s: one announcement"
        " period of Fast DDS and a margin): the replay starts once every subscriber discovery"
        " found is matched, so a subscriber that exists when the replay starts gets every"
        " message; 0 starts at once, as ros2 bag play does",
    )
    add_domain_id_argument(parser, "ROS_DOMAIN_ID to publish on (default: the environment's)")
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse a damaged bag (exit 2 before anything is published); by default its damaged"
        " chunks are skipped with a warning and every intact message is replayed",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    """Replay the bag and print what was published and how close to schedule."""
    from servo_sil.analysis.progress import format_value, markdown_table
    from servo_sil.analysis.runs import recorded_run
    from servo_sil.bag.player_node import PlayOptions, play_bag
    from servo_sil.bag.reader import locate_bag, read_settings
    from servo_sil.interfaces import CLOCK_TOPIC

    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    # Every option of the command line is the field of PlayOptions of the same name.
    given = vars(args)
    options = PlayOptions(**{f.name: given[f.name] for f in fields(PlayOptions) if f.name in given})

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    def progress(fraction: float, messages: int) -> None:
        end = "\n" if fraction >= 1.0 else "\r"
        sys.stderr.write(f"  replaying: {100 * fraction:5.1f} %  {messages} messages{end}")
        sys.stderr.flush()

    if not args.quiet:
        for line in recorded_run(read_settings(locate_bag(args.bag))):
            say(line)
    report = play_bag(args.bag, options, say=say, progress=None if args.quiet else progress)
    how = "interrupted after" if report.interrupted else "replayed"
    loops = f", {report.loops} loops" if args.loop else ""
    print(
        f"{how} {report.message_count} messages in {report.elapsed_s:.3f} s"
        f" (bag span {report.bag_span_s:.3f} s at rate {args.rate:g}{loops})"
    )
    rows = [(topic, count) for topic, count in report.published.items()]
    if report.generated_clock:
        rows = [(t + (" (generated)" if t == CLOCK_TOPIC else ""), n) for t, n in rows]
    print(markdown_table(("topic", "messages published"), rows))
    timing = report.timing()
    if timing:
        print(
            "publish time - schedule: "
            + ", ".join(f"{k.removesuffix('_ms')} {format_value(v)} ms" for k, v in timing.items())
        )
    return 0
