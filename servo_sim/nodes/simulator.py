"""Simulator node: integrates the servo plant and publishes its state every control period.

The node is a thin shell around :func:`servo_sim.plant.advance`: each step it publishes ``/clock``
and ``/joint_states`` for sample k, obtains the torque for [t_k, t_k+1) from the active controller's
command topic (the simulator is the controller multiplexer), publishes the applied torque and
integrates. Two clock modes:

``lockstep``
    Waits for the command answering sample k before integrating step k, then goes on at once:
    deterministic and as fast as the graph allows; identical to ``servo-sil simulate`` with the
    same Ts and h. Simulation time stands still while it waits, so the wait is bounded in wall
    time: ``first_command_timeout`` for step 0, ``lockstep_timeout`` for the others, and only
    ``command_timeout`` per step once a command was missed (a dead controller slows the run
    down, it never hangs it) until commands resume.
``realtime``
    Steps on an absolute wall-clock schedule t0 + k Ts, where t0 is when the command of step 0
    came in (the loop is closed before the clock starts; at most ``first_command_timeout``
    after the state of step 0; step 0's wait is not counted as command latency). A missed tick
    is caught up, never dropped. The command answering sample k is applied over [t_k, t_k+1)
    if it arrived before the tick k+1; a late command is applied from the period in which it
    arrived (zero-order hold of the latest command), and counted late.

Parameter changes: the plant's parameters, ``max_torque``, ``command_timeout`` and
``active_controller`` can be set while it runs (``set_parameters``) and on a ``schedule``; each acts
from the next step (a scheduled one at its step exactly, ``servo_sim.schedule``) and is
published on ``/servo/parameter_changes``.

Command rules: a non-finite command is refused (counted; the previous command stays in force);
a command beyond ``max_torque`` is clamped (counted); no fresh command for ``command_timeout``
means zero torque (said once, counted; said again when commands resume).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from array import array
from collections.abc import Callable
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidHandle
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from servo_control.registry import CONTROLLERS
from servo_sil import interfaces
from servo_sil.events import (
    CommandsMissing,
    CommandsResumed,
    Progress,
    SimulationFinished,
    SimulationStarted,
    emit,
)
from servo_sil.graph.trace import TraceWriter
from servo_sil.ros.cdr import encode_clock
from servo_sil.ros.diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics, milliseconds, p99
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.graph_settings import NODE_SETTINGS
from servo_sil.ros.hot_loop import HotInput, HotLoop
from servo_sil.ros.messages import (
    CLOCK_QOS,
    STREAM_QOS,
    ChunkedStream,
    SampleClock,
    effort_codec,
    effort_of_bytes,
    state_bytes,
)
from servo_sil.ros.node_support import (
    CountedPublisher,
    NodeStartupError,
    ParameterGuard,
    declare_graph_settings,
    declare_parameter_set,
    graph_intruders,
    run_nodes,
    scheduling_policy,
)
from servo_sil.ros.stopping import is_stop, stopped_by
from servo_sil.ros.tuning import RuntimeChanges
from servo_sil.stats import summarize
from servo_sim.multiplexer import WATCHDOG_SOURCE, CommandMultiplexer, Decision
from servo_sim.parameters import (
    PlantParameters,
    SimulationSettings,
    load_parameters,
    substep_problem,
)
from servo_sim.plant import advance
from servo_sim.run_statistics import RunStatistics, Stalls, TimingSummary
from servo_sim.schedule import (
    ACTIVE_CONTROLLER,
    SCHEDULED,
    LoopParameters,
    ParameterChange,
    writable_specs,
)
from servo_sim.simulation import initial_state, sample_count, sample_time

#: Steps whose publish times are kept for the command latency (a command answering a step
#: older than that is counted late, without a latency).
PUBLISHED_RING = 4096


class ServoSimulatorNode(GraphNode):
    """The plant, its clock and the command multiplexer (see the module docstring)."""

    def __init__(self, **options: Any) -> None:
        super().__init__(interfaces.SIMULATOR_NODE, **options)
        self.guard = ParameterGuard(self)
        self.plant: PlantParameters = declare_parameter_set(
            self, self.guard, PlantParameters, load_parameters("plant_nominal"), "config/plant_*"
        )
        self.settings = self._declare_settings()
        known = list(CONTROLLERS)
        self.controllers: list[str] = self._declare_string_array(
            "controllers", known, "controllers whose command topics are multiplexed"
        )
        self.clock_mode: str = self._declare_choice(
            "clock_mode", "lockstep", interfaces.CLOCK_MODES, "lockstep or realtime", True
        )
        self.active_controller: str = self._declare_choice(
            ACTIVE_CONTROLLER, self.controllers[0], self.controllers,
            "controller whose commands are applied (switchable at runtime)", False,
        )  # fmt: skip
        graph = declare_graph_settings(self, self.guard, *NODE_SETTINGS["simulator"])
        self.first_command_timeout: float = graph["first_command_timeout"]
        self.clock_divider: int = graph["clock_divider"]
        self.stream_chunk: int = graph["stream_chunk"]
        self.lockstep_timeout: float = graph["lockstep_timeout"]
        self.startup_timeout: float = graph["startup_timeout"]
        self.realtime_priority: int = graph["realtime_priority"]
        self.tick_spin: float = graph["tick_spin"]
        self.stall_threshold: float = graph["stall_threshold"]
        expected = self.declare_parameter(
            "expected_graph", "",
            ParameterDescriptor(
                description='JSON {topic: [min_publishers, min_subscribers]} to wait for',
                read_only=True,
            ),
        ).value  # fmt: skip
        try:
            self.expected_graph: dict[str, list[int]] = json.loads(expected or "{}")
        except json.JSONDecodeError as error:
            raise NodeStartupError(f"expected_graph is not valid JSON: {error}") from None
        self.stats_file: str = self.declare_parameter(
            "stats_file", "", ParameterDescriptor(description="write run statistics (JSON) here")
        ).value
        self.ready_file: str = self.declare_parameter(
            "ready_file", "",
            ParameterDescriptor(description="write the wall time (JSON) here just before step 0"),
        ).value  # fmt: skip
        self.trace_file: str = self.declare_parameter(
            "trace_file", "",
            ParameterDescriptor(
                description="write t, x, v, u, on_time, source per step (.npz) here"
            ),
        ).value  # fmt: skip
        self.add_post_set_parameters_callback(self._after_set)
        self.changes = RuntimeChanges(
            self, self.settings.control_period,
            [*writable_specs(PlantParameters), *writable_specs(SimulationSettings),
             ACTIVE_CONTROLLER],
        )  # fmt: skip

        self.clock = SampleClock(self.settings.control_period)
        self._period_ns = self.clock.period_ns
        self._half_period_ns = self.clock.period_ns // 2  # SampleClock.step_of, inlined
        self.clock_pub = CountedPublisher(self, Clock, interfaces.GRAPH_CLOCK_TOPIC, CLOCK_QOS)
        self.state_pub = CountedPublisher(
            self, JointState, interfaces.JOINT_STATE_TOPIC, STREAM_QOS
        )
        self.applied_pub = CountedPublisher(
            self, JointTrajectory, interfaces.APPLIED_EFFORT_TOPIC, STREAM_QOS
        )
        #: Off the critical path: one message every ``stream_chunk`` samples.
        self.applied = ChunkedStream(
            self.applied_pub.publish, [interfaces.JOINT_NAME], self.clock.period_ns,
            self.stream_chunk, "effort",
        )  # fmt: skip
        self.mux = CommandMultiplexer(
            self.controllers,
            self.active_controller,
            self.settings.max_torque,
            self.settings.command_timeout,
            self.settings.control_period,
            hold_late=self.clock_mode == "realtime",
        )
        #: The 1 kHz inputs, served by the process's HotLoop (raw CDR, no executor).
        self.hot_inputs = [
            HotInput(
                self,
                JointState,
                interfaces.command_topic(name),
                STREAM_QOS,
                partial(self._on_command, name, effort_codec(name)[1]),
            )
            for name in self.controllers
        ]
        #: When the state of step k went out (``perf_counter``), in slot ``k % PUBLISHED_RING``
        #: with k beside it: a command's latency counts once, for the step it answers.
        self._published_at = array("d", bytes(8 * PUBLISHED_RING))
        self._published_step = array("q", [-1]) * PUBLISHED_RING
        #: Seconds, 8 bytes per step (array, not a list of float objects).
        self.latencies = array("d")
        self.lateness = array("d")
        self.step = 0
        self.steps_done = 0
        self.wall_seconds = 0.0
        self.cpu_seconds: float | None = None
        self.layout: str = "separate"
        #: time.time() at step 0 (wall clock, s since the epoch): startup measurements.
        self.first_step_wall_time: float | None = None
        #: The loop's health on /diagnostics, about once a second (off the hot path).
        self.diagnostics = NodeDiagnostics(self, "loop", self.health)
        self.steps_planned = 0
        self.stepping = False
        #: (perf_counter, steps, commands on time, latencies) at the last report.
        self._reported = (time.perf_counter(), 0, 0, 0)

    # -- parameters ---------------------------------------------------------------------------
    def _declare_settings(self) -> SimulationSettings:
        rate = self.declare_parameter(
            "publish_rate", 0.0,
            ParameterDescriptor(
                description="joint state rate [Hz]; 0 means 1 / control_period. Setting it sets"
                " control_period = 1 / publish_rate", read_only=True,
            ),
        ).value  # fmt: skip
        defaults = load_parameters("simulation")
        settings = declare_parameter_set(
            self, self.guard, SimulationSettings, defaults, "config/simulation.yaml"
        )
        if rate < 0.0 or not math.isfinite(rate):
            raise NodeStartupError(f"publish_rate must be >= 0 Hz, got {rate}")
        if rate > 0.0:
            period = 1.0 / rate
            problem = substep_problem(period, settings.substep)
            if problem is not None:
                raise NodeStartupError(f"publish_rate {rate:g} Hz: {problem}")
            settings = SimulationSettings(**{**asdict(settings), "control_period": period})
        return settings

    def _declare_string_array(self, name: str, default: list[str], description: str) -> list[str]:
        value = self.declare_parameter(
            name, default, ParameterDescriptor(description=description, read_only=True)
        ).value
        unknown = [v for v in value if v not in CONTROLLERS]
        if not value or unknown:
            raise NodeStartupError(
                f"parameter {name} = {value}: unknown controller(s) {unknown};"
                f" known: {', '.join(CONTROLLERS)}"
            )
        return list(value)

    def _declare_choice(
        self, name: str, default: str, choices: Any, description: str, read_only: bool
    ) -> str:
        choices = tuple(choices)

        def problem(value: Any) -> str | None:
            if value in choices:
                return None
            return f"{name} must be one of {', '.join(choices)}, got {value!r}"

        value = self.declare_parameter(
            name,
            default,
            ParameterDescriptor(
                description=f"{description} ({'|'.join(choices)})", read_only=read_only
            ),
        ).value
        if (reason := problem(value)) is not None:
            raise NodeStartupError(reason)
        self.guard.add_check(lambda values: problem(values[name]) if name in values else None)
        return value

    def _after_set(self, parameters: list[Parameter]) -> None:
        for p in parameters:
            if p.name == "lockstep_timeout":
                self.lockstep_timeout = p.value

    def bind_loop(self, loop: HotLoop) -> None:
        """Report the loop's health on /diagnostics from the loop (deferred, once a second)."""
        self.diagnostics.bind(loop)

    def close(self) -> None:
        """Let the monitors take the last /diagnostics report before the process exits."""
        self.diagnostics.wait_for_acknowledgements()

    # -- health -------------------------------------------------------------------------------
    def health(self) -> Health:
        """The loop's health now, from the counters the loop keeps (about once a second)."""
        now = time.perf_counter()
        then, steps_then, on_time_then, latencies_then = self._reported
        steps, stats = self.step, self.mux.stats
        self._reported = (now, steps, stats.commands_on_time, len(self.latencies))
        if not self.stepping:
            return Health(OK, "waiting for the graph to connect", self._figures(0, None, 0))
        period = max(now - then, 1e-9)
        recent = steps - steps_then
        on_time = stats.commands_on_time - on_time_then
        wall = max(now - self.clock_started, 1e-9)
        recent_factor = recent * self.settings.control_period / period
        values = [
            *self._figures(
                steps, steps * self.settings.control_period / wall, self.mux.outstanding
            ),
            ("real-time factor, last period", f"{recent_factor:.6g}"),
            ("on-time share, last period [%]", f"{100.0 * on_time / max(recent, 1):.6g}"),
            ("command latency p99, last period [ms]",
             milliseconds(p99(self.latencies[latencies_then:]))),
        ]  # fmt: skip
        if self.mux.watchdog_active:
            level = ERROR
            message = f"watchdog: zero torque, no fresh command from {self.mux.active}"
        elif on_time < recent:
            level = WARN
            message = (
                f"{recent - on_time} of {recent} commands not on time in the last {period:.1f} s"
            )
        else:
            level = OK
            message = f"stepping: {steps} of {self.steps_planned} steps, {self.mux.active} active"
        return Health(level, message, values)

    def _figures(
        self, steps: int, real_time_factor: float | None, missing: int
    ) -> list[tuple[str, str]]:
        """The figures every report has (steps so far, the multiplexer's counts)."""
        stats = self.mux.stats
        return [
            ("steps", str(steps)),
            ("steps planned", str(self.steps_planned)),
            ("simulated time [s]", f"{steps * self.settings.control_period:.6g}"),
            ("real-time factor", "-" if real_time_factor is None else f"{real_time_factor:.6g}"),
            ("commands on time", str(stats.commands_on_time)),
            ("commands late", str(stats.commands_late)),
            ("commands missing", str(missing)),
            ("on-time share [%]", f"{100.0 * stats.commands_on_time / max(steps, 1):.6g}"),
            ("zero-torque (watchdog) steps", str(stats.watchdog_steps)),
            ("active controller", self.mux.active),
            ("clock mode", self.clock_mode),
            ("layout", self.layout),
        ]

    def final_health(self, stats: RunStatistics) -> Health:
        """The last report: the run's statistics (``simulator_stats.json``'s figures)."""
        latency = stats.command_latency
        values = [
            *self._figures(stats.steps, stats.real_time_factor, stats.mux.commands_missing),
            ("command latency p99 [ms]", milliseconds(None if latency is None else latency.p99)),
        ]
        m = stats.mux
        if stats.stopped_by:
            level, message = (
                WARN,
                f"stopped at t = {stats.simulated_seconds:.3f} s ({stats.stopped_by})",
            )
        elif m.commands_missing or m.watchdog_steps:
            level = WARN
            message = f"finished: {stats.steps} steps, {m.commands_missing} commands missing"
        else:
            level, message = OK, f"finished: {stats.steps} steps, every command in"
        return Health(level, message, values)

    # -- commands -----------------------------------------------------------------------------
    def _on_command(self, controller: str, decode: Callable[[bytes], Any], data: bytes) -> None:
        now = time.perf_counter()
        fast = decode(data)  # the controller's own layout: one unpack
        stamp, torque = fast if fast is not None else effort_of_bytes(data, controller)
        step = (stamp + self._half_period_ns) // self._period_ns
        offer = self.mux.offer(controller, step, torque)
        if not offer.accepted:
            self.get_logger().warn(
                f"refused a non-finite command ({torque}) from {controller} for step {step}",
                throttle_duration_sec=1.0,
            )
            return
        if offer.active:
            slot = step % PUBLISHED_RING
            if self._published_step[slot] == step:
                self._published_step[slot] = -1
                if step > 0:  # step 0's wait is the start's handshake
                    self.latencies.append(now - self._published_at[slot])

    def _log_decision(self, step: int, decision: Decision) -> None:
        """Say when the watchdog takes over or commands resume (the multiplexer's rules)."""
        if decision.resumed:
            self.get_logger().info(f"commands from {self.mux.active} resumed at step {step}")
            emit(CommandsResumed(self.get_name(), controller=self.mux.active, step=step))
        if decision.watchdog_started:
            emit(CommandsMissing(self.get_name(), controller=self.mux.active, step=step))
            self.get_logger().warn(
                f"no fresh command from {self.mux.active} within"
                f" {self.mux.command_timeout:g} s at step {step}: applying zero torque"
            )

    def _apply_changes(self, step: int) -> None:
        """Put the changes accepted since the last step (and those scheduled for ``step``) in
        force for step ``step``: the plant integrates [t_k, t_k+1) with them, the command of the
        active controller for sample k is applied."""
        pending = self.changes.due(step)
        if not pending:
            return
        t = sample_time(step, self.settings.control_period)
        loop = LoopParameters(self.plant, self.settings, self.mux.active,
                              dict.fromkeys(self.controllers))  # fmt: skip
        for name, value, source in pending:
            change = ParameterChange(t, self.get_name(), name, value)
            applied = loop.apply(change, step, t, source)  # the offline runner's rule
            if name == ACTIVE_CONTROLLER:
                reason = f"scheduled at {t:g} s" if source == SCHEDULED else source
                if self.mux.switch(step, str(value), reason) is not None:
                    self.get_logger().info(
                        f"active controller -> {value} at t = {t:.6f} s ({reason})"
                    )
            self.changes.took_effect(applied)
        self.plant, self.settings = loop.plant, loop.settings
        self.mux.max_torque = self.settings.max_torque
        self.mux.command_timeout = self.settings.command_timeout

    # -- main loop ----------------------------------------------------------------------------
    def wait_for_graph(self, loop: HotLoop) -> None:
        """Block until the expected publishers and subscribers are seen, then settle briefly."""
        expected = dict(self.expected_graph) or {interfaces.command_topic(self.mux.active): [1, 0]}
        deadline = time.monotonic() + self.startup_timeout
        while True:
            missing = []
            for topic, (pubs, subs) in expected.items():
                seen_pubs = self.count_publishers(topic)
                seen_subs = self.count_subscribers(topic)
                if seen_pubs < pubs or seen_subs < subs:
                    missing.append(
                        f"{topic}: {seen_pubs}/{pubs} publishers, {seen_subs}/{subs} subscribers"
                    )
            if not missing:
                break
            if time.monotonic() > deadline:
                raise NodeStartupError(
                    f"the graph did not connect within {self.startup_timeout:g} s: "
                    + "; ".join(missing)
                    + ". Is every node running, on the same ROS_DOMAIN_ID?"
                )
            loop.run_until(lambda: False, 0.02)
        loop.run_until(lambda: False, 0.3)
        if self.expected_graph and (intruders := graph_intruders(self, self.expected_graph)):
            raise NodeStartupError(intruders)

    def run(self, loop: HotLoop) -> None:
        """Wait for the graph, then run ``duration`` seconds of simulation (0: until stopped)."""
        self.wait_for_graph(loop)
        settings = self.settings
        steps = sample_count(settings.duration, settings.control_period)
        self.steps_planned = steps
        state = initial_state(settings)
        emit(
            SimulationStarted(
                self.get_name(),
                steps=steps,
                control_period=settings.control_period,
                clock_mode=self.clock_mode,
                active_controller=self.mux.active,
                layout=self.layout,
            )
        )
        if self.ready_file:
            Path(self.ready_file).write_text(json.dumps({"wall_time": time.time()}))
        trace = (
            TraceWriter(self.trace_file, [*self.controllers, WATCHDOG_SOURCE])
            if self.trace_file
            else None
        )
        report_every = max(1, steps // 10)
        self.first_step_wall_time = time.time()
        self._cpu_start = time.process_time()
        wall_start = time.perf_counter()
        #: When the schedule started (real time: once the loop closed, see _steps).
        self.clock_started = wall_start
        self.stepping = True
        done = 0  # steps integrated: what a stopped run keeps
        try:
            done = self._steps(loop, steps, state, trace, report_every, wall_start)
        except BaseException as error:
            # SIGINT, SIGTERM (the context shut down), --timeout, a dead recorder, a diverged
            # plant: keep the statistics and the trace of the steps that ran, then stop.
            stopped = stopped_by(error) if self.step < steps else None
            self.wall_seconds = time.perf_counter() - self.clock_started
            self.cpu_seconds = time.process_time() - self._cpu_start
            self._finish(self.step, self.wall_seconds, trace, stopped)
            if is_stop(error):
                return
            raise
        self._finish(done, self.wall_seconds, trace)

    def _steps(
        self,
        loop: HotLoop,
        steps: int,
        state: Any,
        trace: TraceWriter | None,
        report_every: int,
        wall_start: float,
    ) -> int:
        """Run the steps; returns how many were integrated."""
        settings = self.settings
        period = settings.control_period
        period_ns = self.clock.period_ns
        substeps = settings.substeps_per_sample
        realtime = self.clock_mode == "realtime"
        mux = self.mux
        last_applied = (0.0, WATCHDOG_SOURCE)
        publish_state, add_applied = self.state_pub.publish, self.applied.add
        # The applied torque, /clock and what the other nodes of the process defer leave the
        # critical path: published once the command of the step is in.
        self.applied.defer = defer = loop.defer
        loop.run_deferred_in_poll = False
        run_deferred = loop.run_deferred
        publish_clock = self.clock_pub.publish
        set_time = loop.time.set
        published_at, published_step = self._published_at, self._published_step
        perf_counter = time.perf_counter
        isfinite = math.isfinite
        spin = self.tick_spin
        budget = loop.budget
        integrate = advance if budget is None else budget.wrap("plant", advance)
        if budget is not None:
            budget.start()
        changes = self.changes
        select = mux.select
        has_command = mux.has_command
        poll = loop.poll
        clock_divider = self.clock_divider
        substep = settings.substep
        x, v = state
        for k in range(steps):
            self.step = k
            if changes.pending or k >= changes.next_scheduled:
                self._apply_changes(k)
            stamp = k * period_ns
            if realtime:
                deadline = wall_start + k * period
                while (remaining := deadline - perf_counter()) > spin:
                    loop.poll(remaining - spin)
                while perf_counter() < deadline:
                    loop.poll(0.0)
                self.lateness.append(perf_counter() - deadline)
            # The state first: it is on the critical path; the applied torque of the previous
            # step and /clock follow once the command is in (HotLoop.defer).
            slot = k % PUBLISHED_RING
            published_step[slot] = k
            published_at[slot] = perf_counter()
            publish_state(state_bytes(stamp, x, v, last_applied[0]))
            if k > 0:
                add_applied(stamp - period_ns, last_applied[1], last_applied[:1])
            if k % clock_divider == 0:
                defer(partial(publish_clock, encode_clock(stamp)))
                set_time(stamp)
            # How long to wait for the command of step k. Real time: until the next tick, but
            # the schedule t0 + k Ts starts only once the command of step 0 is in (or after
            # first_command_timeout), so a controller whose endpoints matched late on a loaded
            # host still answers from step 0 on. Lockstep: bounded waits in wall time.
            if realtime and k > 0:
                give_up = wall_start + (k + 1) * period
            elif k == 0:
                give_up = perf_counter() + self.first_command_timeout
            elif mux.watchdog_active:
                give_up = perf_counter() + mux.command_timeout
            else:
                give_up = perf_counter() + self.lockstep_timeout
            # The state of step k went out just now: no command can be in before a poll.
            while (remaining := give_up - perf_counter()) > 0.0:
                poll(remaining)
                if has_command(k):
                    break
            if realtime and k == 0:
                wall_start = self.clock_started = perf_counter()
            if realtime and not has_command(k):
                # Tick k+1 came without the command (the loop was late, or the controller): the
                # step is decided now, and what the deferred takes bring is late.
                decision = select(k)
                run_deferred()
            else:
                run_deferred()
                decision = select(k)
            torque, source = decision[0], decision[1]
            if decision.resumed or decision.watchdog_started:
                self._log_decision(k, decision)
            t = sample_time(k, period)
            if trace is not None:
                trace.append(t, x, v, torque, source, decision.on_time)
            state = integrate(t, state, torque, substep, substeps, self.plant)
            x, v = state
            last_applied = (torque, source)
            self.step = k + 1  # integrated
            if not (isfinite(x) and isfinite(v)):
                raise NodeStartupError(f"the plant state diverged at step {k}")
            if (k + 1) % report_every == 0:
                emit(Progress(self.get_name(), step=k + 1, steps=steps))
        self.wall_seconds = perf_counter() - wall_start
        self.cpu_seconds = time.process_time() - self._cpu_start
        if budget is not None:
            budget.stop(steps)
        # Publish the final state so subscribers see where the run ended.
        final_stamp = self.clock.stamp_ns(steps)
        publish_state(state_bytes(final_stamp, x, v, last_applied[0]))
        loop.run_deferred()
        self.clock_pub.publish(encode_clock(final_stamp))
        add_applied(final_stamp - period_ns, last_applied[1], (last_applied[0],))
        loop.run_deferred()
        loop.run_deferred_in_poll = True
        self.applied.flush()
        # The process waits for the recorder's acknowledgements before it exits (run_nodes).
        loop.run_until(lambda: False, 0.2)
        return steps

    def statistics(self, steps: int, wall: float, stopped: str | None = None) -> RunStatistics:
        """The typed record of the run (``steps`` integrated, stopped early by ``stopped``)."""
        simulated = steps * self.settings.control_period
        return RunStatistics(
            node=self.get_name(),
            clock_mode=self.clock_mode,
            layout=self.layout,
            steps=steps,
            samples_published=steps,
            simulated_seconds=simulated,
            wall_seconds=wall,
            first_step_wall_time=self.first_step_wall_time,
            active_controller=self.mux.active,
            mux=self.mux.finish(),
            command_latency=TimingSummary.from_json(summarize(self.latencies)),
            publish_lateness=TimingSummary.from_json(summarize(self.lateness)),
            cpu_seconds=self.cpu_seconds,
            scheduling=scheduling_policy(),
            clock_published=self.clock_pub.count,
            changes=[change.to_dict() for change in self.changes.applied],
            changes_refused=list(self.changes.refused),
            stopped_at=simulated if stopped else None,
            stopped_by=stopped,
            ticks_in_time=(
                sum(1 for late in self.lateness if late < self.settings.control_period)
                if self.clock_mode == "realtime"
                else None
            ),
            stalls=Stalls.of(self.lateness, self.stall_threshold) if self.lateness else None,
        )

    def flush_streams(self) -> None:
        """Publish the applied torques collected since the last chunk (the process stops)."""
        with contextlib.suppress(RuntimeError, InvalidHandle):  # the context is already gone
            self.applied.flush()

    def _finish(
        self, steps: int, wall: float, trace: TraceWriter | None, stopped: str | None = None
    ) -> None:
        if trace is not None:
            trace.close()
        stats = self.statistics(steps, wall, stopped)
        self.stepping = False
        self.diagnostics.publish(self.final_health(stats))
        emit(
            SimulationFinished(
                self.get_name(),
                steps=steps,
                real_time_factor=stats.real_time_factor,
                commands_missing=stats.mux.commands_missing,
                commands_late=stats.mux.commands_late,
                stopped_by=stopped,
            )
        )
        if self.stats_file:
            Path(self.stats_file).parent.mkdir(parents=True, exist_ok=True)
            Path(self.stats_file).write_text(json.dumps(stats.to_json(), indent=2))
        if stopped:
            print(f"[{self.get_name()}] stopped at t = {stats.simulated_seconds:.3f} s ({stopped})"
                  f" after {steps} steps; statistics and trace kept", flush=True)  # fmt: skip
            return
        self.get_logger().info(
            f"done: {steps} steps, real-time factor {stats.real_time_factor:.2f},"
            f" {stats.mux.commands_missing} missing, {stats.mux.commands_late} late"
        )


def main(args: list[str] | None = None) -> int:
    """Console script ``servo_simulator``."""
    return run_nodes(
        [ServoSimulatorNode],
        args,
        main=lambda nodes, loop: nodes[0].run(loop),  # type: ignore[attr-defined]
    )


if __name__ == "__main__":
    raise SystemExit(main())
