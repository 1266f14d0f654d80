"""What every node of the graph shares: parameters declared from the core's specs, main()."""

from __future__ import annotations

import contextlib
import errno
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from servo_sil.errors import SilError
from servo_sil.events import NodeFailed, NodeStopped, emit
from servo_sil.graph.processes import watch_lifeline
from servo_sil.interfaces import (
    COUNTS_DIR_ENV,
    REALTIME_PRIORITY_ENV,
    RECORDER_DRAIN_LIMIT,
    RECORDER_NODE,
    REFERENCE_NODE,
    SIMULATOR_NODE,
)
from servo_sil.ros.budget import BUDGET_ENV
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.graph_settings import cross_problem, graph_defaults, graph_specs
from servo_sil.ros.hot_loop import CollectorPauses, HotLoop
from servo_sil.ros.ledger import process_ledger
from servo_sil.ros.stopping import first_stop_signal, install_stop_signals, stop_repeated
from servo_sim.parameters import (
    ParameterError,
    ParameterSpec,
    SimulationSettings,
    build,
    field_defaults,
    load_parameters,
    specs_of,
)

T = TypeVar("T")


class NodeStartupError(SilError):
    """A node cannot start (bad parameter, missing file); the message says which and why.

    ``node`` names the node when the raiser knows it and the process may run several."""

    def __init__(self, message: str, node: str | None = None) -> None:
        super().__init__(message)
        self.node = node


def os_error_name(error: BaseException) -> str | None:
    """The ``errno`` name (``ENOSPC``) of the OS error that caused ``error``, if one did."""
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        code = current.errno if isinstance(current, OSError) else None
        if code is not None and code in errno.errorcode:
            return errno.errorcode[code]
        current = current.__cause__ or current.__context__
    return None


def report_failure(
    error: Exception,
    building: Callable[[], object] | None,
    nodes: Sequence[Node],
    process_name: str | None,
) -> None:
    """Emit the :class:`~servo_sil.events.NodeFailed` record of an error that ends the process:
    the node the error names, else the one being built (``building``, a factory: its
    ``node_name``), else the process's only node ("" if unknown: the launcher knows the process)."""
    node = getattr(error, "node", None)
    if node is None and building is not None:
        node = getattr(building, "node_name", None)
    if node is None and building is None and len(nodes) == 1:
        node = nodes[0].get_name()
    emit(
        NodeFailed(
            node or "",
            process=process_name or "",
            starting=building is not None or isinstance(error, NodeStartupError),
            error=str(error),
            errno=os_error_name(error),
        )
    )


def ensure_localhost_discovery() -> None:
    """Keep DDS on loopback (every socket) unless the environment chose a wider discovery."""
    from servo_sil.network.dds import ensure_loopback

    ensure_loopback()


def descriptor_for(spec: ParameterSpec) -> ParameterDescriptor:
    """A ``ParameterDescriptor`` with description, unit, range and read-only flag of ``spec``.

    A read-only parameter says why in ``additional_constraints`` and in its description; a
    writable one says that it takes effect from the next sample.
    """
    description = f"{spec.description} [{spec.unit}]"
    if spec.read_only:
        when = f"read-only: {spec.read_only_reason}"
        description += f" ({when})"
    else:
        when = "settable while running: takes effect from the next sample"
    descriptor = ParameterDescriptor(
        description=description, read_only=spec.read_only, additional_constraints=when
    )
    if spec.integer:
        if math.isfinite(spec.minimum) and math.isfinite(spec.maximum):
            descriptor.integer_range = [
                IntegerRange(from_value=int(spec.minimum), to_value=int(spec.maximum), step=1)
            ]
    elif math.isfinite(spec.minimum) and math.isfinite(spec.maximum):
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=spec.minimum, to_value=spec.maximum, step=0.0)
        ]
    return descriptor


class ParameterGuard:
    """On-set callback: refuses values that break a spec (or a cross-parameter rule) of the core.

    Registered before the parameters are declared, so a bad ``--params-file`` value makes the
    declaration fail and the node never starts with it.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._specs: dict[str, ParameterSpec] = {}
        self._checks: list[Callable[[dict[str, Any]], str | None]] = []
        #: Why the last change was refused (shown when a declaration fails at start-up).
        self.last_refusal: str | None = None
        node.add_on_set_parameters_callback(self._on_set)

    def add_specs(self, specs: Sequence[ParameterSpec]) -> None:
        """Guard these parameters with their specs."""
        self._specs.update({s.name: s for s in specs})

    def add_check(self, check: Callable[[dict[str, Any]], str | None]) -> None:
        """Guard with ``check(values) -> reason | None`` over the values after the change."""
        self._checks.append(check)

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        problems = [
            problem
            for p in parameters
            if p.name in self._specs and (problem := self._specs[p.name].problem(p.value))
        ]
        if not problems and self._checks:
            values = {
                name: self._node.get_parameter(name).value
                for name in self._specs
                if self._node.has_parameter(name)
            }
            values.update({p.name: p.value for p in parameters})
            problems = [r for check in self._checks if (r := check(values)) is not None]
        if problems:
            self.last_refusal = "; ".join(problems)
            return SetParametersResult(successful=False, reason=self.last_refusal)
        return SetParametersResult(successful=True)


def declare_parameter_set(
    node: Node,
    guard: ParameterGuard,
    parameter_class: type[T],
    defaults: Mapping[str, Any],
    source: str,
) -> T:
    """Declare every field of a core parameter dataclass as a ROS parameter and build it.

    ``defaults`` come from the ``config/`` files (so ``ros2 run`` without a parameter file works);
    ``--params-file`` and ``-p`` overrides win. A refused value raises :class:`NodeStartupError`.
    """
    specs = specs_of(parameter_class)
    guard.add_specs(specs)
    label = f"{node.get_name()} ({source})"
    defaults = {**field_defaults(parameter_class), **defaults}  # a field config/ need not list

    def consistent(after: dict[str, Any]) -> str | None:
        """The whole set after a runtime change, validated as at start-up (cross rules too)."""
        if any(spec.name not in after for spec in specs):
            return None  # still declaring: the set is validated as a whole below
        try:
            build(parameter_class, {spec.name: after[spec.name] for spec in specs}, label)
        except ParameterError as error:
            return str(error)
        return None

    guard.add_check(consistent)
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            default = float(defaults[spec.name])
        except KeyError:
            raise NodeStartupError(f"{source}: no value for parameter {spec.name}") from None
        try:
            values[spec.name] = node.declare_parameter(
                spec.name, default, descriptor_for(spec)
            ).value
        except Exception as error:  # rclpy raises several unrelated exception types here
            reason = guard.last_refusal or str(error)
            raise NodeStartupError(
                f"{node.get_name()}: {reason}. Fix it in the parameter file or override"
                f" (defaults: {source})."
            ) from None
    try:
        return build(parameter_class, values, label)
    except ParameterError as error:
        raise NodeStartupError(str(error)) from None


def graph_intruders(node: Node, expected: Mapping[str, Sequence[int]]) -> str | None:
    """Why another graph seems live on this domain and namespace (more publishers than the run
    has on one of its topics, or one of its nodes twice under ``node``'s namespace), or None.
    Run just before t = 0; graphs under other namespaces do not count."""
    extra = [
        f"{topic} has {seen} publishers (this run has {wanted[0]})"
        for topic, wanted in expected.items()
        if (seen := node.count_publishers(topic)) > wanted[0]
    ]
    namespace = node.get_namespace()
    names = [name for name, ns in node.get_node_names_and_namespaces() if ns == namespace]
    ours = {SIMULATOR_NODE, REFERENCE_NODE, RECORDER_NODE}
    twice = sorted(
        {n for n in names if names.count(n) > 1 and (n in ours or n.endswith("_controller"))}
    )
    prefix = namespace.rstrip("/") + "/"
    extra += [f"node {prefix}{name} runs {names.count(name)} times" for name in twice]
    if not extra:
        return None
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    where = f"ROS_DOMAIN_ID={domain}" + (f", namespace {namespace}" if namespace != "/" else "")
    return (
        f"another graph is live on {where}: {'; '.join(extra)}. Two graphs on one domain and"
        " namespace mix their messages: stop the other one, or run on another domain or"
        " under another --namespace"
    )


def apply_realtime_priority() -> str | None:
    """With ``$SERVO_SIL_REALTIME_PRIORITY`` = N > 0: SCHED_FIFO priority N for every thread of
    this process (threads started later inherit it), as a real-time control loop runs on Linux.
    Returns what happened, for the log (None: not asked)."""
    text = os.environ.get(REALTIME_PRIORITY_ENV, "").strip()
    try:
        priority = int(text) if text else 0
    except ValueError:
        return f"{REALTIME_PRIORITY_ENV}={text!r} is not an integer: normal priority"
    if priority <= 0:
        return None
    threads = sorted(int(tid) for tid in os.listdir("/proc/self/task"))
    try:
        for tid in threads:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as error:  # no permission (CAP_SYS_NICE), not Linux
        return f"SCHED_FIFO priority {priority} not granted ({error}): normal priority"
    return f"SCHED_FIFO priority {priority} for {len(threads)} threads"


def scheduling_policy() -> str:
    """The calling thread's scheduling policy, e.g. ``SCHED_FIFO 20`` or ``normal``."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    except (OSError, AttributeError):
        pass
    return "normal"


def make_executor() -> SingleThreadedExecutor:
    """The executor of a graph process: entered only now and then by its HotLoop (what is left
    for it: QoS event callbacks, timers), so the plain single-threaded one."""
    return SingleThreadedExecutor()


def declare_spec(node: Node, guard: ParameterGuard, spec: ParameterSpec, default: Any) -> Any:
    """Declare one parameter from a spec (for nodes that need single settings): a double, or an
    ``int`` for an integer spec. A refused value raises :class:`NodeStartupError`."""
    guard.add_specs((spec,))
    try:
        value = node.declare_parameter(spec.name, spec.kind(default), descriptor_for(spec)).value
    except Exception as error:  # rclpy raises several unrelated exception types here
        raise NodeStartupError(f"{node.get_name()}: {guard.last_refusal or error}") from None
    if (problem := spec.problem(value)) is not None:
        raise NodeStartupError(f"{node.get_name()}: {problem}")
    return spec.kind(value)


def declare_simulation_setting(node: Node, guard: ParameterGuard, name: str) -> float:
    """Declare one setting of ``config/simulation.yaml`` (``SimulationSettings``) on its own."""
    specs = {s.name: s for s in specs_of(SimulationSettings)}
    return float(declare_spec(node, guard, specs[name], load_parameters("simulation")[name]))


def declare_control_period(node: Node, guard: ParameterGuard) -> float:
    """Declare ``control_period`` (read-only, s) as every node of the graph but the simulator
    does (the simulator declares it with the whole :class:`SimulationSettings`)."""
    return declare_simulation_setting(node, guard, "control_period")


def declare_graph_settings(node: Node, guard: ParameterGuard, *names: str) -> dict[str, Any]:
    """Declare the graph settings ``names`` (``config/graph.yaml``) from their specs
    (``servo_sil/ros/graph_settings.py``) and return their values, by name.

    Defaults come from ``config/graph.yaml``, checked against the table; ``--params-file`` and
    ``-p`` win. A value that breaks its spec or a cross rule (``chunk`` <= ``lookahead``) is
    refused at declaration (:class:`NodeStartupError`) and, for a writable setting, at runtime.
    """
    try:
        defaults = graph_defaults()
    except ParameterError as error:
        raise NodeStartupError(str(error)) from None
    specs = graph_specs()
    declared = set(names)
    guard.add_check(lambda values: cross_problem({n: values[n] for n in declared & set(values)}))
    values = {name: declare_spec(node, guard, specs[name], defaults[name]) for name in names}
    if (problem := cross_problem(values)) is not None:
        raise NodeStartupError(f"{node.get_name()}: {problem}")
    return values


class CountedPublisher:
    """A publisher that counts what it publishes (:mod:`servo_sil.ros.ledger`), so a run can
    prove its bag lost nothing, and marks the readers of its topic in this process
    (:meth:`servo_sil.ros.hot_loop.HotLoop.mark`), so the loop takes what it published."""

    def __init__(self, node: Node, msg_type: type, topic: str, qos: Any) -> None:
        self._publisher = node.create_publisher(msg_type, topic, qos)
        self._msg_type = msg_type
        self._publish_raw = self._publisher.handle.publish_raw
        self._publish_msg = self._publisher.handle.publish
        self.topic: str = self._publisher.topic_name
        self.count = 0
        ledger = process_ledger(os.environ.get(COUNTS_DIR_ENV), node.get_name())
        self._counters = ledger.counters
        self._attempted = 2 * ledger.slot(self.topic)
        self._done = self._attempted + 1
        #: ``(hot input, queue)`` of the process's inputs on the topic (set by the HotLoop): a
        #: message published goes to each, whose loop takes it from its queue.
        self.route: list[tuple[Any, list[Any]]] = []
        _PUBLISHERS.append(self)

    def publish(self, msg: Any) -> None:
        """Publish and count one message: CDR ``bytes`` as they are, or a message object.

        Calls the rcl publisher directly, so that a Ctrl-C raised as soon as the call returns
        (the interpreter handles signals between instructions) still counts the message that
        went out; one raised before the call is raised before anything was sent.
        """
        counters = self._counters
        counters[self._attempted] += 1
        try:
            if type(msg) is bytes:
                self._publish_raw(msg)
            elif isinstance(msg, self._msg_type):
                self._publish_msg(msg)
            else:
                raise TypeError(f"expected {self._msg_type.__name__} or bytes, got {type(msg)}")
        except KeyboardInterrupt:
            self._sent()
            raise
        counters[self._done] += 1
        self.count += 1
        for hot, queue in self.route:  # HotLoop.mark, inlined
            queue.append(hot)

    def _sent(self) -> None:
        self._counters[self._done] += 1
        self.count += 1
        for hot, queue in self.route:
            queue.append(hot)

    def wrap_publish(self, wrap: Callable[[Callable[[Any], None]], Callable[[Any], None]]) -> None:
        """Replace the rcl publish calls by ``wrap(call)`` (a budget times them)."""
        self._publish_raw = wrap(self._publish_raw)
        self._publish_msg = wrap(self._publish_msg)

    def get_subscription_count(self) -> int:
        """Matched subscriptions of the underlying publisher."""
        return self._publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout_sec: float) -> bool:
        """Block until every reliable subscriber acknowledged every message (or the timeout)."""
        return self._publisher.wait_for_all_acked(Duration(seconds=timeout_sec))


_PUBLISHERS: list[CountedPublisher] = []


def flush_streams(nodes: Sequence[GraphNode], loop: HotLoop | None) -> None:
    """Publish what the nodes' chunked streams still hold (``flush_streams``), and let a
    recorder of the same process (composed layout) take it before it closes its bag."""
    if loop is not None:
        with contextlib.suppress(Exception):  # the context may be gone: nothing to publish then
            loop.run_deferred()
    for node in nodes:
        node.flush_streams()
    if loop is not None and len(nodes) > 1:
        with contextlib.suppress(Exception):  # the context may be gone: nothing to take then
            loop.run_deferred()
            loop.run_until(lambda: False, 0.05)


def wait_for_acknowledgements(node: Node, limit: float = RECORDER_DRAIN_LIMIT) -> None:
    """Before the process exits: wait until every reliable subscriber still matched (the
    recorder) acknowledged every message this process published, at most ``limit`` s.

    A subscriber that fell behind (a recorder on a loaded machine) would otherwise lose what it
    had not yet received: a writer's history goes with its process.
    """
    if not rclpy.ok():
        return
    deadline = time.monotonic() + limit
    said = False
    for publisher in _PUBLISHERS:
        while time.monotonic() < deadline and not stop_repeated():
            try:
                if publisher.get_subscription_count() == 0 or publisher.wait_for_all_acked(0.25):
                    break
            except (RuntimeError, InvalidHandle):
                break  # destroyed, or the context is gone
            if not said:
                said = True
                node.get_logger().info(
                    f"waiting for the subscribers of {publisher.topic} to acknowledge every"
                    f" message (at most {limit:g} s)"
                )


def run_nodes(
    factories: Sequence[Callable[[], GraphNode]],
    args: Sequence[str] | None = None,
    main: Callable[[list[GraphNode], HotLoop], None] | None = None,
    process_name: str | None = None,
) -> int:
    """``main()`` of a process of graph nodes (one, or several with ``--layout composed``).

    Builds every node in one context and one :class:`~servo_sil.ros.hot_loop.HotLoop` over
    them (their ``hot_inputs``, services, clocks and publishers), binds each node to it
    (``bind_loop``), then runs ``main(nodes, loop)`` (the simulator's stepping loop) or serves
    the nodes until shutdown, all in this thread. Exits cleanly on Ctrl-C or SIGTERM; a
    :class:`SilError` (a :class:`NodeStartupError`: a refused parameter) is printed as one line
    and the process exits with 2. Either, or any other exception, is also reported as a
    :class:`~servo_sil.events.NodeFailed` event naming the node (a factory's ``node_name``
    attribute names the node it builds), so the launcher need not read the log.
    """
    ensure_localhost_discovery()
    watch_lifeline()  # stop with the launcher, whatever kills it
    rclpy.init(
        args=list(args) if args is not None else sys.argv,
        signal_handler_options=SignalHandlerOptions.NO,
    )
    install_stop_signals()
    nodes: list[GraphNode] = []
    loop: HotLoop | None = None
    collector = CollectorPauses()
    status = 0
    building: Callable[[], GraphNode] | None = None  # the factory of the node being built
    try:
        for make in factories:
            building = make
            nodes.append(make())
        building = None
        executor = make_executor()
        loop = HotLoop(rclpy.get_default_context(), executor, nodes)
        for node in nodes:
            executor.add_node(node)
            for hot in node.hot_inputs:
                loop.add(hot)
        for publisher in _PUBLISHERS:
            loop.attach(publisher)
        for node in nodes:
            node.bind_loop(loop)
        note = apply_realtime_priority()
        if note is not None and nodes:
            nodes[0].get_logger().info(note)
        collector.start()
        if main is not None:
            main(nodes, loop)
        else:
            loop.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SilError as error:
        report_failure(error, building, nodes, process_name)
        print(f"error: {error}", file=sys.stderr)
        status = 2
    except Exception as error:
        report_failure(error, building, nodes, process_name)
        raise
    finally:
        if (signum := first_stop_signal()) is not None:
            only = nodes[0].get_name() if len(nodes) == 1 else ""
            name = signal.Signals(signum).name
            emit(NodeStopped(only, process=process_name or "", signal=name))
        if loop is not None and loop.budget is not None and loop.budget.steps and nodes:
            loop.budget.write(os.environ[BUDGET_ENV] + f".{process_name or nodes[0].get_name()}")
        collector.stop()
        if nodes and sum(collector.collections):
            nodes[0].get_logger().info(collector.describe())
        flush_streams(nodes, loop)
        for node in reversed(nodes):
            node.close()
        if nodes:
            wait_for_acknowledgements(nodes[0])
        if loop is not None:
            loop.destroy()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _spin_executor(node: Node, executor: Any) -> None:
    # spin_once in a Python loop, not spin(): the events executor's spin() does not return on
    # SIGINT/SIGTERM, a Python loop sees KeyboardInterrupt / shutdown.
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.1)


def run_node(
    make_node: Callable[[], GraphNode],
    args: Sequence[str] | None = None,
    spin: Callable[[Any, Any], None] | None = None,
) -> int:
    """``main()`` of a process of one node served by its executor (player, live bridge).

    ``spin(node, executor)`` replaces the plain executor loop for nodes that drive their own.
    """
    drive = spin or _spin_executor
    return run_nodes([make_node], args, main=lambda nodes, loop: drive(nodes[0], loop.executor))
