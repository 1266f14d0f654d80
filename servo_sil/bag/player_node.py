"""Player node: republishes a bag's messages (exact bytes) with their recorded timing.

:func:`play_bag` is what ``servo-sil replay`` runs. Message i is published at the absolute
deadline ``T0 + (log_time_i - log_time_0) / rate`` (monotonic clock; a late message is published
at once and the schedule does not drift). A bag recorded on the simulation timeline (log time =
simulation time, :mod:`servo_sil.bag.timeline`) is thus paced at simulation time: rate 1 replays
a 2 s run in 2 s. An older bag (wall-clock log times) is paced as it was recorded. Publishers use
the recorded topics' types and QoS (reliable / transient-local when every recorded publisher
offered it), keep-last 1000.

Clock: every recorded topic is replayed, ``/clock`` included (that is how ``use_sim_time`` nodes
follow a replayed run). ``clock_hz`` (``--clock``) makes sure of it: a recorded ``/clock`` is
replayed even if ``topics`` leaves it out; a bag without ``/clock`` gets one generated from the
log times at ``clock_hz``.

Pause: the node ``bag_player`` has a boolean parameter ``paused``; ``start_paused`` starts with
it true. Resume with ``set_parameters`` (``ros2 param set /bag_player paused false``) or, from an
interactive terminal, Enter (Enter again pauses). The schedule resumes where it stopped.
"""

from __future__ import annotations

import heapq
import itertools
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_sil.bag.errors import BagError
from servo_sil.bag.reader import BagReader, TopicInfo
from servo_sil.bag.schemas import message_class
from servo_sil.bag.timeline import WALL_CLOCK
from servo_sil.interfaces import CLOCK_TOPIC, CLOCK_TYPE, PLAYER_NODE
from servo_sil.ros.spin_thread import SpinThread
from servo_sil.ros.stamps import NANOSECONDS, split_ns

PUBLISHER_DEPTH = 1000

#: Discovery before the first message (:meth:`PlayerNode.wait_for_matches`). A participant that
#: exists announces itself to the new one when it receives the new one's first announcements
#: (usually within 0.6 s here) and, in any case, in its periodic announcement: Fast DDS's
#: ``leaseDuration_announcementperiod`` is 3 s, so after DISCOVERY_FIRST s every live participant
#: has been heard from, even on a loaded machine (where the first exchange was seen to take up to
#: 3 s). The graph must then be still for DISCOVERY_SETTLE s; at most DISCOVERY_FIRST +
#: DISCOVERY_EXTRA s for subscribers seen but not matched (incompatible QoS).
DISCOVERY_FIRST = 3.5
DISCOVERY_SETTLE = 0.3
DISCOVERY_EXTRA = 2.0


@dataclass
class PlayOptions:
    """Options of one replay (the ``servo-sil replay`` command line)."""

    rate: float = 1.0
    loop: bool = False
    topics: Sequence[str] | None = None
    exclude: Sequence[str] = ()
    start_offset: float = 0.0
    clock_hz: float | None = None
    start_paused: bool = False
    delay: float = 0.0
    wait_for_subscribers: bool = False
    wait_timeout: float = 10.0
    max_loops: int | None = None
    strict: bool = False
    #: Seconds of discovery before the first message (0: none, as ``ros2 bag play``).
    discovery_wait: float = DISCOVERY_FIRST


@dataclass
class PlayReport:
    """What a replay published and how close to schedule."""

    published: dict[str, int] = field(default_factory=dict)
    errors_ns: list[int] = field(default_factory=list)
    loops: int = 0
    elapsed_s: float = 0.0
    bag_span_s: float = 0.0
    interrupted: bool = False
    generated_clock: bool = False

    @property
    def message_count(self) -> int:
        return sum(self.published.values())

    def timing(self) -> dict[str, float]:
        """Publish time minus schedule, ms: p50, p99, max (empty if nothing was published)."""
        if not self.errors_ns:
            return {}
        errors = np.asarray(self.errors_ns, dtype=float) / 1e6
        return {
            "p50_ms": float(np.percentile(errors, 50)),
            "p99_ms": float(np.percentile(errors, 99)),
            "max_ms": float(errors.max()),
        }


def select_topics(bag_topics: dict[str, TopicInfo], options: PlayOptions) -> list[str]:
    """Topics to replay; BagError naming any requested topic the bag lacks."""
    requested = list(options.topics or [])
    for name in [*requested, *options.exclude]:
        if name not in bag_topics:
            raise BagError(
                f"the bag has no topic {name}; it has {', '.join(sorted(bag_topics)) or 'none'}"
            )
    chosen = [t for t in requested or list(bag_topics) if t not in options.exclude]
    if options.clock_hz is not None and CLOCK_TOPIC in bag_topics and CLOCK_TOPIC not in chosen:
        chosen.append(CLOCK_TOPIC)  # --clock: the recorded /clock is always replayed
    if not chosen:
        raise BagError("nothing to replay: --topics/--exclude leave no topic")
    return chosen


def publisher_qos(info: TopicInfo) -> Any:
    """QoS matching what was recorded (:mod:`servo_sil.ros.qos`): reliable / transient-local if
    every offer was."""
    from servo_sil.ros.qos import Offer, keep_last, match_offers

    offers = [Offer.of_record(o) for o in info.offered_qos_profiles]
    return keep_last(match_offers(offers, Offer(reliable=True, latched=False)), PUBLISHER_DEPTH)


def clock_bytes(stamp_ns: int) -> bytes:
    """Exact CDR bytes of a ``rosgraph_msgs/msg/Clock``."""
    from servo_sil.bag.schemas import typestore

    store = typestore()
    clock = store.types[CLOCK_TYPE]
    time_type = store.types["builtin_interfaces/msg/Time"]
    sec, nanosec = split_ns(stamp_ns)
    msg = clock(clock=time_type(sec=sec, nanosec=nanosec))
    return bytes(store.serialize_cdr(msg, CLOCK_TYPE))


def generated_clock(start_ns: int, end_ns: int, hz: float) -> Iterator[tuple[int, str, bytes]]:
    """``(log time, /clock, bytes)`` every 1/hz s of bag time over ``[start_ns, end_ns]``."""
    step = max(1, round(NANOSECONDS / hz))
    stamp = start_ns
    while stamp <= end_ns:
        yield stamp, CLOCK_TOPIC, clock_bytes(stamp)
        stamp += step


class PlayerNode:
    """The ``bag_player`` node: publishers, the ``paused`` parameter and its executor thread."""

    def __init__(self, context: Any, topics: dict[str, TopicInfo], start_paused: bool) -> None:
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.node import Node

        self.node = Node(PLAYER_NODE, context=context)
        self.started = time.monotonic()
        self.paused = threading.Event()
        if start_paused:
            self.paused.set()
        self.node.declare_parameter(
            "paused",
            bool(start_paused),
            ParameterDescriptor(description="true: replay holds; false: it goes on"),
        )
        self.node.add_post_set_parameters_callback(self._on_parameters)
        self.publishers = {
            name: self.node.create_publisher(message_class(info.msgtype), name, publisher_qos(info))
            for name, info in topics.items()
        }
        self._spinner = SpinThread(self.node, context, "bag_player_spin")

    def _on_parameters(self, parameters: list[Any]) -> None:
        for parameter in parameters:
            if parameter.name == "paused":
                self.set_paused(bool(parameter.value))

    def set_paused(self, paused: bool) -> None:
        if paused:
            self.paused.set()
        else:
            self.paused.clear()

    def toggle(self) -> None:
        """Flip pause (Enter on the terminal); the parameter follows."""
        from rclpy.parameter import Parameter

        self.node.set_parameters([Parameter("paused", value=not self.paused.is_set())])

    def wait_for_subscribers(self, topics: Sequence[str], timeout: float) -> list[str]:
        """Until each of ``topics`` has a matched subscriber (with no ``topics``: until any
        topic has one), at most ``timeout`` s; returns the topics still without one."""
        deadline = time.monotonic() + timeout
        while True:
            counts = {t: p.get_subscription_count() for t, p in self.publishers.items()}
            waiting = [t for t in topics if not counts[t]] if topics else []
            if not waiting and (topics or any(counts.values())):
                return []
            if time.monotonic() > deadline:
                return waiting or list(self.publishers)
            time.sleep(0.02)

    def wait_for_matches(
        self, first: float = DISCOVERY_FIRST, settle: float = DISCOVERY_SETTLE
    ) -> dict[str, tuple[int, int]]:
        """Until every subscriber that discovery shows on a replayed topic is matched by its
        publisher, so that a subscriber which exists before the replay gets every message.

        Discovery of the participants that already exist takes the first announcements of this
        one (``first`` s after the node started); after that, the graph's subscriber count of
        each topic (``count_subscribers``) must equal its publisher's matched count
        (``get_subscription_count``) and stay so for ``settle`` s. At most ``first +
        DISCOVERY_EXTRA`` s from the node's start; returns topic -> (subscribers seen, matched)
        where they still differ (a subscriber with incompatible QoS is never matched).
        """
        timeout = first + DISCOVERY_EXTRA
        state: tuple[int, ...] = ()
        since = time.monotonic()
        while True:
            now = time.monotonic()
            seen = {t: (self.node.count_subscribers(t), p.get_subscription_count())
                    for t, p in self.publishers.items()}  # fmt: skip
            current = (
                len(self.node.get_node_names()),
                *(n for pair in seen.values() for n in pair),
            )
            if current != state:
                state, since = current, now
            unmatched = {t: pair for t, pair in seen.items() if pair[1] < pair[0]}
            ready = now - self.started >= first and now - since >= settle
            if (ready and not unmatched) or now - self.started >= timeout:
                return unmatched
            time.sleep(0.01)

    def wait_for_acks(self, timeout: float = 2.0) -> None:
        """Give reliable subscribers the time to acknowledge what was published."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout
        for publisher in self.publishers.values():
            left = max(0.0, deadline - time.monotonic())
            publisher.wait_for_all_acked(Duration(nanoseconds=int(left * NANOSECONDS)))

    def destroy(self) -> None:
        self._spinner.stop(timeout=10.0)
        self.node.destroy_node()


def _stdin_toggler(player: PlayerNode, stop: threading.Event) -> None:
    for _line in sys.stdin:
        if stop.is_set():
            return
        player.toggle()


def play_bag(
    path: str | Path,
    options: PlayOptions,
    say: Callable[[str], None] | None = None,
    progress: Callable[[float, int], None] | None = None,
) -> PlayReport:
    """Replay the bag at ``path`` (see the module docstring); returns the report.

    rclpy is initialised here with its own context and shut down at the end. Ctrl-C and
    SIGTERM end the replay early (``report.interrupted``); ``say`` gets status lines and
    ``progress(fraction, messages)`` is called about every 0.5 s.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from servo_sil.ros.node_support import ensure_localhost_discovery

    if not options.rate > 0.0:
        raise BagError(f"--rate must be positive, not {options.rate:g}")
    if options.clock_hz is not None and not options.clock_hz > 0.0:
        raise BagError(f"--clock rate must be positive, not {options.clock_hz:g} Hz")
    say = say or (lambda _line: None)
    report = PlayReport()
    with BagReader(path) as bag:
        if bag.timeline == WALL_CLOCK:
            say(
                f"{bag.path.name}: log times are wall clock (an older or foreign bag): paced as"
                " recorded, not at simulation time"
            )
        names = select_topics(bag.topics, options)
        damage = bag.damage() if options.strict else []
        if damage:
            raise BagError(
                f"--strict: bag at {bag.path} is damaged ({damage[0]}"
                f"{f'; {len(damage) - 1} more' if len(damage) > 1 else ''}); nothing replayed."
                f" Without --strict the intact messages are replayed, or"
                f" `servo-sil bag repair --out DIR {bag.path}` writes a bag of them"
            )
        topics = {n: bag.topics[n] for n in names}
        start_ns = bag.start_ns + round(options.start_offset * NANOSECONDS)
        end_ns = bag.end_ns
        if bag.message_count and start_ns > end_ns:
            raise BagError(
                f"--start-offset {options.start_offset:g} s is past the end of the bag"
                f" ({bag.duration_ns / NANOSECONDS:.3f} s)"
            )
        report.generated_clock = options.clock_hz is not None and CLOCK_TOPIC not in bag.topics
        if report.generated_clock:
            topics[CLOCK_TOPIC] = TopicInfo(CLOCK_TOPIC, CLOCK_TYPE, 0)
        report.published = dict.fromkeys(topics, 0)
        report.bag_span_s = max(0, end_ns - start_ns) / NANOSECONDS

        ensure_localhost_discovery()
        context = Context()
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        previous_term = signal.getsignal(signal.SIGTERM)
        in_main = threading.current_thread() is threading.main_thread()
        if in_main:
            signal.signal(signal.SIGTERM, _raise_interrupt)
        player: PlayerNode | None = None
        stop_input = threading.Event()
        try:
            player = PlayerNode(context, topics, options.start_paused)
            if sys.stdin is not None and sys.stdin.isatty():
                threading.Thread(
                    target=_stdin_toggler, args=(player, stop_input), daemon=True
                ).start()
            if options.wait_for_subscribers:
                missing = player.wait_for_subscribers(options.topics or [], options.wait_timeout)
                if missing:
                    say(f"no subscriber after {options.wait_timeout:g} s on {', '.join(missing)}")
            waits = options.discovery_wait > 0
            unmatched = player.wait_for_matches(options.discovery_wait) if waits else {}
            for topic, (seen, matched) in unmatched.items():
                say(
                    f"warning: {seen} subscriber(s) of {topic} seen, {matched} matched after"
                    f" {options.discovery_wait + DISCOVERY_EXTRA:g} s (incompatible QoS?);"
                    " replaying anyway"
                )
            if options.delay > 0:
                time.sleep(options.delay)
            if options.start_paused:
                say(f"paused: press Enter or set parameter /{PLAYER_NODE} paused to false")
            started = time.monotonic()
            recorded = [n for n in names if n in bag.topics]
            while True:
                stream: Iterator[tuple[int, str, bytes]] = (
                    (m.log_time_ns, m.topic, m.data)
                    for m in bag.messages(
                        recorded, start_ns=start_ns, on_damage=lambda text: say(f"warning: {text}")
                    )
                )
                if report.generated_clock:
                    stream = heapq.merge(
                        stream, generated_clock(start_ns, end_ns, options.clock_hz or 1.0)
                    )
                _play_once(stream, player, options.rate, start_ns, end_ns, report, progress)
                report.loops += 1
                if not options.loop or (
                    options.max_loops is not None and report.loops >= options.max_loops
                ):
                    break
            report.elapsed_s = time.monotonic() - started
            player.wait_for_acks()
        except KeyboardInterrupt:
            report.interrupted = True
            report.elapsed_s = time.monotonic() - started if "started" in locals() else 0.0
        finally:
            stop_input.set()
            if player is not None:
                player.destroy()
            rclpy.try_shutdown(context=context)
            if in_main:
                signal.signal(signal.SIGTERM, previous_term)
    return report


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _play_once(
    stream: Iterator[tuple[int, str, bytes]],
    player: PlayerNode,
    rate: float,
    start_ns: int,
    end_ns: int,
    report: PlayReport,
    progress: Callable[[float, int], None] | None,
) -> None:
    """One pass over the bag on an absolute schedule; pauses shift the schedule."""
    publishers = player.publishers
    published = report.published
    errors = report.errors_ns
    clock = time.monotonic_ns
    span = max(1, end_ns - start_ns)
    # The first message is read before the schedule starts: opening the file (and its chunk
    # index pass) must not make the first messages late.
    first = next(stream, None)
    if first is None:
        return
    origin = clock()
    next_progress = origin + NANOSECONDS // 2
    for log_time, topic, data in itertools.chain((first,), stream):
        offset = round((log_time - start_ns) / rate)
        while True:
            if player.paused.is_set():
                held = clock()
                while player.paused.is_set():
                    time.sleep(0.02)
                origin += clock() - held
            deadline = origin + offset
            now = clock()
            if deadline <= now:
                break
            time.sleep(min(deadline - now, 50_000_000) / NANOSECONDS)
        publishers[topic].publish(data)
        errors.append(clock() - deadline)
        published[topic] += 1
        if progress is not None and now >= next_progress:
            next_progress = now + NANOSECONDS // 2
            progress(min(1.0, (log_time - start_ns) / span), sum(published.values()))
    if progress is not None:
        progress(1.0, sum(published.values()))
