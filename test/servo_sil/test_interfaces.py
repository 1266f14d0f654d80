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
    assert interfaces.command_topic("asmc") == "servo/asmc/effort_command"
    assert interfaces.internals_topic("dsmc").startswith("servo/dsmc/")
    assert interfaces.command_topic("smc") != interfaces.internals_topic("smc")


def test_graph_topics_are_relative_and_the_ros_globals_absolute() -> None:
    ros_globals = {"CLOCK_TOPIC", "DIAGNOSTICS_TOPIC"}
    graph = [
        v for k, v in vars(interfaces).items() if k.endswith("_TOPIC") and k not in ros_globals
    ]
    assert len(graph) >= 5  # clock, joint states, reference, applied effort, parameter changes
    relative = [*graph, interfaces.command_topic("smc"), interfaces.internals_topic("smc")]
    assert not any(t.startswith("/") for t in relative)
    assert interfaces.CLOCK_TOPIC == "/clock" and interfaces.DIAGNOSTICS_TOPIC == "/diagnostics"


def test_graph_and_run_topics() -> None:
    topics = interfaces.graph_topics(["smc", "asmc"])
    assert len(topics) == 4 + 2 * 2
    assert topics["/joint_states"] == "sensor_msgs/msg/JointState"
    assert topics["/clock"] == interfaces.CLOCK_TYPE
    assert topics["/servo/asmc/effort_command"] == interfaces.COMMAND_TYPE
    run = interfaces.run_topics(("smc",))
    assert set(run) - set(interfaces.graph_topics(("smc",))) == {"/servo/parameter_changes"}
    assert all(t.startswith("/") for t in run) and all("/msg/" in v for v in run.values())


def test_names_under_a_namespace() -> None:
    names = interfaces.GraphNames("/robot1")
    assert names.joint_states == "/robot1/joint_states"
    assert names.clock == "/robot1/clock"
    assert names.command("dsmc") == "/robot1/servo/dsmc/effort_command"
    assert names.node("servo_simulator") == "/robot1/servo_simulator"
    assert names.topic("/diagnostics") == "/diagnostics"
    assert set(names.run_topics(["smc"])) == {
        "/robot1/" + t.lstrip("/") for t in interfaces.run_topics(["smc"])
    }
    assert names.relative("/robot1/servo/reference") == "servo/reference"
    assert names.relative("/servo/reference") is None
    assert names.controller_of("/robot1/servo/smc/internals") == "smc"
    assert names.controller_of("/servo/smc/internals") is None
    assert names.controller_of("/robot1/servo/smc/other") is None
    assert names.topic_type("/robot1/servo/smc/effort_command") == interfaces.COMMAND_TYPE
    assert names.topic_type("/robot1/joint_states") == interfaces.JOINT_STATE_TYPE
    assert names.topic_type("/joint_states") is None
    assert interfaces.GraphNames().topic_type("/servo/asmc/internals") == interfaces.INTERNALS_TYPE


@pytest.mark.parametrize(
    ("text", "namespace"),
    [("", ""), ("/", ""), ("robot1", "/robot1"), ("/lab/servo_2", "/lab/servo_2"), ("_a", "/_a")],
)
def test_namespaces_are_normalised(text: str, namespace: str) -> None:
    assert interfaces.check_namespace(text) == namespace


@pytest.mark.parametrize("text", ["/robot1/", "//a", "/1robot", "/a-b", "/a b", "/a//b"])
def test_bad_namespaces_are_refused_saying_what_a_namespace_holds(text: str) -> None:
    with pytest.raises(ValueError, match="letters, digits and '_'"):
        interfaces.check_namespace(text)


def test_the_graph_of_a_recording_is_found_by_its_topics() -> None:
    root = interfaces.run_topics(["asmc"])
    assert interfaces.GraphNames.of_topics(root).namespace == ""
    robot = interfaces.run_topics(["asmc"], "/robot1")
    assert interfaces.GraphNames.of_topics([*robot, "/rosout"]).namespace == "/robot1"
    assert interfaces.GraphNames.of_topics(root, "/lab").namespace == "/lab"  # the settings say
    with pytest.raises(ValueError, match="several namespaces: /, /robot1"):
        interfaces.GraphNames.of_topics([*root, *robot])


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
    nodes = [v for k, v in vars(interfaces).items() if k.endswith("_NODE")]
    assert interfaces.SIMULATOR_NODE in nodes and len(nodes) >= 5
    nodes.append(interfaces.COMPOSED_PROCESS)
    assert len(set(nodes)) == len(nodes)
    assert set(interfaces.CLOCK_MODES) == {"lockstep", "realtime"}
    assert set(interfaces.LAYOUTS) == {"composed", "separate"}
