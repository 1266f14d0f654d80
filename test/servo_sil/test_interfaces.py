"""Topic, node and type names of the graph (servo_sil.interfaces), and the stamps module."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from servo_sil import interfaces
from servo_sil.ros.stamps import NANOSECONDS, header_stamp_ns, split_ns, to_ns


def stamp(ns: int) -> SimpleNamespace:
    sec, nanosec = split_ns(ns)
    return SimpleNamespace(sec=sec, nanosec=nanosec)


def test_controller_topics_are_named_after_the_law() -> None:
    assert interfaces.command_topic("asmc") == "/servo/asmc/effort_command"
    assert interfaces.internals_topic("dsmc").startswith("/servo/dsmc/")
    assert interfaces.command_topic("smc") != interfaces.internals_topic("smc")


def test_graph_and_run_topics() -> None:
    topics = interfaces.graph_topics(["smc", "asmc"])
    assert len(topics) == 4 + 2 * 2
    assert topics[interfaces.JOINT_STATE_TOPIC] == "sensor_msgs/msg/JointState"
    assert topics[interfaces.command_topic("asmc")] == interfaces.COMMAND_TYPE
    run = interfaces.run_topics(("smc",))
    assert set(run) - set(interfaces.graph_topics(("smc",))) == {interfaces.PARAMETER_CHANGES_TOPIC}
    assert all(t.startswith("/") for t in run) and all("/msg/" in v for v in run.values())


def test_reference_points_are_stamped_in_nanoseconds() -> None:
    point = SimpleNamespace(
        time_from_start=stamp(2_500_000), positions=[1.0], velocities=[2.0], accelerations=[3.0]
    )
    msg = SimpleNamespace(header=SimpleNamespace(stamp=stamp(7 * NANOSECONDS + 1)), points=[point])
    assert interfaces.reference_points(msg) == [(7 * NANOSECONDS + 1 + 2_500_000, 1.0, 2.0, 3.0)]


@pytest.mark.parametrize("ns", [0, 1, NANOSECONDS - 1, NANOSECONDS, 3 * NANOSECONDS + 17])
def test_stamps_round_trip(ns: int) -> None:
    sec, nanosec = split_ns(ns)
    assert 0 <= nanosec < NANOSECONDS and sec * NANOSECONDS + nanosec == ns
    assert to_ns(stamp(ns)) == ns
    assert header_stamp_ns(SimpleNamespace(header=SimpleNamespace(stamp=stamp(ns)))) == ns


def test_names_are_distinct() -> None:
    nodes = [
        interfaces.SIMULATOR_NODE,
        interfaces.REFERENCE_NODE,
        interfaces.RECORDER_NODE,
        interfaces.PLAYER_NODE,
        interfaces.LIVE_NODE,
        interfaces.COMPOSED_PROCESS,
    ]
    assert len(set(nodes)) == len(nodes)
    assert set(interfaces.CLOCK_MODES) == {"lockstep", "realtime"}
    assert set(interfaces.LAYOUTS) == {"composed", "separate"}
