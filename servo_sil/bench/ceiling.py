"""The ceiling of a composed lockstep step: the graph's messages, in one Python thread, and no more.

The smallest program that does the rclpy work of one step of ``servo-sil run --layout composed``:
three nodes in one context (a plant, a controller, a reference), the graph's streams as raw CDR
through the same QoS (state and command every step; ``/clock``, a reference chunk, an
applied-torque chunk and an internals chunk every ``chunk`` steps), each message taken at once by
the node it is for (in one process Fast DDS delivers inside ``publish``), an RK4 plant with
Stribeck friction and a sliding-mode law written inline, the nodes' parameter services probed by
a take every 5 ms, and with ``--recorder joined`` a reader on every topic whose messages go to an
MCAP file through the project's lean writer (:mod:`servo_sil.bag.mcap_writer`). No multiplexer,
no trace, no statistics: what is left of a step here is what rclpy and the MCAP format cost.

``python -m servo_sil.bench.ceiling --steps 20000 --recorder joined [--budget]`` prints one JSON
line: steps, wall and CPU seconds, real-time factor, us per step, and with ``--budget`` the
microseconds per step of each category (wait, take, publish, law, plant, recorder, services, the
rest), timed around each call as the project's budget times them (:mod:`servo_sil.ros.budget`).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

TS = 1e-3
PERIOD_NS = 1_000_000
LOOK_PERIOD = 0.005
NAME = "servo_joint"


def state_codec() -> tuple[Callable[..., bytes], Callable[[bytes], tuple[float, float, float]]]:
    """Encode and decode of the state: one ``struct`` call each (the project's layout codec)."""
    from servo_sil.ros.cdr import JointStateLayout

    layout = JointStateLayout("", [NAME], 1, 1, 1)
    encode, decode = layout.scalar_codec()
    return encode, lambda data: decode(data)[1:]  # type: ignore[index]


def command_codec(frame_id: str) -> tuple[Callable[..., bytes], Callable[[bytes], float]]:
    from servo_sil.ros.cdr import JointStateLayout

    encode, decode = JointStateLayout(frame_id, [NAME], 0, 0, 1).scalar_codec()
    return encode, lambda data: decode(data)[1]  # type: ignore[index]


def chunk_encoder(names: list[str], positions: int, velocities: int, accelerations: int,
                  efforts: int, points: int) -> Callable[[int, list[float]], bytes]:  # fmt: skip
    from servo_sil.ros.cdr import TrajectoryLayout

    layout = TrajectoryLayout(
        "", names, [i * PERIOD_NS for i in range(points)], positions=positions,
        velocities=velocities, accelerations=accelerations, efforts=efforts,
    )  # fmt: skip
    return layout.encode


def plant(x: float, v: float, u: float, substeps: int = 1) -> tuple[float, float]:
    """``substeps`` RK4 steps over Ts (the graph takes one, the reference probe four) of the
    servo with Coulomb, Stribeck, viscous friction and a load (Table 1's orders of magnitude)."""
    inertia, coulomb, stiction, stribeck, viscous, load = 0.2, 16.7, 19.0, 0.01, 0.4, 2.0

    def acceleration(velocity: float) -> float:
        sign = (velocity > 0.0) - (velocity < 0.0)
        ratio = velocity / stribeck
        weight = math.exp(-min(ratio * ratio, 700.0))
        friction = (stiction * weight + coulomb * (1.0 - weight) + viscous * abs(velocity)) * sign
        return (u - friction - load) / inertia

    h = TS / substeps
    for _ in range(substeps):
        k1x, k1v = v, acceleration(v)
        k2x, k2v = v + 0.5 * h * k1v, acceleration(v + 0.5 * h * k1v)
        k3x, k3v = v + 0.5 * h * k2v, acceleration(v + 0.5 * h * k2v)
        k4x, k4v = v + h * k3v, acceleration(v + h * k3v)
        x, v = (
            x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
        )
    return x, v


def law(x: float, v: float, ref: tuple[float, float, float]) -> tuple[float, ...]:
    """A sliding-mode torque and four internals."""
    e, de = ref[0] - x, ref[1] - v
    s = 30.0 * e + de
    sign = (s > 0.0) - (s < 0.0)
    torque = 0.2 * (ref[2] + 30.0 * de) + 20.0 * sign
    return torque, s, 20.0, 0.0, 0.0, torque - 20.0 * sign


def run(steps: int, recorder: str, chunk: int, budget_on: bool) -> dict[str, Any]:
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from servo_sil.bag.mcap_writer import McapFileWriter
    from servo_sil.ros.budget import StepBudget
    from servo_sil.ros.hot_loop import RequestDesk

    rclpy.init()
    stream = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000,
                        reliability=ReliabilityPolicy.RELIABLE)  # fmt: skip
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
    sim, ctl, ref_node = (
        rclpy.create_node(n) for n in ("ceiling_sim", "ceiling_ctl", "ceiling_ref")
    )
    trajectory = JointTrajectory
    topics = {
        "/ceiling/state": (JointState, stream), "/ceiling/command": (JointState, stream),
        "/ceiling/clock": (Clock, stream), "/ceiling/reference": (trajectory, latched),
        "/ceiling/applied": (trajectory, stream), "/ceiling/internals": (trajectory, stream),
    }  # fmt: skip
    owner = {"/ceiling/state": sim, "/ceiling/command": ctl, "/ceiling/clock": sim,
             "/ceiling/reference": ref_node, "/ceiling/applied": sim,
             "/ceiling/internals": ctl}  # fmt: skip
    publishers = {t: owner[t].create_publisher(c, t, q).handle for t, (c, q) in topics.items()}

    def reader(node: Any, topic: str) -> Any:
        cls, qos = topics[topic]
        with node.handle:
            return _rclpy.Subscription(node.handle, cls, topic, qos.get_c_qos_profile())

    state_sub = reader(ctl, "/ceiling/state")
    reference_sub = reader(ctl, "/ceiling/reference")
    command_sub = reader(sim, "/ceiling/command")
    clock_sub = reader(ref_node, "/ceiling/clock")
    recorded: dict[str, tuple[Any, int]] = {}
    writer = None
    if recorder == "joined":
        out = Path(tempfile.mkdtemp()) / "ceiling.mcap"
        file = open(out, "wb")  # noqa: SIM115 - closed below
        writer = McapFileWriter(file)
        writer.start("ros2", "ceiling")
        schema = writer.add_schema("sensor_msgs/msg/JointState", "ros2msg", b"")
        for topic in topics:
            recorded[topic] = (reader(sim, topic), writer.add_channel(topic, "cdr", schema, {}))
    time.sleep(0.5)  # discovery inside the participant
    desk = RequestDesk([sim, ctl, ref_node])
    budget = StepBudget() if budget_on else None
    wrap = budget.wrap if budget is not None else (lambda _c, f: f)

    encode_state, decode_state = state_codec()
    encode_command, decode_command = command_codec("ceiling_ctl")
    encode_reference = chunk_encoder([NAME], 1, 1, 1, 0, chunk)
    encode_applied = chunk_encoder([NAME], 0, 0, 0, 1, chunk)
    encode_internals = chunk_encoder(
        ["s", "gain", "eta", "in_band", "equivalent"], 5, 0, 0, 0, chunk
    )
    clock_struct = struct.Struct("<4siI")
    stamp_of = struct.Struct("<iI").unpack_from

    publish = {t: wrap("publish", h.publish_raw) for t, h in publishers.items()}
    fresh: list[str] = []  # the topics published since the recorder last took (a route)
    if recorder == "joined":

        def routed(topic: str, call: Callable[[bytes], None]) -> Callable[[bytes], None]:
            def send(data: bytes) -> None:
                call(data)
                fresh.append(topic)

            return send

        publish = {t: routed(t, call) for t, call in publish.items()}
    take = wrap("take", lambda sub, cls: sub.take_message(cls, True))
    advance = wrap("plant", plant)
    control = wrap("law", law)
    serve = wrap("services", desk.serve)
    add = wrap("recorder", writer.add_message) if writer is not None else None
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, sim.context.handle)
    wait = wrap("wait", lambda sub: (ws.clear_entities(), ws.add_subscription(sub), ws.wait(10**9)))

    def receive(sub: Any, cls: type) -> bytes:
        while (got := take(sub, cls)) is None:
            wait(sub)
        return got[0]

    references: dict[int, tuple[float, float, float]] = {}
    applied: list[float] = []
    internals: list[float] = []
    next_reference = 0

    def publish_references(until: int) -> None:
        nonlocal next_reference
        while next_reference <= until:
            values: list[float] = []
            for k in range(next_reference, next_reference + chunk):
                t = k * TS
                w = 2.0 * math.pi * t
                values += (
                    0.5 * math.sin(w),
                    math.pi * math.cos(w),
                    -2.0 * math.pi**2 * math.sin(w),
                )
            publish["/ceiling/reference"](encode_reference(next_reference * PERIOD_NS, values))
            data = receive(reference_sub, JointTrajectory)  # the controller takes it
            for i, k in enumerate(range(next_reference, next_reference + chunk)):
                references[k] = tuple(values[3 * i : 3 * i + 3])  # type: ignore[assignment]
            del data
            next_reference += chunk

    publish_references(2 * chunk)
    fresh.clear()
    if writer is not None:  # what the start published
        for sub, channel in recorded.values():
            while (got := sub.take_message(JointState, True)) is not None:
                writer.add_message(channel, 0, got[0], 0, 0)
    x, v, u = 0.0, 0.0, 0.0
    next_look = 0.0
    if budget is not None:
        budget.start()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        stamp = k * PERIOD_NS
        publish["/ceiling/state"](encode_state(stamp, x, v, u))
        xs, vs, _us = decode_state(receive(state_sub, JointState))  # controller
        sample = control(xs, vs, references.pop(k))
        publish["/ceiling/command"](encode_command(stamp, sample[0]))
        internals.extend(sample[1:])
        u = decode_command(receive(command_sub, JointState))  # plant
        applied.append(u)
        if k % chunk == chunk - 1:
            sec, nanosec = divmod(stamp, 10**9)
            publish["/ceiling/clock"](clock_struct.pack(b"\x00\x01\x00\x00", sec, nanosec))
            receive(clock_sub, Clock)  # the reference node
            publish_references(k + 2 * chunk)
            start = (k - chunk + 1) * PERIOD_NS
            publish["/ceiling/applied"](encode_applied(start, applied))
            publish["/ceiling/internals"](encode_internals(start, internals))
            applied, internals = [], []
        if add is not None:  # the recorder takes what was published this step, no more
            for topic in fresh:
                sub, channel = recorded[topic]
                got = take(sub, JointState)
                data = got[0]
                sec, nanosec = stamp_of(data, 4)  # the bag's log time: the source stamp
                t_ns = sec * 1_000_000_000 + nanosec
                add(channel, t_ns, data, t_ns, 0)
            fresh.clear()
            if writer is not None and writer.pending >= 64 * 1024:
                writer.flush()
        x, v = advance(x, v, u)
        now = time.perf_counter()
        if now >= next_look:
            next_look = now + LOOK_PERIOD
            serve()
    result = measured(steps, recorder, "graph", (wall0, cpu0), budget)
    if writer is not None:
        writer.finish()
        result["recorded"] = writer.message_count
    rclpy.try_shutdown()
    return result


#: The reference probe's exchange: RK4 substeps per step, steps between two looks at services.
PROBE_SUBSTEPS = 4
PROBE_SERVICE_EVERY = 10


def run_probe_exchange(steps: int, recorder: str, budget_on: bool) -> dict[str, Any]:
    """The exchange of the issue's reference probe (``shared/probes/composed.py
    --service-inline``), in this project's code: two nodes, the state and the command only, an
    RK4 plant of four substeps, a sliding-mode law, the ``mcap`` package's writer in the loop
    for ``--recorder joined``, and every ``PROBE_SERVICE_EVERY`` steps a zero-timeout WaitSet
    over the nodes' services, the executor spun once when one is ready."""
    import rclpy
    from mcap.writer import Writer
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from servo_sil.ros.budget import StepBudget

    rclpy.init()
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE
    )
    sim, ctl = rclpy.create_node("probe_sim"), rclpy.create_node("probe_ctl")
    state_pub = sim.create_publisher(JointState, "/probe/state", qos).handle
    command_pub = ctl.create_publisher(JointState, "/probe/command", qos).handle

    def reader(node: Any, topic: str) -> Any:
        with node.handle:
            return _rclpy.Subscription(node.handle, JointState, topic, qos.get_c_qos_profile())

    state_sub, command_sub = reader(ctl, "/probe/state"), reader(sim, "/probe/command")
    joined: list[tuple[Any, int]] = []
    writer = None
    if recorder == "joined":
        file = open(Path(tempfile.mkdtemp()) / "probe.mcap", "wb")  # noqa: SIM115 - closed below
        writer = Writer(file)
        writer.start("ros2", "probe")
        schema = writer.register_schema("sensor_msgs/msg/JointState", "ros2msg", b"")
        for topic in ("/probe/state", "/probe/command"):
            joined.append((reader(sim, topic), writer.register_channel(topic, "cdr", schema)))
    executor = SingleThreadedExecutor()
    executor.add_node(sim)
    executor.add_node(ctl)
    services = [srv.handle for node in (sim, ctl) for srv in node.services]
    look = _rclpy.WaitSet(0, 0, 0, 0, len(services), 0, sim.context.handle)
    wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, sim.context.handle)
    time.sleep(0.5)
    budget = StepBudget() if budget_on else None
    wrap = budget.wrap if budget is not None else (lambda _c, f: f)
    encode_state, decode_state = state_codec()
    encode_command, decode_command = command_codec("probe_ctl")
    take = wrap("take", lambda sub: sub.take_message(JointState, True))
    publish_state, publish_command = (
        wrap("publish", state_pub.publish_raw),
        wrap("publish", command_pub.publish_raw),
    )
    advance, control = wrap("plant", plant), wrap("law", law)
    add = wrap("recorder", writer.add_message) if writer is not None else None

    def wait(sub: Any) -> None:
        wait_set.clear_entities()
        wait_set.add_subscription(sub)
        wait_set.wait(10**9)

    wait = wrap("wait", wait)

    def serve() -> None:
        look.clear_entities()
        for handle in services:
            look.add_service(handle)
        look.wait(0)
        if look.get_ready_entities("service"):
            executor.spin_once(timeout_sec=0)

    serve = wrap("services", serve)

    def receive(sub: Any) -> bytes:
        while (got := take(sub)) is None:
            wait(sub)
        return got[0]

    x = v = u = 0.0
    recorded = 0
    if budget is not None:
        budget.start()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        publish_state(encode_state(k * PERIOD_NS, x, v, u))
        xs, vs, _ = decode_state(receive(state_sub))
        t = k * TS
        w = 2.0 * math.pi * t
        ref = (0.5 * math.sin(w), math.pi * math.cos(w), -2.0 * math.pi**2 * math.sin(w))
        publish_command(encode_command(k * PERIOD_NS, control(xs, vs, ref)[0]))
        u = decode_command(receive(command_sub))
        x, v = advance(x, v, u, PROBE_SUBSTEPS)
        if k % PROBE_SERVICE_EVERY == 0:
            serve()
        if add is not None:
            for sub, channel in joined:
                while (got := take(sub)) is not None:
                    add(channel, recorded, got[0], recorded, 0)
                    recorded += 1
    result = measured(steps, recorder, "probe", (wall0, cpu0), budget)
    if writer is not None:
        writer.finish()
        file.close()
        result["recorded"] = recorded
    rclpy.try_shutdown()
    return result


def measured(
    steps: int, recorder: str, exchange: str, start: tuple[float, float], budget: Any
) -> dict[str, Any]:
    """The figures of a run of ``exchange`` that started at ``start`` (``perf_counter``,
    ``process_time``): :func:`timing`, and the step budget's when there is one (a
    :class:`servo_sil.ros.budget.StepBudget`, stopped here, or ``None``)."""
    wall, cpu = time.perf_counter() - start[0], time.process_time() - start[1]
    result = timing(steps, recorder, wall, cpu)
    result["exchange"] = exchange
    if budget is not None:
        budget.stop(steps)
        result["budget_us"] = {k: round(value, 2) for k, value in budget.per_step_us().items()}
    return result


def timing(steps: int, recorder: str, wall: float, cpu: float) -> dict[str, Any]:
    """The figures of one run of an exchange."""
    return {
        "steps": steps,
        "recorder": recorder,
        "wall_s": round(wall, 4),
        "cpu_s": round(cpu, 4),
        "rtf": round(steps * TS / wall, 2),
        "us_per_step": round(1e6 * wall / steps, 2),
        "cpu_us_per_step": round(1e6 * cpu / steps, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m servo_sil.bench.ceiling")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--recorder", choices=("none", "joined"), default="none")
    parser.add_argument("--chunk", type=int, default=10, help="samples per chunked message")
    parser.add_argument("--budget", action="store_true", help="time each category of a step")
    parser.add_argument(
        "--exchange",
        choices=("graph", "probe"),
        default="graph",
        help="graph: this graph's messages and work (default); probe: the reference probe's",
    )
    args = parser.parse_args(argv)
    from servo_sil.ros.node_support import ensure_localhost_discovery

    ensure_localhost_discovery()
    if args.exchange == "probe":
        result = run_probe_exchange(args.steps, args.recorder, args.budget)
    else:
        result = run(args.steps, args.recorder, args.chunk, args.budget)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
