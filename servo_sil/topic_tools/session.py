"""The graph session of ``servo-sil topic``, ``node``, ``service`` and ``param``: a private rclpy
context and hidden node, discovery waits and graph queries."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, NamedTuple, TypeVar

from servo_sil.errors import SilError
from servo_sil.ros.qos import NOTHING_ASKED, Asked, Offer, keep_last, match_offers

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

#: Upper bound on the wait for discovery; the wait ends early once the graph is stable. Fast DDS
#: sometimes discovers a participant only at its next periodic announcement, about 3 s later.
DEFAULT_SPIN_TIME = 4.0
#: The graph counts as stable when nothing changed for this long.
SETTLE_TIME = 1.0
NODE_NAME_PREFIX = "_servo_sil_topic"
#: Node name the rmw graph gives an endpoint whose node is not discovered yet.
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
T = TypeVar("T")


class TopicNotFoundError(SilError):
    """The topic is not on the graph (or not yet discovered)."""


class NodeInterfaces(NamedTuple):
    """What ``ros2 node info`` shows of a node: ``(name, types)`` lists, sorted as rcl gives."""

    subscribers: list[tuple[str, list[str]]]
    publishers: list[tuple[str, list[str]]]
    service_servers: list[tuple[str, list[str]]]
    service_clients: list[tuple[str, list[str]]]
    action_servers: list[tuple[str, list[str]]]
    action_clients: list[tuple[str, list[str]]]


def hidden_node(full_name: str) -> bool:
    """Whether a node is hidden (its base name starts with ``_``, as rclpy's rule)."""
    return full_name.rpartition("/")[2].startswith("_")


def absolute_node_name(name: str) -> str:
    """``servo_simulator`` -> ``/servo_simulator`` (a name with a namespace stays as it is)."""
    return name if name.startswith("/") else "/" + name


def compatible_qos(
    publisher_profiles: Iterable[QoSProfile], depth: int, asked: Asked = NOTHING_ASKED
) -> tuple[QoSProfile, list[str]]:
    """A subscription QoS that matches every publisher, and warnings for mixed offers.

    Like ``ros2 topic echo`` (the rule of :mod:`servo_sil.ros.qos`, with what is ``asked``; best
    effort and volatile when nobody publishes).
    """
    offers = [Offer.of_profile(p) for p in publisher_profiles]
    match = match_offers(offers, Offer(reliable=False, latched=False), asked)
    return keep_last(match, max(depth, 1)), list(match.warnings)


def default_domain_id() -> int:
    """ROS_DOMAIN_ID of the environment (0 when unset, as in ROS 2)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        return int(text)
    except ValueError:
        raise SilError(f"ROS_DOMAIN_ID={text!r} is not a number") from None


def graph_listing(domain_id: int | None, spin_time: float, query: Callable[[GraphSession], T]) -> T:
    """What ``query`` reads of the graph after the discovery wait of a listing."""
    with GraphSession(domain_id) as session:
        session.wait_for_graph(spin_time)
        return query(session)


class GraphSession:
    """A private rclpy context and hidden node for one inspection command.

    Its own :class:`rclpy.Context` (no signal handlers, so Ctrl-C is a plain
    ``KeyboardInterrupt``) lets a process run many commands one after the other, as tests do.
    Use as a context manager: the node, executor and context are shut down on exit.
    """

    def __init__(self, domain_id: int | None = None) -> None:
        from servo_sil.ros.node_support import ensure_localhost_discovery

        ensure_localhost_discovery()
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.domain_id = default_domain_id() if domain_id is None else domain_id
        self.context = Context()
        # No log files for a look at the graph (rclpy would write ~/.ros/log otherwise).
        rclpy.init(
            args=["--ros-args", "--disable-external-lib-logs"],
            context=self.context,
            domain_id=self.domain_id,
        )
        try:
            self.node: Node = rclpy.create_node(
                f"{NODE_NAME_PREFIX}_{os.getpid()}_{id(self) & 0xFFFF:04x}",
                context=self.context,
                enable_rosout=False,
                start_parameter_services=False,
            )
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.context.try_shutdown()
            raise

    def __enter__(self) -> GraphSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.context.ok():
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self.context.try_shutdown()

    # Graph queries ---------------------------------------------------------------------------

    def topics(self, include_hidden: bool = False) -> list[tuple[str, list[str]]]:
        """``(name, types)`` of every topic seen, sorted by name."""
        from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

        found = self.node.get_topic_names_and_types()
        if not include_hidden:
            found = [(n, t) for n, t in found if not topic_or_service_is_hidden(n)]
        return sorted((n, list(t)) for n, t in found)

    def other_nodes(self) -> list[str]:
        """Fully qualified names of the nodes seen, this one excluded."""
        own = self.node.get_fully_qualified_name()
        names = []
        for name, namespace in self.node.get_node_names_and_namespaces():
            full = namespace.rstrip("/") + "/" + name
            if full != own:
                names.append(full)
        return sorted(names)

    def node_names(self, include_hidden: bool = False) -> list[str]:
        """Fully qualified names of the nodes seen (this one excluded), sorted, duplicates kept.

        Hidden nodes (a name starting with ``_``) only with ``include_hidden``, as ``ros2 node
        list -a``.
        """
        names = [n for n in self.other_nodes() if include_hidden or not hidden_node(n)]
        return sorted(names)

    def node_interfaces(self, full_name: str, include_hidden: bool = False) -> NodeInterfaces:
        """Topics, services and actions of one node (``ros2 node info``), hidden ones filtered.

        Raises
        ------
        SilError
            The node is not on the graph.
        """
        from rclpy.action import (
            get_action_client_names_and_types_by_node,
            get_action_server_names_and_types_by_node,
        )
        from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

        if full_name not in self.other_nodes():
            raise SilError(self.node_not_found_message(full_name))
        namespace, _, name = full_name.rpartition("/")
        namespace = namespace or "/"
        node = self.node
        queries = (
            node.get_subscriber_names_and_types_by_node,
            node.get_publisher_names_and_types_by_node,
            node.get_service_names_and_types_by_node,
            node.get_client_names_and_types_by_node,
            lambda n, ns: get_action_server_names_and_types_by_node(node, n, ns),
            lambda n, ns: get_action_client_names_and_types_by_node(node, n, ns),
        )
        sections = []
        for query in queries:
            found = query(name, namespace)
            sections.append(
                [(n, list(types)) for n, types in found
                 if include_hidden or not topic_or_service_is_hidden(n)]
            )  # fmt: skip
        return NodeInterfaces(*sections)

    def node_not_found_message(self, full_name: str) -> str:
        """``Unable to find node '/x' on domain N; nodes seen: ...`` (or what to check)."""
        seen = self.node_names(include_hidden=True)
        hint = (
            f"nodes seen: {', '.join(seen)}"
            if seen
            else "no other node seen. Is the graph running (servo-sil run), on this domain"
            " (ROS_DOMAIN_ID or --domain-id) and on this host?"
        )
        return f"Unable to find node '{full_name}' on domain {self.domain_id}; {hint}"

    def services(self, include_hidden: bool = False) -> list[tuple[str, list[str]]]:
        """``(name, types)`` of every service seen, sorted by name (``ros2 service list``)."""
        from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

        found = self.node.get_service_names_and_types()
        return sorted(
            (n, list(t)) for n, t in found if include_hidden or not topic_or_service_is_hidden(n)
        )

    def expand(self, topic: str) -> str:
        """Absolute topic name (``joint_states`` -> ``/joint_states``), validated."""
        from rclpy.exceptions import InvalidTopicNameException
        from rclpy.expand_topic_name import expand_topic_name
        from rclpy.validate_full_topic_name import validate_full_topic_name

        try:
            full = expand_topic_name(topic, self.node.get_name(), self.node.get_namespace())
            validate_full_topic_name(full)
        except (ValueError, InvalidTopicNameException) as error:
            raise SilError(f"invalid topic name '{topic}': {error}") from None
        return full

    def _snapshot(self, topic: str | None) -> tuple:
        nodes = tuple(self.other_nodes())
        if topic is None:
            return tuple((n, tuple(t)) for n, t in self.topics(include_hidden=True)), nodes
        types = tuple(t for n, t in self.topics(include_hidden=True) if n == topic)
        endpoints = tuple(
            (info.endpoint_type.name, info.node_namespace, info.node_name)
            for info in (
                *self.node.get_publishers_info_by_topic(topic),
                *self.node.get_subscriptions_info_by_topic(topic),
            )
        )
        return types, nodes, tuple(sorted(endpoints))

    def wait_for_graph(
        self, spin_time: float, topic: str | None = None, complete: bool = False
    ) -> bool:
        """Wait for discovery: until the graph (or ``topic``) is seen and stable, or ``spin_time``.

        Stable means unchanged for :data:`SETTLE_TIME` with another node seen (or ``topic`` seen
        with the node of every endpoint known). Returns False when ``spin_time`` ran out first.
        A participant that Fast DDS discovers late (it can take about 3 s on a loaded host) may be
        missed by a short ``spin_time``.
        """
        start = time.monotonic()
        deadline = start + max(spin_time, 0.0)
        previous = None
        stable_since = start
        while True:
            snapshot = self._snapshot(topic)
            now = time.monotonic()
            if snapshot != previous:
                previous, stable_since = snapshot, now
            if topic is None or complete:
                # A listing (of topics, or of a topic's endpoints) waits the whole spin time:
                # on a busy graph the endpoints of a participant can trickle in for seconds,
                # and a listing should show them all.
                ready = False
            else:
                # A topic is ready once a publisher of it is seen with every endpoint's node;
                # a topic nobody publishes waits the whole spin time.
                ready = (
                    bool(snapshot[0])
                    and any(e[0] == "PUBLISHER" for e in snapshot[2])
                    and all(e[2] != UNKNOWN_NODE for e in snapshot[2])
                )
            if ready and now - stable_since >= SETTLE_TIME:
                return True
            if now >= deadline:
                return bool(snapshot[1]) if topic is None else bool(complete and snapshot[0])
            time.sleep(min(0.05, max(deadline - now, 0.0)))

    def topic_types(self, topic: str) -> list[str]:
        """Types of ``topic``, or a :class:`TopicNotFoundError` saying what was seen instead."""
        for name, types in self.topics(include_hidden=True):
            if name == topic:
                return types
        raise TopicNotFoundError(self.not_found_message(topic))

    def not_found_message(self, topic: str) -> str:
        """``topic X not found on domain N; is the graph running? topics seen: ...``."""
        seen = [n for n, _ in self.topics()]
        nodes = self.other_nodes()
        if seen and nodes:
            hint = f"topics seen: {', '.join(seen)}"
        else:
            hint = (
                "no other node seen. Is the graph running (servo-sil run), on this domain"
                " (ROS_DOMAIN_ID or --domain-id) and on this host?"
            )
        return f"topic {topic} not found on domain {self.domain_id}; {hint}"

    def publisher_profiles(self, topic: str) -> list[QoSProfile]:
        """QoS offered by each publisher of ``topic``."""
        return [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]

    def spin_once(self, timeout: float) -> None:
        """Run at most one callback, waiting up to ``timeout`` seconds."""
        self.executor.spin_once(timeout_sec=timeout)
