"""Reference node: streams Eq. (5) ahead of the simulation clock.

The reference is a pure function of time, so it is published ``lookahead`` samples ahead of
``/clock`` (transient-local, so a controller that starts late or restarts gets the samples it
needs) and never sits on the critical path of a step. Each message is a JointTrajectory of
``chunk`` points (position, velocity, acceleration; ``config/graph.yaml``), stamped with the time
of its first sample, each point at its offset; with ``chunk`` > 1 the node and its subscribers
wake up ``chunk`` times less often. It ends with the run: no sample past the final state's stamp
(``duration``), so a bag's span is the simulated span.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from servo_sil import interfaces
from servo_sil.ros.cdr import decode_clock
from servo_sil.ros.graph_node import GraphNode
from servo_sil.ros.graph_settings import NODE_SETTINGS
from servo_sil.ros.hot_loop import HotInput, HotLoop
from servo_sil.ros.messages import (
    CLOCK_QOS,
    SampleClock,
    reference_bytes,
    reference_qos,
)
from servo_sil.ros.node_support import (
    CountedPublisher,
    ParameterGuard,
    declare_control_period,
    declare_graph_settings,
    declare_simulation_setting,
    run_nodes,
)
from servo_sim.reference import reference
from servo_sim.simulation import sample_count, sample_time


def _at_once(task: Callable[[], None]) -> None:
    task()


def _no_time(_stamp_ns: int) -> None:
    """No loop sets the node's time (yet)."""


class ReferenceNode(GraphNode):
    """Publishes reference samples up to ``lookahead`` samples past the latest ``/clock``."""

    def __init__(self, **options: Any) -> None:
        super().__init__(interfaces.REFERENCE_NODE, **options)
        guard = ParameterGuard(self)
        self.control_period = declare_control_period(self, guard)
        duration = declare_simulation_setting(self, guard, "duration")
        graph = declare_graph_settings(self, guard, *NODE_SETTINGS["reference"])
        self.lookahead: int = graph["lookahead"]
        self.chunk: int = graph["chunk"]
        self.clock = SampleClock(self.control_period)
        #: Step of the final state the simulator publishes: the reference stops there.
        self.final_step = sample_count(duration, self.control_period)
        self.publisher = CountedPublisher(
            self, JointTrajectory, interfaces.REFERENCE_TOPIC, reference_qos(self.chunk)
        )
        self.next_step = 0
        self._defer: Callable[[Callable[[], None]], None] = _at_once
        self._set_time: Callable[[int], None] = _no_time
        self.publish_until(self.lookahead)
        #: /clock as raw CDR, served by the process's HotLoop.
        self.hot_inputs = [
            HotInput(self, Clock, interfaces.GRAPH_CLOCK_TOPIC, CLOCK_QOS, self._on_clock),
        ]

    def publish_until(self, last_step: int) -> None:
        """Publish, in messages of ``chunk`` samples, every sample up to ``last_step`` at least."""
        last_step = min(last_step, self.final_step)
        while self.next_step <= last_step:
            steps = range(self.next_step, min(self.next_step + self.chunk, self.final_step + 1))
            samples = [
                (self.clock.stamp_ns(k), reference(sample_time(k, self.control_period)))
                for k in steps
            ]
            self.publisher.publish(reference_bytes(samples, self.clock.period_ns))
            self.next_step = steps.stop

    def bind_loop(self, loop: HotLoop) -> None:
        """Publish when the loop runs its deferred tasks (HotLoop.defer: after the command is
        in): in one process a chunk computed and published first would delay the command."""
        self._defer = loop.defer
        self._set_time = loop.time.set

    def _on_clock(self, data: bytes) -> None:
        stamp = decode_clock(data)
        self._set_time(stamp)
        self._defer(partial(self.publish_until, self.clock.step_of(stamp) + self.lookahead))


def main(args: list[str] | None = None) -> int:
    """Console script ``reference_generator``."""
    return run_nodes([ReferenceNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
