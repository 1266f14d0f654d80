"""Recorder node: writes every message of the graph's topics (exact CDR bytes) to a rosbag2 bag.

Run it as ``bag_recorder`` or ``python -m servo_sil.bag.recorder_node --ros-args -p output:=DIR``.
Build the command line with :func:`recorder_command` (it quotes the settings JSON for ``-p``).

Parameters
----------
output : str
    Bag folder to create (required; must not exist or be empty).
topics : string[]
    Topics to record (full names). Empty (default): every topic of the graph under the
    recorder's namespace (``interfaces.GraphNames``) it discovers, for any controller name,
    including topics that appear later.
controllers : string[]
    With ``topics`` empty: the controllers whose topics must be subscribed before the recorder
    reports ready (the four fixed graph topics always are).
settings_json : str
    Run settings (a JSON object) stored with the bag; see :mod:`servo_sil.bag.writer`.
ready_file : str
    If set, written (atomically, JSON ``{"topics": [...]}``) once every expected topic is
    subscribed and matched with a publisher, plus ``ready_delay`` seconds for the publishers' side
    of the match. Wait for it with :func:`wait_for_recorder`.
chunk_size : int, flush_interval : float
    Bag chunking (bytes, seconds); ``flush_interval`` bounds the data a SIGKILL loses.
write_thread : bool
    Compress and write full chunks in a worker thread (default), or in the loop's thread.
depth : int
    History depth of each subscription (reliable, keep-last).
timeline : str
    ``simulation`` (default): log and publish times on the simulation clock
    (:mod:`servo_sil.bag.timeline`); ``wall_clock``: the system clock at reception, as a plain
    ``ros2 bag record`` (for graphs without a simulated clock).

Readiness
---------
The launcher starts the recorder after the publishers of the graph exist, passes ``ready_file``,
and calls ``wait_for_recorder(ready_file, timeout, process)`` before releasing t = 0. The recorder
also logs ``recording N topics: ...`` at that moment. The strict check is on the publishers' side
(each graph publisher sees the recorder in ``get_subscription_count()``), which the simulator's
start-up wait already does; the ready file is for launchers that cannot do that.

Taking messages
---------------
Every topic is a raw :class:`~servo_sil.ros.hot_loop.HotInput` taken by the process's HotLoop
(a WaitSet and ``take``, no executor callbacks), in its own process or in the composed one; the
executor only serves the node's services. A take gives the bytes, not the middleware's receive
timestamp, which the simulation timeline does not need.

Timing
------
On the simulation timeline (the default), as ``ros2 bag record --use-sim-time``: the log time
and MCAP publish time of a stamped message (every graph topic, ``/clock`` included) are its
source stamp, read from the CDR bytes; an unstamped message gets the newest ``/clock`` (see
:mod:`servo_sil.bag.timeline`). The bag says so in ``custom_data`` (``servo_sil_timeline:
simulation``). With ``timeline:=wall_clock`` both are the system clock at reception.

Stopping
--------
On SIGINT or SIGTERM it stops discovering, takes every message still queued (:func:`drain`: until
it holds as many as the graph's processes say they published, see ``$SERVO_SIL_COUNTS_DIR``, and
the topics are quiet), finalises the bag and logs one line with the messages recorded per topic.
After SIGKILL run ``servo-sil bag repair OUTPUT``.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.topic_endpoint_info import TopicEndpointInfo

from servo_sil.bag.errors import BagError
from servo_sil.bag.schemas import message_class
from servo_sil.bag.timeline import SIMULATION, TIMELINE_KEY, WALL_CLOCK, SimTimeline
from servo_sil.bag.writer import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_FLUSH_INTERVAL,
    BagWriter,
    qos_profile,
)
from servo_sil.graph.processes import node_command, wait_for_file
from servo_sil.interfaces import (
    COUNTS_DIR_ENV,
    RECORDER_DRAIN_LIMIT,
    RECORDER_NODE,
    GraphNames,
    read_publish_counts,
)
from servo_sil.ros.diagnostics import OK, WARN, Health, NodeDiagnostics
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.hot_loop import HotInput, HotLoop
from servo_sil.ros.node_support import (
    NodeStartupError,
    run_nodes,
)
from servo_sil.ros.qos import Offer, keep_last, match_offers

MODULE = "servo_sil.bag.recorder_node"
DEFAULT_DEPTH = 10000
DISCOVERY_PERIOD = 0.1
#: Stopping: how long the topics must be quiet once every counted message is in, s.
QUIET_PERIOD = 0.2
#: Stopping: give up once no message came for this long, s, or after RECORDER_DRAIN_LIMIT s in all.
STALL_TIMEOUT = 3.0


# -- helpers for the launcher ----------------------------------------------------------------
def yaml_quoted(text: str) -> str:
    """``text`` as a single-quoted YAML scalar, so ``-p name:=VALUE`` keeps it a string."""
    return "'" + text.replace("'", "''") + "'"


def recorder_arguments(
    output: str | os.PathLike[str],
    *,
    settings: Mapping[str, Any] | None = None,
    ready_file: str | os.PathLike[str] | None = None,
    topics: Sequence[str] = (),
    controllers: Sequence[str] = (),
    extra: Mapping[str, str | int | float] | None = None,
) -> list[str]:
    """``--ros-args`` arguments (without ``--ros-args``) of a recorder run."""
    args = ["-p", f"output:={os.fspath(output)}"]
    if settings is not None:
        args += ["-p", f"settings_json:={yaml_quoted(json.dumps(dict(settings)))}"]
    if ready_file is not None:
        args += ["-p", f"ready_file:={yaml_quoted(os.fspath(ready_file))}"]
    if topics:
        args += ["-p", f"topics:=[{', '.join(topics)}]"]
    if controllers:
        args += ["-p", f"controllers:=[{', '.join(controllers)}]"]
    for name, value in (extra or {}).items():
        args += ["-p", f"{name}:={value}"]
    return args


def recorder_command(output: str | os.PathLike[str], **kwargs: Any) -> list[str]:
    """Full command line of a recorder process (see :func:`recorder_arguments`)."""

    return node_command(MODULE, recorder_arguments(output, **kwargs))


def wait_for_recorder(
    ready_file: str | os.PathLike[str],
    timeout: float = 20.0,
    process: Any = None,
    poll: float = 0.02,
) -> list[str]:
    """Block until the recorder has written ``ready_file``; returns the topics it records.

    ``process`` (a ``ManagedProcess`` or ``Popen``) is checked so that a recorder that died
    raises at once. Raises :class:`SilError` on timeout or early exit, with the log tail.
    """
    late = (
        f"bag recorder not ready after {timeout:g} s (no {ready_file}): are the graph's"
        " publishers running in the same ROS_DOMAIN_ID?"
    )
    return wait_for_file(
        ready_file,
        lambda text: list(json.loads(text)["topics"]),
        timeout,
        process,
        "bag recorder",
        late,
        poll,
    )


# -- QoS ---------------------------------------------------------------------------------------
def offered_profile(info: TopicEndpointInfo) -> dict[str, Any]:
    """A publisher's offered QoS in the bag metadata layout."""
    qos = info.qos_profile

    def ns(duration: Any) -> int | None:
        value = duration.nanoseconds
        return None if value >= 9223372036854775807 else int(value)

    return qos_profile(
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        history=qos.history.name.lower(),
        depth=qos.depth,
        deadline_ns=ns(qos.deadline),
        lifespan_ns=ns(qos.lifespan),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_ns=ns(qos.liveliness_lease_duration),
    )


def subscription_qos(offers: Sequence[TopicEndpointInfo], depth: int) -> QoSProfile:
    """QoS matching every publisher (as rosbag2 adapts it, :mod:`servo_sil.ros.qos`): reliable
    and transient-local when all publishers offer it, keep-last ``depth``."""
    match = match_offers([Offer.of_profile(o.qos_profile) for o in offers], Offer(True, True))
    return keep_last(match, depth, automatic_liveliness=True)


def graph_topic_type(topic: str, namespace: str = "") -> str | None:
    """Type of ``topic`` if it is a topic of the graph under ``namespace`` (for any controller
    name), else None."""
    return GraphNames(namespace).topic_type(topic)


# -- the node ------------------------------------------------------------------------------------
class RecorderNode(GraphNode):
    """Subscribes (raw) to the graph's topics and writes each message to a :class:`BagWriter`."""

    def __init__(self, **options: Any) -> None:
        super().__init__(RECORDER_NODE, **options)
        output = self.declare_parameter("output", "").value
        if not output:
            raise NodeStartupError("parameter output (the bag folder) is required")
        self._topics = self._string_array("topics")
        controllers = self._string_array("controllers")
        settings_json = self.declare_parameter("settings_json", "").value
        self._ready_file = self.declare_parameter("ready_file", "").value
        self._ready_delay = float(self.declare_parameter("ready_delay", 0.2).value)
        chunk_size = int(self.declare_parameter("chunk_size", DEFAULT_CHUNK_SIZE).value)
        flush_interval = float(
            self.declare_parameter("flush_interval", DEFAULT_FLUSH_INTERVAL).value
        )
        self._depth = int(self.declare_parameter("depth", DEFAULT_DEPTH).value)
        threaded = bool(self.declare_parameter("write_thread", True).value)
        timeline = str(self.declare_parameter("timeline", SIMULATION).value)
        if timeline not in (SIMULATION, WALL_CLOCK):
            raise NodeStartupError(
                f"parameter timeline must be {SIMULATION} or {WALL_CLOCK}, got {timeline!r}"
            )
        self._timeline = SimTimeline() if timeline == SIMULATION else None
        try:
            settings = json.loads(settings_json) if settings_json else None
        except ValueError as error:
            raise NodeStartupError(f"parameter settings_json is not JSON: {error}") from None
        if settings is not None and not isinstance(settings, dict):
            raise NodeStartupError("parameter settings_json must be a JSON object")
        #: The graph's names under the recorder's namespace (``-r __ns:=``).
        self.names = GraphNames(self.get_namespace().rstrip("/"))
        self._expected = (
            set(self._topics) if self._topics else set(self.names.graph_topics(controllers))
        )
        self.writer = BagWriter(
            output,
            settings=settings,
            chunk_size=chunk_size,
            flush_interval=flush_interval,
            threaded=threaded,
        )
        self.writer.set_custom_data(TIMELINE_KEY, timeline)
        try:
            self.writer.open()
        except BagError as error:
            raise NodeStartupError(str(error)) from None
        self._subscriptions_by_topic: dict[str, HotInput] = {}
        #: The process's HotLoop (``bind_loop``): every topic is taken in its thread.
        self.hot_loop: HotLoop | None = None
        self._skipped: set[str] = set()
        self._ready_since: float | None = None
        self._ready = False
        self._cpu_at_ready = 0.0
        self._started = time.monotonic()
        self._discovering = True
        #: Messages recorded and behind on /diagnostics, about once a second.
        self.diagnostics = NodeDiagnostics(self, "recording", self.health)
        self.get_logger().info(f"recording to {output}")

    def bind_loop(self, loop: HotLoop) -> None:
        """Subscribe through the process's HotLoop (``run_nodes`` binds it, in either layout),
        and discover and flush in the loop's thread: the executor's thread never touches the bag
        while the loop writes to it."""
        self.hot_loop = loop
        if loop.budget is not None:
            self.writer.flush_if_due = loop.budget.wrap("recorder", self.writer.flush_if_due)  # type: ignore[method-assign]
        loop.every(DISCOVERY_PERIOD, self._discover_while_discovering)
        loop.every(self.writer.flush_interval / 2, self.writer.flush_if_due)
        self.diagnostics.bind(loop)

    def _string_array(self, name: str) -> list[str]:
        self.declare_parameter(name, Parameter.Type.STRING_ARRAY)
        try:
            return [str(v) for v in self.get_parameter(name).value if str(v)]
        except ParameterUninitializedException:
            return []

    # discovery
    def wanted_type(self, topic: str, types: Sequence[str]) -> str | None:
        """Type to record ``topic`` as, or None if it is not recorded."""
        if self._topics:
            if topic not in self._topics:
                return None
            expected = types[0] if len(types) == 1 else None
        else:
            expected = graph_topic_type(topic, self.names.namespace)
        if expected is None or expected not in types:
            if topic not in self._skipped and (self._topics or expected is not None):
                self._skipped.add(topic)
                self.get_logger().warning(
                    f"not recording {topic}: type {', '.join(types)}"
                    + (f", expected {expected}" if expected else " (several types)")
                )
            return None
        return expected

    def _discover_while_discovering(self) -> None:
        if self._discovering:
            self.discover()

    def discover(self) -> None:
        """Subscribe to new topics; write the ready file once the expected ones are matched."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subscriptions_by_topic or topic in self._skipped:
                continue
            msgtype = self.wanted_type(topic, types)
            if msgtype is None:
                continue
            offers = [
                o for o in self.get_publishers_info_by_topic(topic) if o.topic_type == msgtype
            ]
            if not offers:
                continue
            try:
                self._subscribe(topic, msgtype, offers)
            except BagError as error:  # e.g. a type without definition: record the rest
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic}: {error}")
        if not self._ready:
            self._check_ready()
        if self._topics and self._ready and set(self._topics) <= set(self._subscriptions_by_topic):
            # An explicit list is complete: stop polling the graph (it cost about 9 % of the
            # recorder's CPU at 10 Hz for the whole run).
            self.stop_discovery()

    def _subscribe(self, topic: str, msgtype: str, offers: list[TopicEndpointInfo]) -> None:
        topic_id = self.writer.add_topic(
            topic, msgtype, offered_qos_profiles=[offered_profile(o) for o in offers]
        )
        if self.hot_loop is None:
            raise NodeStartupError("the recorder takes its topics through a HotLoop (run_nodes)")
        qos = subscription_qos(offers, self._depth)
        callback = self._callback(topic, msgtype, topic_id)
        self._subscriptions_by_topic[topic] = self.hot_loop.add(
            HotInput(self, message_class(msgtype), topic, qos, callback, background=True)
        )

    def _callback(self, topic: str, msgtype: str, topic_id: int) -> Callable[[bytes], None]:
        write = self.writer.write
        timeline = self._timeline
        if timeline is None:
            # rclpy 7.1's EventsExecutor cannot call (message, info) callbacks, so the receive
            # time is taken here, as ros2 bag record does (its clock at the callback).
            now = time.time_ns

            def on_message(data: bytes) -> None:
                write(topic_id, now(), data)

            return on_message
        append = self.writer.appender(topic_id)
        if self.hot_loop is not None and self.hot_loop.budget is not None:
            append = self.hot_loop.budget.wrap("recorder", append)
        return timeline.recorder(topic, msgtype, append)

    def _check_ready(self) -> None:
        subscriptions = self._subscriptions_by_topic
        matched = all(
            topic in subscriptions and subscriptions[topic].handle.get_publisher_count() > 0
            for topic in self._expected
        )
        if not matched:
            self._ready_since = None
            return
        now = time.monotonic()
        if self._ready_since is None:
            self._ready_since = now
        if now - self._ready_since < self._ready_delay:
            return
        self._ready = True
        self._cpu_at_ready = time.process_time()
        topics = sorted(subscriptions)
        if self._ready_file:
            path = Path(self._ready_file)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps({"topics": topics}))
            tmp.replace(path)
        self.get_logger().info(f"recording {len(topics)} topics: {' '.join(topics)}")

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def recorded_topics(self) -> set[str]:
        """The topics subscribed so far."""
        return set(self._subscriptions_by_topic)

    # health
    def behind(self) -> tuple[int, int]:
        """``(published, not yet recorded)`` on the recorded topics, from the publish ledgers of
        the graph's processes (``$SERVO_SIL_COUNTS_DIR``; none without it)."""
        published = {
            topic: count
            for topic, count in read_publish_counts(os.environ.get(COUNTS_DIR_ENV)).items()
            if topic in self._subscriptions_by_topic
        }
        counts = self.writer.counts()
        return sum(published.values()), sum(
            max(0, n - counts.get(topic, 0)) for topic, n in published.items()
        )

    def health(self, final: bool = False) -> Health:
        """Messages recorded, published and not (yet) recorded, the bag: a /diagnostics report.
        ``final``: after the stop, when what is not recorded is lost."""
        published, behind = self.behind()
        values = [
            ("messages recorded", str(self.writer.message_count)),
            ("messages published (ledgers)", str(published)),
            ("lost" if final else "published, not recorded yet", str(behind)),
            ("topics", str(len(self._subscriptions_by_topic))),
            ("bag", str(self.writer.path)),
        ]
        if final:
            level = WARN if behind else OK
            return Health(
                level, f"bag closed: {self.writer.message_count} messages, {behind} lost", values
            )
        if not self._ready:
            return Health(OK, "waiting for the graph's topics", values)
        if behind > self._depth // 2:
            return Health(
                WARN,
                f"{behind} messages behind: the publishers' history ({self._depth}) may overflow",
                values,
            )
        return Health(OK, f"recording: {self.writer.message_count} messages", values)

    # shutdown
    def stop_discovery(self) -> None:
        """No new subscriptions from now on (used while draining)."""
        self._discovering = False

    def close(self) -> None:
        """Finalise the bag and log what was recorded (called by ``run_nodes`` at exit)."""
        if not self.writer.is_open:
            return
        final = self.health(final=True)
        try:
            summary = self.writer.close()
        except BagError as error:
            print(f"[{RECORDER_NODE}] error: {error}", file=sys.stderr)
            return
        counts = ", ".join(f"{t} {n}" for t, n in summary.topics.items()) or "no topics"
        print(
            f"[{RECORDER_NODE}] recorded {summary.message_count} messages,"
            f" {summary.duration_s:.3f} s, to {summary.path}: {counts}"
            f" (CPU {time.process_time() - self._cpu_at_ready:.2f} s since ready)",
            flush=True,
        )
        self.diagnostics.publish(final)
        self.diagnostics.wait_for_acknowledgements()


def serve_recorder(nodes: list[GraphNode], loop: HotLoop) -> None:
    """The recorder's own process: every topic taken through the process's WaitSet (its
    HotLoop, as in the composed layout) until SIGINT/SIGTERM, then :func:`drain`."""
    with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
        loop.spin()
    node = nodes[0]
    assert isinstance(node, RecorderNode)
    drain(node, loop.poll)


def drain(
    node: RecorderNode,
    poll: Callable[[float], object],
    stall_timeout: float = STALL_TIMEOUT,
    limit: float = RECORDER_DRAIN_LIMIT,
) -> None:
    """Take what is still queued for the bag after a stop request.

    A recorder that fell behind (a loaded machine) holds the rest of the run in its readers'
    histories, already acknowledged to the publishers, which may have exited. The launcher stops
    it last, when every node process has written how many messages it published
    (``$SERVO_SIL_COUNTS_DIR``): it takes messages until it has that many on each topic it
    records, then until the topics are quiet for QUIET_PERIOD (publishers that wrote no counts,
    e.g. on another host). It gives up after ``stall_timeout`` s without a message, or ``limit``
    s in all, and says how many it did not get.
    """
    node.stop_discovery()
    expected = {
        topic: count
        for topic, count in read_publish_counts(os.environ.get(COUNTS_DIR_ENV)).items()
        if topic in node.recorded_topics
    }
    started = last_message = time.monotonic()
    first_count = last_count = node.writer.message_count
    missing = 0
    while node.context.ok():
        poll(0.02)
        now = time.monotonic()
        count = node.writer.message_count
        if count != last_count:
            last_count, last_message = count, now
        counts = node.writer.counts()
        missing = sum(max(0, n - counts.get(topic, 0)) for topic, n in expected.items())
        quiet = now - last_message
        if (missing == 0 and quiet >= QUIET_PERIOD) or quiet >= stall_timeout:
            break
        if now - started >= limit:
            break
    taken = last_count - first_count
    if taken > 10_000 or time.monotonic() - started > 1.0:
        node.get_logger().info(
            f"took {taken} queued messages in {time.monotonic() - started:.1f} s after the stop"
        )
    if missing:
        node.get_logger().warning(
            f"{missing} published messages did not reach the recorder within"
            f" {time.monotonic() - started:.1f} s of the stop"
        )


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``bag_recorder``."""
    return run_nodes([RecorderNode], args, main=serve_recorder)


if __name__ == "__main__":
    sys.exit(main())
