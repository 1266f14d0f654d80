"""The 1 kHz path without an executor: a WaitSet over the hot subscriptions of a process.

Each node of the graph creates its 1 kHz subscriptions as :class:`HotInput` s (raw CDR bytes by
default), outside rclpy's executor, and registers them with the process's one :class:`HotLoop`.
``HotLoop.poll`` waits on a WaitSet over all of them and takes every message that is ready
(take, no callback machinery). Everything else of the nodes (parameter services, the time source,
parameter events) stays with the executor, which a background thread spins
(:meth:`HotLoop.start_service_thread`): it waits in C++ without the GIL, so it costs the loop
nothing until a request comes (a non-blocking ``spin_once`` of rclpy 7.1's EventsExecutor costs
80-120 us, too much for the loop's own thread). Callbacks of the executor therefore run in that
thread: nodes hand what changes the loop's state over to it (the simulator queues parameter
changes and applies them at the next step), and :meth:`HotLoop.every` runs periodic work in the
loop's thread. With several nodes in one process (``--layout composed``) one loop
serves them all: the simulator's ``poll`` after publishing a state runs the controllers' handlers,
whose commands it takes in the next ``poll``, all in one thread.
"""

from __future__ import annotations

import gc
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type

#: Without a service thread: seconds between two non-blocking spins of the executor.
SERVICE_INTERVAL = 0.002
#: The service thread's longest wait, s (how soon it notices a stop).
SERVICE_WAIT = 0.05
#: The interpreter's GIL switch interval while a service thread runs, s. The loop's thread holds
#: the GIL between its waits; the service thread's executor gives it up and takes it back around
#: every rcl call, each time waiting up to the switch interval (5 ms by default), so a parameter
#: request took over 10 s to answer in a lockstep composed run. At 0.1 ms it answers at once.
SERVICE_SWITCH_INTERVAL = 1e-4
#: Longest single WaitSet wait, s: bounds how long shutdown and services wait.
MAX_WAIT = 0.01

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
    ) -> None:
        check_is_valid_msg_type(msg_type)  # imports the type support the subscription needs
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.msg_type = msg_type
        self.topic = self.handle.get_topic_name()
        self.handler = handler
        self.raw = raw
        self.taken = 0
        #: Messages dropped because the handler could not use them (see MALFORMED).
        self.malformed = 0
        self._logger = logger if logger is not None else node.get_logger()

    def take_all(self) -> int:
        """Take and handle every message that is waiting; how many."""
        n = 0
        take = self.handle.take_message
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


class HotLoop:
    """One WaitSet over the :class:`HotInput` s of every node of the process, plus the executor.

    Parameters
    ----------
    context : rclpy Context
        The process's context (every node of it).
    executor : Executor
        The executor of the same nodes, for everything that is not a hot input.
    """

    def __init__(self, context: Any, executor: Any) -> None:
        self.context = context
        self.executor = executor
        self.inputs: list[HotInput] = []
        self._wait_set: Any = None
        self._next_service = 0.0
        self._lock = threading.Lock()
        self._added: list[HotInput] = []
        self._periodic: list[list[Any]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: An exception the service thread stopped with (re-raised by the next poll).
        self.service_error: BaseException | None = None
        self._deferred: list[Callable[[], object]] = []
        #: Each poll runs the deferred tasks after its takes; a caller that knows better when
        #: they are off its critical path (the simulator: once the command is in) sets False
        #: and calls :meth:`run_deferred` itself.
        self.run_deferred_in_poll = True

    def add(self, hot: HotInput) -> HotInput:
        """Serve ``hot`` from the next poll on (may be called from any thread)."""
        with self._lock:
            self._added.append(hot)
        return hot

    def defer(self, task: Callable[[], object]) -> None:
        """Run ``task()`` at the end of the current (or next) poll, after every take, or where
        the owner of the loop calls :meth:`run_deferred` (``run_deferred_in_poll`` False).

        For what is not needed for the next command (chunks of the secondary streams, /clock):
        in one process (``--layout composed``) the controllers answer inside the simulator's
        polls, and a chunk published before the command is taken delayed every tenth command
        (the real-time misses came every 10 steps).
        """
        self._deferred.append(task)

    def run_deferred(self) -> None:
        """Run the deferred tasks now, in the order they came (also those they defer)."""
        while self._deferred:
            tasks, self._deferred = self._deferred, []
            for task in tasks:
                task()

    def every(self, period: float, task: Callable[[], object]) -> None:
        """Run ``task()`` in the loop's thread about every ``period`` s (from the polls)."""
        self._periodic.append([time.perf_counter() + period, period, task])

    def start_service_thread(self) -> None:
        """Spin the executor in a background thread from now on (see the module docstring)."""

        def serve() -> None:
            try:
                while not self._stop.is_set() and self.context.ok():
                    self.executor.spin_once(timeout_sec=SERVICE_WAIT)
            except ExternalShutdownException:
                pass
            except BaseException as error:  # handed to the loop's thread
                self.service_error = error

        sys.setswitchinterval(SERVICE_SWITCH_INTERVAL)
        self._thread = threading.Thread(target=serve, name="ros_services", daemon=True)
        self._thread.start()

    def stop_service_thread(self) -> None:
        """Stop the service thread (before the nodes are destroyed)."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
            self._thread = None

    def _housekeeping(self) -> None:
        if self._added:
            with self._lock:
                self.inputs.extend(self._added)
                self._added.clear()
            self._wait_set = None
        if self._periodic:
            now = time.perf_counter()
            for entry in self._periodic:
                if now >= entry[0]:
                    entry[0] = now + entry[1]
                    entry[2]()
        if self.service_error is not None:
            error, self.service_error = self.service_error, None
            raise error
        if self._thread is None:
            self.service()
        elif not self.context.ok():
            raise ExternalShutdownException

    def _build(self) -> Any:
        wait_set = _rclpy.WaitSet(len(self.inputs), 0, 0, 0, 0, 0, self.context.handle)
        self._wait_set = wait_set
        return wait_set

    def service(self, force: bool = False) -> None:
        """Spin the executor once without blocking, at most every SERVICE_INTERVAL s."""
        now = time.perf_counter()
        if force or now >= self._next_service:
            self._next_service = now + SERVICE_INTERVAL
            if not self.context.ok():
                raise ExternalShutdownException
            self.executor.spin_once(timeout_sec=0.0)

    def poll(self, timeout: float) -> int:
        """Wait up to ``timeout`` s (0: not at all) for any hot input and handle every message
        that is ready; returns how many were handled."""
        self._housekeeping()
        if not self.inputs:  # rcl refuses to wait on an empty WaitSet (a recorder at start-up)
            if self.run_deferred_in_poll:
                self.run_deferred()
            time.sleep(max(0.0, min(timeout, MAX_WAIT)))
            return 0
        try:
            wait_set = self._wait_set or self._build()
            wait_set.clear_entities()
            for hot in self.inputs:
                wait_set.add_subscription(hot.handle)
            wait_set.wait(int(max(0.0, min(timeout, MAX_WAIT)) * 1e9))
            handled = 0
            for index, hot in enumerate(self.inputs):
                # Once a handler ran, the inputs after it may hold what it just published (in
                # one process: the simulator's commands after the controllers' states).
                if handled or wait_set.is_ready("subscription", index):
                    handled += hot.take_all()
            if self._deferred and self.run_deferred_in_poll:
                self.run_deferred()
        except RuntimeError:
            # rcl calls fail once Ctrl-C / SIGTERM shut the context down under them.
            if not self.context.ok():
                raise ExternalShutdownException from None
            raise
        return handled

    def _housekeeping_inputs_only(self) -> None:
        with self._lock:
            self.inputs.extend(self._added)
            self._added.clear()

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
        """Stop the service thread, destroy every hot input."""
        self.stop_service_thread()
        self._housekeeping_inputs_only()
        for hot in self.inputs:
            hot.destroy()
        self.inputs.clear()
        if self._wait_set is not None:
            self._wait_set.destroy_when_not_in_use()
            self._wait_set = None
