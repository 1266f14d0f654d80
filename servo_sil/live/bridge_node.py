"""Live bridge node: the graph's topics and parameters over the Foxglove WebSocket protocol.

Run it as ``servo-sil live`` (standalone, on any graph of the domain), ``servo-sil run --live``
(started with the graph), or ``python -m servo_sil.live.bridge_node --ros-args -p port:=8765``.
It plays the part of foxglove_bridge, with the ``foxglove-sdk`` server:

Topics
    Every topic of the domain whose type is a standard ROS 2 Jazzy message (its ``ros2msg``
    schema text comes from :mod:`servo_sil.bag.schemas`, as in a bag) is advertised as a channel
    with ``cdr`` encoding; nothing is hard-coded, so topics that appear later (a standby
    controller, a replay) are advertised when they appear and unadvertised when they go. A
    topic is subscribed only while a client subscribes to its channel (raw, best effort, keep
    last 10: a slow bridge loses its own samples, never slows a publisher), and each message is
    forwarded as the exact CDR bytes the graph published, with its simulation time (source
    stamp, :mod:`servo_sil.bag.timeline`) as the log time.
Thinning
    At most ``max_rate`` messages per topic and second (wall time; default 100 Hz, 0: all).
Time
    The ``time`` capability: the newest graph clock (``/clock``, or ``<ns>/clock`` for a bridge
    started under the graph's namespace, as ``run --live --namespace`` does) is broadcast, so
    the app's clock follows the simulation (the messages' log times are on the same clock).
Parameters
    The ``parameters`` and ``parametersSubscribe`` capabilities, mapped to each node's standard
    parameter services (``list_parameters``, ``get_parameters``, ``set_parameters``) and to
    ``/parameter_events``, with foxglove_bridge's names ``/node.parameter``. A refused set is
    answered with the node's own reason in a status message (``Setting parameter failed:
    ...``, as ``servo-sil param set`` prints it) and with the value the node kept.

Parameters of the node
----------------------
port : int
    TCP port (``config/live.yaml``: 8765; 0 picks a free one).
address : str
    Bind address (127.0.0.1). Any other address is served with a warning: the protocol has no
    authentication, and a client can change parameters.
max_rate : float
    Hz per topic (0: no thinning).
ready_file : str
    If set, written (JSON ``{"port": P, "address": A}``) once the server listens.
discovery_period, parameter_timeout : float
    Seconds between looks at the graph; wait for a node's parameter services.

Priority: the process runs at nice 19 (``config/live.yaml`` ``niceness``), so that on a busy
machine the loop's processes get the CPU first and the bridge drops its own samples instead.

Threads: the ROS side (subscriptions, discovery, ``/clock``, parameter events) runs in the
node's executor; the server calls the listener from its own threads. Subscribe requests are
queued for the executor; parameter requests are answered from a second node (same process,
own executor thread) whose service clients the listener waits on.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node

from servo_sil.bag.errors import BagError
from servo_sil.bag.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, message_class
from servo_sil.bag.schemas import message_definition as schema_of
from servo_sil.bag.timeline import SimTimeline
from servo_sil.graph.processes import wait_for_file
from servo_sil.interfaces import CLOCK_TYPE, GRAPH_CLOCK_TOPIC, LIVE_NODE
from servo_sil.live.core import (
    RateLimiter,
    coerce_value,
    is_loopback,
    parameter_name,
    split_parameter_name,
)
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.node_support import NodeStartupError, run_node
from servo_sil.ros.qos import Match, keep_last
from servo_sil.ros.spin_thread import SpinThread
from servo_sim.parameters import load_parameters

MODULE = "servo_sil.live.bridge_node"
#: What the bridge takes from a topic: best effort (a publisher never waits for it or re-sends
#: to it), volatile, the newest 10.
LIVE_QOS = keep_last(Match(reliable=False, latched=False), 10)
PARAMETER_EVENTS = "/parameter_events"


def bridge_arguments(
    port: int, address: str, max_rate: float, ready_file: str | Path | None = None
) -> list[str]:
    """``--ros-args`` arguments (without ``--ros-args``) of a bridge process."""
    args = ["-p", f"port:={int(port)}", "-p", f"address:='{address}'"]
    args += ["-p", f"max_rate:={float(max_rate)}"]
    if ready_file is not None:
        args += ["-p", f"ready_file:='{ready_file}'"]
    return args


def wait_for_bridge(ready_file: Path, timeout: float, process: Any = None) -> dict[str, Any]:
    """Block until the bridge listens; returns ``{"port": P, "address": A}``."""
    late = f"live bridge not listening after {timeout:g} s (no {ready_file})"
    return wait_for_file(
        ready_file, lambda text: dict(json.loads(text)), timeout, process, "live bridge", late
    )


class ParameterBroker:
    """Answers the protocol's parameter requests through the nodes' standard services.

    Runs its own node and executor thread, so that the server's threads can wait for answers
    while the bridge's executor goes on forwarding messages.
    """

    def __init__(self, context: Any, timeout: float, own_nodes: Iterable[str]) -> None:
        self.node = Node(f"{LIVE_NODE}_parameters", context=context)
        self.timeout = timeout
        self._own = {"/" + n.lstrip("/") for n in own_nodes} | {
            self.node.get_fully_qualified_name()
        }
        self._clients: dict[tuple[str, str], Any] = {}
        self._lock = threading.Lock()
        self._spinner = SpinThread(self.node, context, "live_parameters", period=0.05)

    def close(self) -> None:
        self._spinner.stop(timeout=1.0)
        self.node.destroy_node()

    # -- service calls ----------------------------------------------------------------------
    def _call(self, node: str, service: str, request: Any) -> Any:
        from servo_sil.ros.parameter_values import parameter_service

        with self._lock:
            client = self._clients.get((node, service))
            if client is None:
                client = self.node.create_client(parameter_service(service), f"{node}/{service}")
                self._clients[(node, service)] = client
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise LookupError(f"node {node} has no {service} service (is it running?)")
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(self.timeout) or future.result() is None:
            raise TimeoutError(f"{node}/{service} did not answer within {self.timeout:g} s")
        return future.result()

    def nodes(self) -> list[str]:
        """Fully qualified names of the other nodes of the graph."""
        names = self.node.get_node_names_and_namespaces()
        full = {("/" + ns.strip("/") + "/" + n).replace("//", "/") for n, ns in names}
        return sorted(full - self._own)

    def get(self, names: Sequence[str]) -> list[tuple[str, Any]]:
        """``(protocol name, rcl ParameterValue)`` of ``names`` (all parameters if empty)."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        wanted: dict[str, list[str]] = {}
        if names:
            for name in names:
                try:
                    node, parameter = split_parameter_name(name)
                except ValueError:
                    continue
                wanted.setdefault(node, []).append(parameter)
        else:
            for node in self.nodes():
                try:
                    listed = self._call(node, "list_parameters", ListParameters.Request())
                except (LookupError, TimeoutError):
                    continue
                wanted[node] = sorted(listed.result.names)
        out: list[tuple[str, Any]] = []
        for node, parameters in wanted.items():
            if not parameters:
                continue
            try:
                response = self._call(
                    node, "get_parameters", GetParameters.Request(names=parameters)
                )
            except (LookupError, TimeoutError):
                continue
            for parameter, value in zip(parameters, response.values, strict=False):
                if value.type != 0:  # not set: not reported
                    out.append((parameter_name(node, parameter), value))
        return out

    def set(self, name: str, value: Any) -> str | None:
        """Set one parameter; None on success, else the reason (the node's own if it refused)."""
        from rcl_interfaces.msg import Parameter as RclParameter
        from rcl_interfaces.srv import GetParameters, SetParameters

        from servo_sil.errors import SilError
        from servo_sil.ros.parameter_values import parameter_value

        try:
            node, parameter = split_parameter_name(name)
            current = self._call(node, "get_parameters", GetParameters.Request(names=[parameter]))
            kind = current.values[0].type if current.values else 0
            if kind == 0:
                return f"node {node} has no parameter {parameter}"
            request = SetParameters.Request(
                parameters=[
                    RclParameter(name=parameter, value=parameter_value(coerce_value(value, kind)))
                ]
            )
            (result,) = self._call(node, "set_parameters", request).results
        except (ValueError, LookupError, TimeoutError, SilError) as error:
            return str(error)
        return None if result.successful else result.reason


def foxglove_parameter(name: str, value: Any) -> Any:
    """A ``foxglove.Parameter`` of an rcl ParameterValue (doubles keep their float type)."""
    import foxglove

    from servo_sil.ros.parameter_values import python_value

    native = python_value(value)
    if value.type == 3:
        return foxglove.Parameter(name, value=float(native), type=foxglove.ParameterType.Float64)
    if value.type == 8:
        return foxglove.Parameter(
            name, value=[float(v) for v in native], type=foxglove.ParameterType.Float64Array
        )
    if value.type == 5:
        return foxglove.Parameter(name, value=bytes(native), type=foxglove.ParameterType.ByteArray)
    if value.type in (6, 7, 9):
        native = list(native)
    return foxglove.Parameter(name, value=native)


class Listener:
    """The server's callbacks (called from the server's threads)."""

    def __init__(self, bridge: LiveBridge) -> None:
        self.bridge = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.bridge.request(("subscribe", channel.topic, client.id))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.bridge.request(("unsubscribe", channel.topic, client.id))

    def on_get_parameters(
        self, client: Any, param_names: list[str], request_id: str | None = None
    ) -> list[Any]:
        try:
            return [foxglove_parameter(n, v) for n, v in self.bridge.broker.get(param_names)]
        except Exception as error:  # never let a request take the bridge down
            self.bridge.status(f"getting parameters failed: {error}", error=True)
            return []

    def on_set_parameters(
        self, client: Any, parameters: list[Any], request_id: str | None = None
    ) -> list[Any]:
        accepted, refused = [], []
        for parameter in parameters:
            try:
                reason = self.bridge.broker.set(parameter.name, parameter.get_value())
            except Exception as error:
                reason = str(error)
            if reason is not None:
                refused.append(parameter.name)
                self.bridge.status(f"Setting parameter failed: {reason}", error=True)
                self.bridge.get_logger().warning(f"{parameter.name}: refused: {reason}")
            else:
                accepted.append(parameter)
                self.bridge.get_logger().info(f"{parameter.name} set to {parameter.get_value()!r}")
        # An accepted value is the node's value now (set_parameters stores what it accepts):
        # only the refused ones are read back, for the values they kept.
        return accepted + (self.on_get_parameters(client, refused, request_id) if refused else [])

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.bridge.watch_parameters(param_names, True)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.bridge.watch_parameters(param_names, False)


class LiveBridge(GraphNode):
    """The ``live_bridge`` node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__(LIVE_NODE)
        import foxglove
        from foxglove.websocket import Capability

        defaults = load_parameters("live")
        port = int(self.declare_parameter("port", int(defaults["port"])).value)
        address = str(self.declare_parameter("address", str(defaults["address"])).value)
        max_rate = float(self.declare_parameter("max_rate", float(defaults["max_rate"])).value)
        period = float(
            self.declare_parameter("discovery_period", float(defaults["discovery_period"])).value
        )
        timeout = float(
            self.declare_parameter("parameter_timeout", float(defaults["parameter_timeout"])).value
        )
        ready_file = str(self.declare_parameter("ready_file", "").value)
        if not 0 <= port <= 65535:
            raise NodeStartupError(f"port must lie in [0, 65535], got {port}")
        try:
            self.limiter = RateLimiter(max_rate)
        except ValueError as error:
            raise NodeStartupError(str(error)) from None
        if not period > 0 or not timeout > 0:
            raise NodeStartupError("discovery_period and parameter_timeout must be positive")
        if not is_loopback(address):
            self.get_logger().warning(
                f"serving on {address}, not only on this machine: anyone who reaches port"
                f" {port} sees the graph and can change its parameters (no authentication)"
            )
        self._foxglove = foxglove
        self.timeline = SimTimeline()
        self._sink_context = foxglove.Context()
        self._live_requests: deque[tuple[str, str, int]] = deque()
        self._live_channels: dict[str, Any] = {}
        self._live_types: dict[str, str] = {}
        self._live_clients: dict[str, set[int]] = {}
        self._live_subscriptions: dict[str, Any] = {}
        self._live_skipped: set[str] = set()
        self._live_watched: set[str] = set()
        self._live_watch_all = False
        self._live_lock = threading.Lock()
        self.broker = ParameterBroker(self.context, timeout, [self.get_fully_qualified_name()])
        try:
            self.server = foxglove.start_server(
                name=f"servo_sil {LIVE_NODE}",
                host=address,
                port=port,
                capabilities=[Capability.Parameters, Capability.Time],
                server_listener=Listener(self),  # type: ignore[arg-type]  # duck-typed
                context=self._sink_context,
            )
        except Exception as error:  # the SDK raises its own types for a busy port, bad host
            self.broker.close()
            raise NodeStartupError(f"cannot serve on {address}:{port}: {error}") from None
        self.port = int(self.server.port)
        self.address = address
        clock = self.create_subscription(
            message_class(CLOCK_TYPE), GRAPH_CLOCK_TOPIC, self._on_clock, LIVE_QOS, raw=True
        )
        #: The graph's clock under the bridge's namespace (``/clock`` without one).
        self._clock_topic = clock.topic_name
        self.timeline.add_clock(self._clock_topic)
        from rcl_interfaces.msg import ParameterEvent

        self.create_subscription(ParameterEvent, PARAMETER_EVENTS, self._on_parameter_event, 100)
        self.create_timer(0.02, self._serve_requests)
        self.create_timer(period, self.discover)
        self.discover()
        if ready_file:
            path = Path(ready_file)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps({"port": self.port, "address": address}))
            tmp.replace(path)
        rate = f"at most {max_rate:g} Hz per topic" if max_rate > 0 else "every message"
        self.get_logger().info(
            f"live view on ws://{address}:{self.port} (Foxglove WebSocket, {rate})"
        )

    # -- from the server's threads --------------------------------------------------------------
    def request(self, item: tuple[str, str, int]) -> None:
        """Queue a (un)subscribe for the executor."""
        self._live_requests.append(item)

    def status(self, message: str, error: bool = False) -> None:
        level = self._foxglove.StatusLevel.Error if error else self._foxglove.StatusLevel.Info
        self.server.publish_status(message, level)

    def watch_parameters(self, names: Sequence[str], watch: bool) -> None:
        with self._live_lock:
            if watch:
                self._live_watched.update(names)
                self._live_watch_all = self._live_watch_all or not names
            else:
                self._live_watched.difference_update(names)
                self._live_watch_all = self._live_watch_all and bool(names)

    # -- executor -----------------------------------------------------------------------------
    def _serve_requests(self) -> None:
        while self._live_requests:
            verb, topic, client = self._live_requests.popleft()
            clients = self._live_clients.setdefault(topic, set())
            if verb == "subscribe":
                clients.add(client)
                if topic not in self._live_subscriptions and topic in self._live_types:
                    self._live_subscriptions[topic] = self.create_subscription(
                        message_class(self._live_types[topic]),
                        topic,
                        self._forwarder(topic),
                        LIVE_QOS,
                        raw=True,
                    )
            else:
                clients.discard(client)
                if not clients and topic in self._live_subscriptions:
                    self.destroy_subscription(self._live_subscriptions.pop(topic))

    def _forwarder(self, topic: str) -> Callable[[bytes], None]:
        channel = self._live_channels[topic]
        allow = self.limiter.allow
        times = self.timeline.times
        stamped = self.timeline.stamped(topic, self._live_types[topic])
        now = time.monotonic_ns

        def forward(data: bytes) -> None:
            if allow(topic, now()):
                channel.log(data, log_time=times(topic, stamped, data)[0])

        return forward

    def _on_clock(self, data: bytes) -> None:
        stamp, _ = self.timeline.times(self._clock_topic, True, data)
        self.server.broadcast_time(stamp)

    def _on_parameter_event(self, event: Any) -> None:
        node = event.node
        changed = [*event.new_parameters, *event.changed_parameters]
        with self._live_lock:
            watched, everything = set(self._live_watched), self._live_watch_all
        updates = []
        for parameter in changed:
            name = parameter_name(node, parameter.name)
            if everything or name in watched:
                updates.append(foxglove_parameter(name, parameter.value))
        if updates:
            self.server.publish_parameter_values(updates)

    def discover(self) -> None:
        """Advertise new topics of the graph, unadvertise those that are gone."""
        present: set[str] = set()
        for topic, types in self.get_topic_names_and_types():
            if len(types) != 1 or self.count_publishers(topic) == 0:
                continue
            present.add(topic)
            if topic in self._live_channels or topic in self._live_skipped:
                continue
            try:
                definition = schema_of(types[0])
                message_class(types[0])
            except BagError as error:
                self._live_skipped.add(topic)
                self.get_logger().warning(f"not serving {topic}: {error}")
                continue
            schema = self._foxglove.Schema(
                name=types[0], encoding=SCHEMA_ENCODING, data=definition.text.encode()
            )
            self._live_types[topic] = types[0]
            self._live_channels[topic] = self._foxglove.Channel(
                topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._sink_context
            )
        for topic in [t for t in self._live_channels if t not in present]:
            if topic in self._live_subscriptions:
                self.destroy_subscription(self._live_subscriptions.pop(topic))
            self._live_channels.pop(topic).close()
            self._live_types.pop(topic, None)

    def close(self) -> None:
        """Stop the server and the parameter node (``run_node`` calls it at exit)."""
        self.server.stop()
        self.broker.close()


def lower_priority(niceness: int) -> int:
    """Raise the nice level of every thread of this process to ``niceness`` (never lowers it);
    returns the main thread's level.

    Called before rclpy starts, so that the middleware's threads, which do most of the
    receiving, inherit it (Linux applies nice per thread; a new thread inherits its creator's).
    """
    import os

    tasks = Path("/proc/self/task")
    for tid in [int(t.name) for t in tasks.iterdir()] if tasks.is_dir() else [0]:
        with contextlib.suppress(OSError):
            if os.getpriority(os.PRIO_PROCESS, tid) < niceness:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
    return os.getpriority(os.PRIO_PROCESS, 0)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``live_bridge``: lowest CPU priority (``config/live.yaml``), then spin."""
    lower_priority(int(load_parameters("live").get("niceness", 0)))
    return run_node(LiveBridge, args)


if __name__ == "__main__":
    sys.exit(main())
