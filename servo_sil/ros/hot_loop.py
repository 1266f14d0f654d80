"""The 1 kHz path of a graph process: one thread, no executor on the way of a step.

Each node of the graph creates its 1 kHz subscriptions as :class:`HotInput` s (raw CDR bytes by
default), outside rclpy's executor, and the process's one :class:`HotLoop` takes them. Everything
of a process runs in the loop's thread, and costs the loop only when there is something to do:

- **In-process messages are taken where they are.** In one process (``--layout composed``) Fast
  DDS delivers a message to the readers of the same participant inside ``publish``, so a
  :class:`~servo_sil.ros.node_support.CountedPublisher` whose topic has readers in the process
  marks them (:meth:`HotLoop.mark`) and the poll takes exactly what was published to them: no
  wait, and no take tried on an input that holds nothing. The simulator's poll after it publishes
  a state thus runs the controllers' handlers, whose commands it takes in the same poll.
- **Messages from other processes** are found by a WaitSet over every input, entered only when a
  poll has nothing marked to take and may wait. A zero-timeout rmw wait with nothing ready costs
  about 90 us here (Fast DDS attaches and detaches every condition), a take on an empty reader
  under 1 us, so a poll that must not wait probes the inputs by taking instead.
- **Parameter services** are served from the loop (:class:`RequestDesk`): every ``look_period``
  (2 ms of wall time) each service is probed by a take, and a request is answered at once. A
  blocking wait includes the services, so an idle process answers at once too.
- **The nodes' time** comes from the loop (:meth:`HotLoop.set_time`): a node with
  ``use_sim_time`` gets no ``/clock`` subscription of rclpy's time source (whose executor
  callbacks at 100 Hz of simulated time would keep the executor busy); whoever in the process
  knows the simulation time (the simulator, a controller's state, the reference's ``/clock``) sets
  it on every node's clock.
- **The executor** keeps what is left (QoS event callbacks, timers of tools): a non-blocking
  ``spin_once`` every ``EXECUTOR_PERIOD``.

:meth:`HotLoop.defer` queues what is not needed for the next command (the chunks of the secondary
streams, ``/clock``), and inputs marked ``background`` (the recorder's) are taken with the
deferred tasks: in one process the controllers answer inside the simulator's polls, and a chunk
published or a bag message written before the command is taken would delay it.
"""

from __future__ import annotations

import gc
import struct
import time
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.clock_type import ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.time import Time
from rclpy.type_support import check_is_valid_msg_type

from servo_sil.ros.budget import budget_from_environment

#: Wall seconds between two looks at the services and the inputs fed from other processes:
#: a request waits at most this long (each look probes every service by a take, 2-5 us each
#: here: 60-140 us for the 28 services of a composed process, 1.4 % of the wall time).
LOOK_PERIOD = 0.01
#: Wall seconds between two non-blocking spins of the executor (what is left for it).
EXECUTOR_PERIOD = 1.0
#: Longest single WaitSet wait, s: bounds how long a blocked loop takes to notice a stop.
MAX_WAIT = 0.01
#: Simulated time set on the nodes' clocks in steps of this many ns (as ``/clock`` paces it).
TIME_RESOLUTION_NS = 10_000_000

#: What a handler raises for a message it cannot use (a foreign publisher's malformed data):
#: the message is dropped and counted, the node carries on.
MALFORMED = (ValueError, IndexError, struct.error)


class CollectorPauses:
    """How long the interpreter's cyclic garbage collector held the process (``gc.callbacks``).

    A full collection walks every tracked object: about 30 ms for the 35,000 objects that
    rclpy, numpy and the nodes leave after start-up, thirty ticks at 1 kHz. :meth:`start`
    therefore collects once and freezes what start-up made (``gc.freeze``), so the loop's
    collections see only the objects made since.
    """

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.longest = 0.0
        self.total = 0.0
        self._began = 0.0

    def _observe(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._began = time.perf_counter()
            return
        pause = time.perf_counter() - self._began
        self.collections[info["generation"]] += 1
        self.total += pause
        self.longest = max(self.longest, pause)

    def start(self) -> None:
        """Collect, freeze the start-up objects, and time every collection from now on."""
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._observe)

    def stop(self) -> None:
        """Stop timing (idempotent)."""
        if self._observe in gc.callbacks:
            gc.callbacks.remove(self._observe)

    def describe(self) -> str:
        """One line for the process's log."""
        young, middle, full = self.collections
        return (
            f"garbage collector: {young}/{middle}/{full} collections of generation 0/1/2,"
            f" {1e3 * self.total:.1f} ms in all, longest {1e3 * self.longest:.2f} ms"
        )


class HotInput:
    """A subscription of ``node`` that the :class:`HotLoop` takes (not the executor).

    Parameters
    ----------
    node : Node
        The node it belongs to (it is one of the node's subscriptions in the ROS graph).
    msg_type : type
        The message type (the standard type on the wire).
    topic : str
        Topic name.
    qos : QoSProfile
        Its QoS.
    handler : callable
        ``handler(data)`` with the CDR ``bytes`` (``raw``) or the message object.
    raw : bool
        Take serialized bytes (default) instead of a message object.
    logger : object, optional
        Told (``warning``) about the first malformed message of the topic; the node's logger
        by default.
    background : bool
        Not needed for the next command (the recorder's): taken with the deferred tasks.
    """

    def __init__(
        self,
        node: Node,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        handler: Callable[[Any], None],
        raw: bool = True,
        logger: Any = None,
        background: bool = False,
    ) -> None:
        check_is_valid_msg_type(msg_type)  # imports the type support the subscription needs
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.msg_type = msg_type
        #: The rcl take (a budget may wrap it).
        self.take: Callable[[type, bool], Any] = self.handle.take_message
        self.topic: str = self.handle.get_topic_name()
        self.handler = handler
        self.raw = raw
        self.background = background
        self.taken = 0
        #: Messages dropped because the handler could not use them (see MALFORMED).
        self.malformed = 0
        self._logger = logger if logger is not None else node.get_logger()

    def take_all(self) -> int:
        """Take and handle every message that is waiting; how many."""
        n = 0
        take = self.take
        while (got := take(self.msg_type, self.raw)) is not None:
            n += 1
            try:
                self.handler(got[0])
            except MALFORMED as error:
                self._refuse(error)
        self.taken += n
        return n

    def _refuse(self, error: BaseException) -> None:
        self.malformed += 1
        if self.malformed == 1:
            self._logger.warning(
                f"dropped a malformed message on {self.topic} ({type(error).__name__}: {error}); "
                "is another graph or a foreign publisher on this domain? Further ones are "
                "dropped silently and counted."
            )

    def destroy(self) -> None:
        """Destroy the subscription (before its node)."""
        self.handle.destroy_when_not_in_use()


class RequestDesk:
    """The services of a process's nodes (their parameter services), served from its loop.

    :meth:`serve` probes every service by a take (under 1 us each when there is no request)
    and answers each request at once, as rclpy's executor would (``callback(request,
    Response())``, then the response), in the calling thread.
    """

    def __init__(self, nodes: Iterable[Node] = ()) -> None:
        self._nodes = list(nodes)
        self._services: list[tuple[Any, type, type, Callable[[Any, Any], Any]]] = []
        self._counts: tuple[int, ...] = ()
        #: The rcl handles of the services (for a blocking WaitSet).
        self.handles: list[Any] = []
        self.answered = 0
        self.refresh()

    def refresh(self) -> bool:
        """Take up the nodes' services anew if they changed; True if they did."""
        counts = tuple(len(list(node.services)) for node in self._nodes)
        if counts == self._counts:
            return False
        self._counts = counts
        services: list[Any] = [srv for node in self._nodes for srv in node.services]
        self._services = [
            (srv.handle, srv.srv_type.Request, srv.srv_type.Response, srv.callback)
            for srv in services
        ]
        self.handles = [entry[0] for entry in self._services]
        return True

    def serve(self) -> int:
        """Answer every request that is waiting; how many."""
        answered = 0
        for handle, request_type, response_type, callback in self._services:
            try:
                request, header = handle.service_take_request(request_type)
                while header is not None:
                    response = callback(request, response_type())
                    # Jazzy takes the request with an rmw_service_info_t, answers by its id.
                    handle.service_send_response(response, getattr(header, "request_id", header))
                    answered += 1
                    request, header = handle.service_take_request(request_type)
            except InvalidHandle:  # destroyed with its node while the process stops
                continue
        self.answered += answered
        return answered


class SimulatedTime:
    """The ROS time of the nodes of a process that use simulated time, set from the loop.

    Takes over from rclpy's time source of each node with ``use_sim_time``: its ``/clock``
    subscription is destroyed (and not made again if ``use_sim_time`` is set later) and the
    loop sets the time on the node's clocks, in steps of ``TIME_RESOLUTION_NS``.
    """

    def __init__(self, nodes: Iterable[Node]) -> None:
        self._sources: list[Any] = []
        for node in nodes:
            source = getattr(node, "_time_source", None)
            if source is None:
                continue
            subscription = getattr(source, "_clock_sub", None)
            if subscription is not None:
                node.destroy_subscription(subscription)
                source._clock_sub = None
            source._subscribe_to_clock_topic = _no_clock_subscription
            self._sources.append(source)
        self.now_ns = -TIME_RESOLUTION_NS

    def set(self, stamp_ns: int) -> None:
        """Simulated time is ``stamp_ns``: the nodes' clocks follow at the resolution."""
        if 0 <= stamp_ns - self.now_ns < TIME_RESOLUTION_NS:
            return
        self.now_ns = stamp_ns
        now = Time(nanoseconds=stamp_ns, clock_type=ClockType.ROS_TIME)
        point = now._time_handle
        for source in self._sources:
            source._last_time_set = now
            if source.ros_time_is_active:
                for clock in source._associated_clocks:
                    clock.handle.set_ros_time_override(point)


def _no_clock_subscription() -> None:
    """The loop sets the time (:class:`SimulatedTime`): no ``/clock`` subscription."""


class HotLoop:
    """Every hot input of the process, its services, its deferred work (see the module doc).

    Parameters
    ----------
    context : rclpy Context
        The process's context (every node of it).
    executor : Executor
        The executor of the same nodes, for what is neither a hot input nor a service.
    nodes : iterable of Node
        The process's nodes: their services are served and their clocks set by the loop.
    """

    def __init__(self, context: Any, executor: Any, nodes: Iterable[Node] = ()) -> None:
        self.context = context
        self.executor = executor
        nodes = list(nodes)
        self.desk = RequestDesk(nodes)
        #: Where the steps' time goes, if ``$SERVO_SIL_BUDGET`` asks (servo_sil.ros.budget).
        self.budget = budget_from_environment()
        if self.budget is not None:
            self._wait = self.budget.wrap("wait", self._wait)  # type: ignore[method-assign]
            self.desk.serve = self.budget.wrap("services", self.desk.serve)  # type: ignore[method-assign]
        self.time = SimulatedTime(nodes)
        self.inputs: list[HotInput] = []
        self._publishers: list[Any] = []
        self._wait_set: Any = None
        self._wait_services = 0
        self._idle = True
        self._marked: list[HotInput] = []
        self._remote: list[HotInput] = []
        self._background: list[HotInput] = []
        self._deferred: list[Callable[[], object]] = []
        self._periodic: list[list[Any]] = []
        self._next_look = 0.0
        self._next_executor = 0.0
        #: Each poll runs the deferred tasks (and takes the background inputs) after its takes;
        #: a caller that knows better when they are off its critical path (the simulator: once
        #: the command is in) sets False and calls :meth:`run_deferred` itself.
        self.run_deferred_in_poll = True

    # -- set-up -------------------------------------------------------------------------------
    def add(self, hot: HotInput) -> HotInput:
        """Serve ``hot`` from now on."""
        if self.budget is not None:
            hot.take = self.budget.wrap("take", hot.take)
        self.inputs.append(hot)
        self._remote.append(hot)  # until the next look at the graph says otherwise
        self._wait_set = None
        self._route()
        return hot

    def attach(self, publisher: Any) -> None:
        """Let ``publisher`` (a ``CountedPublisher``) mark the inputs of this process on its
        topic each time it publishes (``publisher.route``)."""
        if publisher not in self._publishers:
            if self.budget is not None:
                publisher.wrap_publish(lambda call: self.budget.wrap("publish", call))
            self._publishers.append(publisher)
            self._route()

    def _route(self) -> None:
        for publisher in self._publishers:
            publisher.route = [
                (hot, self._background if hot.background else self._marked)
                for hot in self.inputs
                if hot.topic == publisher.topic
            ]

    def defer(self, task: Callable[[], object]) -> None:
        """Run ``task()`` at the end of the current (or next) poll, after every take, or where
        the owner of the loop calls :meth:`run_deferred` (``run_deferred_in_poll`` False).

        For what is not needed for the next command (chunks of the secondary streams, /clock).
        """
        self._deferred.append(task)

    def every(self, period: float, task: Callable[[], object]) -> None:
        """Run ``task()`` in the loop's thread about every ``period`` s (from the looks)."""
        self._periodic.append([time.perf_counter() + period, period, task])

    def set_time(self, stamp_ns: int) -> None:
        """The simulation time is ``stamp_ns``: the nodes with ``use_sim_time`` follow."""
        self.time.set(stamp_ns)

    # -- taking -------------------------------------------------------------------------------
    def mark(self, hot: HotInput) -> None:
        """A message was published to ``hot`` in this process (a ``CountedPublisher`` does this
        itself, through its ``route``): the next poll takes one message from it."""
        (self._background if hot.background else self._marked).append(hot)

    def _take_marked(self, queue: list[HotInput]) -> int:
        """Take one message from each input of ``queue`` (one entry per message published to
        it in this process), in order, and handle it; how many were handled."""
        handled = 0
        index = 0
        while index < len(queue):  # handlers append what they publish to
            hot = queue[index]
            index += 1
            got = hot.take(hot.msg_type, hot.raw)
            if got is None:  # not delivered yet (or already taken by a probe or a wait)
                continue
            handled += 1
            hot.taken += 1
            try:
                hot.handler(got[0])
            except MALFORMED as error:
                hot._refuse(error)
        queue.clear()
        return handled

    def run_deferred(self) -> None:
        """Run the deferred tasks now, in the order they came (also those they defer), then
        take what they and the earlier polls published to (background inputs included)."""
        marked, background = self._marked, self._background
        while self._deferred or marked or background:
            if self._deferred:
                tasks, self._deferred = self._deferred, []
                for task in tasks:
                    task()
            if marked:
                self._take_marked(marked)
            if background:
                self._take_marked(background)

    def poll(self, timeout: float) -> int:
        """Handle what was published to the hot inputs; if nothing was and ``timeout`` > 0,
        wait up to ``timeout`` s for a message from another process. Returns how many messages
        were handled."""
        try:
            now = time.perf_counter()
            handled = self.look(now) if now >= self._next_look else 0
            if self._marked:
                handled += self._take_marked(self._marked)
            if not handled:
                handled = self._wait(timeout) if timeout > 0.0 else self._probe()
            if self.run_deferred_in_poll:
                self.run_deferred()
        except RuntimeError:
            # rcl calls fail once Ctrl-C / SIGTERM shut the context down under them.
            if not self.context.ok():
                raise ExternalShutdownException from None
            raise
        return handled

    def _probe(self) -> int:
        """Take from every input that other processes publish to (cheaper than a zero wait)."""
        handled = 0
        for hot in self._remote:
            handled += hot.take_all()
        return handled + self._take_marked(self._marked)

    def _find_remote(self) -> None:
        """The inputs with a publisher outside this process (the only ones a probe can find
        something in; the others get what they hold through :meth:`mark`)."""
        local: dict[str, int] = {}
        for publisher in self._publishers:
            local[publisher.topic] = local.get(publisher.topic, 0) + 1
        self._remote = [
            hot for hot in self.inputs if hot.handle.get_publisher_count() > local.get(hot.topic, 0)
        ]

    def _wait(self, timeout: float) -> int:
        if not self.inputs:  # rcl refuses to wait on an empty WaitSet (a recorder at start-up)
            time.sleep(min(timeout, MAX_WAIT))
            return 0
        timeout = min(timeout, MAX_WAIT)
        # The services join the wait only when the loop idles (its last wait found nothing): a
        # busy loop answers them at its looks, and each condition in the wait costs it time.
        services = self.desk.handles if self._idle else []
        wait_set = self._wait_set
        if wait_set is None or self._wait_services != len(self.desk.handles):
            wait_set = self._build(len(self.desk.handles))
        wait_set.clear_entities()
        for hot in self.inputs:
            wait_set.add_subscription(hot.handle)
        for handle in services:
            wait_set.add_service(handle)
        wait_set.wait(int(timeout * 1e9))
        handled = 0
        for index, hot in enumerate(self.inputs):
            if wait_set.is_ready("subscription", index):
                handled += hot.take_all()
        if services and any(wait_set.is_ready("service", i) for i in range(len(services))):
            self.desk.serve()
        self._idle = not handled
        return handled + self._take_marked(self._marked)

    def _build(self, services: int) -> Any:
        if self._wait_set is not None:
            self._wait_set.destroy_when_not_in_use()
        self._wait_set = _rclpy.WaitSet(len(self.inputs), 0, 0, 0, services, 0, self.context.handle)
        self._wait_services = services
        return self._wait_set

    def look(self, now: float | None = None) -> int:
        """The periodic work of the loop: answer requests, take what other processes sent,
        run the periodic tasks, and now and then the executor. Returns the messages handled."""
        now = time.perf_counter() if now is None else now
        self._next_look = now + LOOK_PERIOD
        if not self.context.ok():
            raise ExternalShutdownException
        self.desk.serve()
        handled = self._probe()
        for entry in self._periodic:
            if now >= entry[0]:
                entry[0] = now + entry[1]
                entry[2]()
        if now >= self._next_executor:
            self._next_executor = now + EXECUTOR_PERIOD
            self._find_remote()
            if self.desk.refresh():
                self._wait_set = None
            if self.executor is not None:
                self.executor.spin_once(timeout_sec=0.0)
        return handled

    def run_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Poll until ``done()`` or ``timeout`` s pass; ``done()`` at the end."""
        deadline = time.perf_counter() + timeout
        while not done():
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                break
            self.poll(remaining)
        return done()

    def spin(self) -> None:
        """Serve every node until the context shuts down (processes without their own loop)."""
        while self.context.ok():
            self.poll(MAX_WAIT)
        raise ExternalShutdownException

    def destroy(self) -> None:
        """Destroy every hot input and the WaitSet."""
        for publisher in self._publishers:
            publisher.route = []
        for hot in self.inputs:
            hot.destroy()
        self.inputs.clear()
        if self._wait_set is not None:
            self._wait_set.destroy_when_not_in_use()
            self._wait_set = None
