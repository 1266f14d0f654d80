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

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from servo_sil import interfaces
from servo_sil.ros.cdr import decode_clock
from servo_sil.ros.hot_loop import HotInput
from servo_sil.ros.messages import (
    CLOCK_QOS,
    REFERENCE_QOS,
    SampleClock,
    reference_bytes,
)
from servo_sil.ros.node_support import (
    CountedPublisher,
    NodeStartupError,
    ParameterGuard,
    declare_spec,
    run_nodes,
)
from servo_sim.parameters import SimulationSettings, load_parameters, specs_of
from servo_sim.reference import reference
from servo_sim.simulation import sample_count, sample_time


class ReferenceNode(Node):
    """Publishes reference samples up to ``lookahead`` samples past the latest ``/clock``."""

    def __init__(self, **options: Any) -> None:
        super().__init__(interfaces.REFERENCE_NODE, **options)
        guard = ParameterGuard(self)
        specs = {s.name: s for s in specs_of(SimulationSettings)}
        defaults = load_parameters("simulation")
        self.control_period = declare_spec(
            self, guard, specs["control_period"], defaults["control_period"]
        )
        duration = declare_spec(self, guard, specs["duration"], defaults["duration"])
        graph = load_parameters("graph")
        self.lookahead: int = self.declare_parameter(
            "lookahead", graph["lookahead"],
            ParameterDescriptor(description="samples published ahead of /clock", read_only=True),
        ).value  # fmt: skip
        if self.lookahead < 1 or self.lookahead > REFERENCE_QOS.depth // 2:
            raise NodeStartupError(
                f"lookahead must lie in [1, {REFERENCE_QOS.depth // 2}] samples,"
                f" got {self.lookahead}"
            )
        self.chunk: int = self.declare_parameter(
            "chunk", graph["chunk"],
            ParameterDescriptor(description="samples per message", read_only=True),
        ).value  # fmt: skip
        if not 1 <= self.chunk <= self.lookahead:
            raise NodeStartupError(
                f"chunk must lie in [1, lookahead = {self.lookahead}], got {self.chunk}"
            )
        self.clock = SampleClock(self.control_period)
        #: Step of the final state the simulator publishes: the reference stops there.
        self.final_step = sample_count(duration, self.control_period)
        self.publisher = CountedPublisher(
            self, JointTrajectory, interfaces.REFERENCE_TOPIC, REFERENCE_QOS
        )
        self.next_step = 0
        self.publish_until(self.lookahead)
        #: /clock as raw CDR, served by the process's HotLoop.
        self.hot_inputs = [
            HotInput(self, Clock, interfaces.CLOCK_TOPIC, CLOCK_QOS, self._on_clock),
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

    def _on_clock(self, data: bytes) -> None:
        self.publish_until(self.clock.step_of(decode_clock(data)) + self.lookahead)


def main(args: list[str] | None = None) -> int:
    """Console script ``reference_generator``."""
    return run_nodes([ReferenceNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
