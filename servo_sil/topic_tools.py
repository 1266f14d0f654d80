"""Live-graph inspection behind ``servo-sil topic``: a graph session, message formatting, rates.

The output follows ``ros2 topic`` (ros2cli, Jazzy) so that users and scripts see the same text:
messages as YAML with ``---`` separators (or one CSV line each), rates as
``average rate: X`` / ``min: Ys max: Ys std dev: Zs window: N``. The ``ros2`` command line and
``rosidl_runtime_py`` are not installable here, so the formatting is done by this module.
rclpy is imported only by :class:`GraphSession` and the QoS helpers.
"""

from __future__ import annotations

import array
import importlib
import math
import os
import sys
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import yaml

from servo_sil.errors import SilError

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

#: ros2cli truncates arrays, bytes and strings after this many elements unless told otherwise.
DEFAULT_TRUNCATE_LENGTH = 128
#: ros2 topic hz's default window, in messages.
DEFAULT_HZ_WINDOW = 10000
#: Upper bound on the wait for discovery; the wait ends early once the graph is stable. Fast DDS
#: sometimes discovers a participant only at its next periodic announcement, about 3 s later.
DEFAULT_SPIN_TIME = 4.0
#: The graph counts as stable when nothing changed for this long.
SETTLE_TIME = 1.0
NODE_NAME_PREFIX = "_servo_sil_topic"
#: Node name the rmw graph gives an endpoint whose node is not discovered yet.
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


class TopicNotFoundError(SilError):
    """The topic is not on the graph (or not yet discovered)."""


# ---------------------------------------------------------------------------------------------
# Message types and fields


def message_class(type_name: str) -> type:
    """The Python class of a message type string such as ``sensor_msgs/msg/JointState``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise SilError(
            f"'{type_name}' is not a message type (expected e.g. sensor_msgs/msg/JointState)"
        )
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ModuleNotFoundError:
        wheel = "ros-jazzy-" + package.replace("_", "-")
        raise SilError(
            f"message type {type_name} is not installed here; install its Python package"
            f" (pip install {wheel})"
        ) from None
    try:
        cls = getattr(module, name)
    except AttributeError:
        raise SilError(f"package {package} has no message {name} ({type_name})") from None
    if not hasattr(cls, "get_fields_and_field_types"):
        raise SilError(f"{type_name} is not a ROS message type")
    return cls


def type_name_of(cls: type) -> str:
    """``pkg/msg/Name`` of a message class."""
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


@dataclass(frozen=True)
class FieldStep:
    """One step of a ``--field`` path: a field name and an optional index into it."""

    name: str
    index: int | None = None

    def __str__(self) -> str:
        return self.name if self.index is None else f"{self.name}[{self.index}]"


def parse_field_path(text: str) -> list[FieldStep]:
    """``points[0].positions`` -> steps; ``a.b`` selects sub-fields, ``[i]`` an element."""
    steps: list[FieldStep] = []
    for part in filter(None, text.split(".")):
        name, bracket, rest = part.partition("[")
        index = None
        if bracket:
            if not rest.endswith("]") or not rest[:-1].lstrip("-").isdigit():
                raise SilError(f"invalid --field '{text}': '{part}' should be name or name[index]")
            index = int(rest[:-1])
        if not name.isidentifier():
            raise SilError(f"invalid --field '{text}': '{name}' is not a field name")
        steps.append(FieldStep(name, index))
    if not steps:
        raise SilError(f"invalid --field '{text}'")
    return steps


def check_field_path(cls: type, steps: Sequence[FieldStep]) -> None:
    """Raise a :class:`SilError` naming the valid fields when ``steps`` do not exist in ``cls``."""
    from rosidl_parser.definition import AbstractNestedType, NamespacedType

    current: type | None = cls
    done: list[str] = []
    for step in steps:
        if current is None:
            raise SilError(f"--field {'.'.join(done)} is not a message; it has no field {step}")
        fields = list(current.get_fields_and_field_types())
        if step.name not in fields:
            raise SilError(
                f"--field: {type_name_of(current)} has no field '{step.name}';"
                f" its fields: {', '.join(fields)}"
            )
        slot_type = current.SLOT_TYPES[fields.index(step.name)]
        if step.index is not None:
            if not isinstance(slot_type, AbstractNestedType):
                raise SilError(
                    f"--field: {step.name} is not an array, it cannot take [{step.index}]"
                )
            slot_type = slot_type.value_type
        if isinstance(slot_type, NamespacedType):
            current = message_class("/".join(slot_type.namespaced_name()))
        else:
            current = None
        done.append(str(step))


def select_field(msg: Any, steps: Sequence[FieldStep]) -> Any:
    """The value at ``steps`` inside ``msg`` (checked against the type beforehand)."""
    value = msg
    for step in steps:
        value = getattr(value, step.name)
        if step.index is not None:
            try:
                value = value[step.index]
            except IndexError:
                raise SilError(
                    f"--field {step}: index out of range, this message has {len(value)} elements"
                ) from None
    return value


# ---------------------------------------------------------------------------------------------
# Message formatting (the output of rosidl_runtime_py.message_to_yaml / message_to_csv)


def _type_label(value_type: Any) -> str:
    from rosidl_parser.definition import (
        AbstractString,
        AbstractWString,
        BasicType,
        NamedType,
        NamespacedType,
    )

    if isinstance(value_type, BasicType):
        return value_type.typename
    if isinstance(value_type, AbstractString):
        return "string"
    if isinstance(value_type, AbstractWString):
        return "wstring"
    if isinstance(value_type, NamedType):
        return value_type.name
    if isinstance(value_type, NamespacedType):
        return "/".join(value_type.namespaced_name())
    return "unknown"


def _array_summary(value: Any, slot_type: Any) -> str:
    """``<sequence type: double, length: 3>`` as ros2's ``--no-arr`` prints it."""
    from rosidl_parser.definition import Array, BoundedSequence, UnboundedSequence

    label = _type_label(slot_type.value_type)
    if isinstance(slot_type, Array):
        return f"<array type: {label}[{slot_type.size}]>"
    if isinstance(slot_type, BoundedSequence):
        return f"<sequence type: {label}[{slot_type.maximum_size}], length: {len(value)}>"
    if isinstance(slot_type, UnboundedSequence):
        return f"<sequence type: {label}, length: {len(value)}>"
    return "unknown"


def _is_sequence(value: Any) -> bool:
    import numpy

    return isinstance(value, (list, tuple, array.array, numpy.ndarray))


def _is_message(value: Any) -> bool:
    return hasattr(value, "get_fields_and_field_types") and hasattr(value, "SLOT_TYPES")


@dataclass(frozen=True)
class FormatOptions:
    """What to leave out or shorten when printing a message."""

    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH
    no_arr: bool = False
    no_str: bool = False


def to_plain(value: Any, options: FormatOptions = FormatOptions(), slot_type: Any = None) -> Any:
    """A message or field value as plain dicts, lists and scalars, fields in ``.msg`` order."""
    import numpy

    limit = options.truncate_length
    if _is_message(value):
        fields = value.get_fields_and_field_types()
        return {
            name: to_plain(getattr(value, name), options, slot)
            for name, slot in zip(fields, value.SLOT_TYPES, strict=True)
        }
    if isinstance(value, bytes):
        text = "".join(chr(c) for c in value[: limit if limit is not None else len(value)])
        return text + "..." if limit is not None and len(value) > limit else text
    if isinstance(value, str):
        if options.no_str:
            return f"<string length: <{len(value)}>>"
        return value[:limit] + "..." if limit is not None and len(value) > limit else value
    if _is_sequence(value):
        if options.no_arr and slot_type is not None:
            return _array_summary(value, slot_type)
        kind = tuple if isinstance(value, tuple) else list
        items = [to_plain(v, options) for v in value[: limit if limit is not None else len(value)]]
        if limit is not None and len(value) > limit:
            items.append("...")
        return kind(items)
    if isinstance(value, numpy.generic):
        return value.item()
    return value


def message_to_yaml(msg: Any, options: FormatOptions = FormatOptions(), flow: bool = False) -> str:
    """A message as ``ros2 topic echo`` prints it (block-style YAML, fields in order)."""
    return yaml.dump(
        to_plain(msg, options),
        sort_keys=False,
        allow_unicode=True,
        width=sys.maxsize,
        default_flow_style=flow,
    )


def message_to_csv(msg: Any, options: FormatOptions = FormatOptions()) -> str:
    """Every leaf field of a message, depth first, comma separated (``ros2 topic echo --csv``)."""
    limit = options.truncate_length

    def cell(value: Any, slot_type: Any = None) -> str:
        if _is_message(value):
            return message_to_csv(value, options)
        if _is_sequence(value):
            if options.no_arr and slot_type is not None:
                return _array_summary(value, slot_type)
            cells = []
            for i, item in enumerate(value):
                if limit is not None and i >= limit:
                    cells.append("...")
                    break
                cells.append(cell(item))
            return ",".join(cells)
        if isinstance(value, str) and options.no_str:
            return f"<string length: <{len(value)}>>"
        if isinstance(value, (str, bytes)) and limit is not None and len(value) > limit:
            value = value[:limit] + (b"..." if isinstance(value, bytes) else "...")
        return str(value)

    fields = msg.get_fields_and_field_types()
    return ",".join(cell(getattr(msg, n), s) for n, s in zip(fields, msg.SLOT_TYPES, strict=True))


def value_to_text(
    value: Any, options: FormatOptions = FormatOptions(), csv: bool = False, flow: bool = False
) -> str:
    """One echoed item (a message or a selected field) as text, without the ``---`` separator."""
    if _is_message(value):
        return message_to_csv(value, options) if csv else message_to_yaml(value, options, flow)
    plain = to_plain(value, options)
    if csv:
        return ",".join(map(str, plain)) if isinstance(plain, (list, tuple)) else str(plain)
    if isinstance(plain, (list, tuple, dict)):
        return yaml.dump(plain, sort_keys=False, allow_unicode=True, width=sys.maxsize)
    return f"{plain}\n"


# ---------------------------------------------------------------------------------------------
# Rates


@dataclass(frozen=True)
class RateStats:
    """Rate and period statistics over ``window`` intervals (periods in seconds)."""

    rate: float
    min_period: float
    max_period: float
    std_dev: float
    window: int

    def format(self) -> str:
        """The two lines ``ros2 topic hz`` prints."""
        return (
            f"average rate: {self.rate:.3f}\n"
            f"\tmin: {self.min_period:.3f}s max: {self.max_period:.3f}s"
            f" std dev: {self.std_dev:.5f}s window: {self.window}"
        )


class RateMeter:
    """Intervals between message times: a sliding window (like ros2 hz) and the whole run.

    Times are in nanoseconds; a time earlier than the previous one (a replayed bag that loops, a
    simulation restarted) resets the window, as ``ros2 topic hz`` does on a time reset.
    """

    def __init__(self, window: int = DEFAULT_HZ_WINDOW) -> None:
        if window < 1:
            raise SilError("--window must be at least 1 message")
        self._intervals: deque[int] = deque(maxlen=window)
        self._last: int | None = None
        self.messages = 0
        self.resets = 0
        self._count = 0
        self._sum = 0.0
        self._sum_sq = 0.0
        self._min = math.inf
        self._max = 0.0

    def add(self, t_ns: int) -> None:
        """Record a message at time ``t_ns``."""
        self.messages += 1
        if self._last is not None and t_ns < self._last:
            self._intervals.clear()
            self.resets += 1
        elif self._last is not None:
            dt = t_ns - self._last
            self._intervals.append(dt)
            self._count += 1
            self._sum += dt
            self._sum_sq += float(dt) * dt
            self._min = min(self._min, dt)
            self._max = max(self._max, dt)
        self._last = t_ns

    def window_stats(self) -> RateStats | None:
        """Statistics of the window (None before the second message)."""
        n = len(self._intervals)
        if n == 0:
            return None
        mean = sum(self._intervals) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in self._intervals) / n)
        return RateStats(
            1e9 / mean if mean > 0 else 0.0,
            min(self._intervals) * 1e-9,
            max(self._intervals) * 1e-9,
            std * 1e-9,
            n,
        )

    def total_stats(self) -> RateStats | None:
        """Statistics of every interval since the start (None before the second message)."""
        n = self._count
        if n == 0:
            return None
        mean = self._sum / n
        variance = max(self._sum_sq / n - mean * mean, 0.0)
        return RateStats(
            1e9 / mean if mean > 0 else 0.0,
            self._min * 1e-9,
            self._max * 1e-9,
            math.sqrt(variance) * 1e-9,
            n,
        )


def header_stamp_ns(msg: Any) -> int:
    """``header.stamp`` of a message in nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def has_header_stamp(cls: type) -> bool:
    """True when messages of ``cls`` carry ``header.stamp`` (std_msgs/Header)."""
    fields = cls.get_fields_and_field_types()
    return fields.get("header") == "std_msgs/Header"


# ---------------------------------------------------------------------------------------------
# QoS


def compatible_qos(
    publisher_profiles: Iterable[QoSProfile],
    depth: int,
    reliability: str | None = None,
    durability: str | None = None,
    allow_transient_local: bool = True,
) -> tuple[QoSProfile, list[str]]:
    """A subscription QoS that matches every publisher, and warnings for mixed offers.

    Like ``ros2 topic echo``: reliable only when every publisher is reliable, transient-local only
    when every publisher is (so a latched message published before we joined still arrives).
    ``reliability``/``durability`` (``reliable``, ``best_effort``, ``volatile``,
    ``transient_local``) override the choice.
    """
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    profiles = list(publisher_profiles)
    warnings: list[str] = []
    reliable = [p.reliability == ReliabilityPolicy.RELIABLE for p in profiles]
    latched = [p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles]
    if reliability is None:
        use_reliable = bool(profiles) and all(reliable)
        if any(reliable) and not all(reliable):
            warnings.append(
                "some, but not all, publishers offer RELIABLE; subscribing BEST_EFFORT so that"
                " every publisher connects"
            )
    else:
        use_reliable = reliability == "reliable"
    if durability is None:
        use_latched = allow_transient_local and bool(profiles) and all(latched)
        if allow_transient_local and any(latched) and not all(latched):
            warnings.append(
                "some, but not all, publishers offer TRANSIENT_LOCAL; subscribing VOLATILE so"
                " that every publisher connects"
            )
    else:
        use_latched = durability == "transient_local"
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, 1),
        reliability=ReliabilityPolicy.RELIABLE if use_reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if use_latched else DurabilityPolicy.VOLATILE,
    )
    return profile, warnings


# ---------------------------------------------------------------------------------------------
# Graph session


def default_domain_id() -> int:
    """ROS_DOMAIN_ID of the environment (0 when unset, as in ROS 2)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        return int(text)
    except ValueError:
        raise SilError(f"ROS_DOMAIN_ID={text!r} is not a number") from None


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
