"""``servo-sil topic``: formatting and rates offline, then list/info/echo/hz against a live graph.

The live tests share one publisher process (``topic_publisher.py``: JointState at 200 Hz whose
header stamps advance 1 ms per message, a transient-local JointTrajectory published once, a
subscriber) on a domain of their own; the commands run in-process through ``servo_sil.cli.main``,
each with its own rclpy context.
"""

from __future__ import annotations

import importlib.util
import random
import re
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from servo_sil.errors import SilError
from servo_sil.ros.qos import Asked
from servo_sil.topic_tools.fields import (
    check_field_path,
    message_class,
    parse_field_path,
    select_field,
)
from servo_sil.topic_tools.formatting import (
    FormatOptions,
    message_to_csv,
    message_to_yaml,
    value_to_text,
)
from servo_sil.topic_tools.rates import RateMeter
from servo_sil.topic_tools.session import compatible_qos

HERE = Path(__file__).resolve().parent
PUBLISHER = HERE / "topic_publisher.py"
_spec = importlib.util.spec_from_file_location("topic_publisher", PUBLISHER)
assert _spec is not None and _spec.loader is not None
pub = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pub)  # its names and values, without running it

RATE = 200.0


def joint_state(position: list[float] | None = None):  # -> JointState
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec = 3
    msg.header.stamp.nanosec = 500
    msg.header.frame_id = "base"
    msg.name = ["servo_joint"]
    msg.position = [0.25] if position is None else position
    msg.velocity = [-1.5]
    return msg


# ---------------------------------------------------------------------------------------------
# Offline: formatting, fields, rates, QoS choice


def test_yaml_is_ros2_echo_format() -> None:
    assert message_to_yaml(joint_state()) == (
        "header:\n  stamp:\n    sec: 3\n    nanosec: 500\n  frame_id: base\n"
        "name:\n- servo_joint\nposition:\n- 0.25\nvelocity:\n- -1.5\neffort: []\n"
    )


def test_yaml_truncates_and_abbreviates() -> None:
    msg = joint_state(position=[1.0, 2.0, 3.0])
    short = yaml.safe_load(message_to_yaml(msg, FormatOptions(truncate_length=2)))
    assert short["position"] == [1.0, 2.0, "..."]
    no_arr = message_to_yaml(msg, FormatOptions(no_arr=True, no_str=True))
    assert "position: '<sequence type: double, length: 3>'" in no_arr
    assert "frame_id: '<string length: <4>>'" in no_arr


def test_csv_lists_leaves_in_order() -> None:
    assert (
        message_to_csv(joint_state(position=[1.0, 2.0])) == "3,500,base,servo_joint,1.0,2.0,-1.5,"
    )


def test_field_paths() -> None:
    cls = message_class("sensor_msgs/msg/JointState")
    steps = parse_field_path("header.stamp.sec")
    check_field_path(cls, steps)
    assert select_field(joint_state(), steps) == 3
    assert value_to_text(select_field(joint_state(), parse_field_path("position[0]"))) == "0.25\n"
    trajectory = message_class("trajectory_msgs/JointTrajectory")
    check_field_path(trajectory, parse_field_path("points[0].time_from_start.nanosec"))
    with pytest.raises(SilError, match="has no field 'stampp'; its fields: stamp, frame_id"):
        check_field_path(cls, parse_field_path("header.stampp"))
    with pytest.raises(SilError, match="not an array"):
        check_field_path(cls, parse_field_path("header[0]"))
    with pytest.raises(SilError, match="index out of range"):
        select_field(joint_state(), parse_field_path("position[5]"))
    with pytest.raises(SilError, match="invalid --field"):
        parse_field_path("position[x]")


def test_unknown_message_type_says_what_to_install() -> None:
    with pytest.raises(SilError, match="pip install ros-jazzy-nav-msgs"):
        message_class("nav_msgs/msg/Odometry")
    with pytest.raises(SilError, match="has no message Nope"):
        message_class("sensor_msgs/msg/Nope")


def test_rate_meter_statistics_and_format() -> None:
    meter = RateMeter(window=3)
    t = 0
    for period_ms in (0, 1, 2, 1, 2):  # intervals 1, 2, 1, 2 ms; the window keeps the last 3
        t += period_ms * 1_000_000
        meter.add(t)
    window = meter.window_stats()
    total = meter.total_stats()
    assert window is not None and total is not None
    assert window.window == 3 and window.rate == pytest.approx(1e3 / (5 / 3))
    assert total.window == 4 and total.rate == pytest.approx(1e3 / 1.5)
    assert total.format() == (
        "average rate: 666.667\n\tmin: 0.001s max: 0.002s std dev: 0.00050s window: 4"
    )
    meter.add(0)  # time went back: the window restarts
    assert meter.resets == 1 and meter.window_stats() is None


def test_qos_follows_the_publishers() -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    volatile_best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    profile, warnings = compatible_qos([latched], depth=5)
    assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert warnings == []
    profile, warnings = compatible_qos([latched, volatile_best_effort], depth=5)
    assert profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert profile.durability == DurabilityPolicy.VOLATILE
    assert len(warnings) == 2
    profile, _ = compatible_qos([latched], depth=5, asked=Asked(allow_transient_local=False))
    assert profile.durability == DurabilityPolicy.VOLATILE


# ---------------------------------------------------------------------------------------------
# Live graph


@pytest.fixture(scope="module")
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """The test publisher on a fresh domain; stopped at the end of the module, even on failure."""
    from servo_sil.graph.processes import ProcessGroup, ros_environment

    root = tmp_path_factory.mktemp("topic_graph")
    env = ros_environment(log_dir=root / "ros_log")
    group = ProcessGroup(env, log_dir=root / "logs")
    try:
        publisher = group.start(
            "publisher",
            [sys.executable, str(PUBLISHER), "--rate", str(RATE), "--duration", "120"],
        )
        ready = group.wait_until(lambda: "ready" in publisher.log_tail(), timeout=20)
        assert ready, f"test publisher did not start:\n{publisher.log_tail()}"
        yield {"domain": env["ROS_DOMAIN_ID"], "group": group, "publisher": publisher}
        assert publisher.alive(), f"test publisher died:\n{publisher.log_tail()}"
    finally:
        group.stop_all(grace=3.0)


def cli(graph: dict, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Run ``servo-sil topic ARGV --domain-id D`` in-process; (status, stdout, stderr)."""
    from servo_sil.cli import main

    capsys.readouterr()
    status = main(["topic", *argv, "--domain-id", graph["domain"]])
    out, err = capsys.readouterr()
    return status, out, err


def documents(text: str) -> list[dict]:
    """The YAML documents of ``echo`` output (each ends with ``---``)."""
    assert text.endswith("---\n"), text
    return [yaml.safe_load(part) for part in text.split("---\n")[:-1]]


def echo_first(
    graph: dict, capsys: pytest.CaptureFixture[str], topic: str, *options: str, timeout: float = 10
) -> tuple[int, str, str]:
    """``echo TOPIC --once --timeout T OPTIONS``: (status, stdout, stderr)."""
    return cli(graph, capsys, "echo", topic, "--once", "--timeout", f"{timeout:g}", *options)


def echo_once(graph: dict, capsys: pytest.CaptureFixture[str], topic: str) -> dict:
    """The one message ``echo TOPIC --once`` prints (it must succeed within 10 s)."""
    status, out, _ = echo_first(graph, capsys, topic)
    assert status == 0
    [message] = documents(out)
    return message


@pytest.mark.ros
def test_list_shows_topics_with_types(graph: dict, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = cli(graph, capsys, "list", "-t")
    assert status == 0
    lines = out.splitlines()
    assert f"{pub.STATE_TOPIC} [sensor_msgs/msg/JointState]" in lines
    assert f"{pub.REFERENCE_TOPIC} [trajectory_msgs/msg/JointTrajectory]" in lines
    assert f"{pub.COMMAND_TOPIC} [sensor_msgs/msg/JointState]" in lines
    assert lines == sorted(lines)
    status, out, _ = cli(graph, capsys, "list", "-c")
    assert status == 0 and int(out) == len(lines)


@pytest.mark.ros
def test_info_counts_endpoints_and_shows_qos(
    graph: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out, _ = cli(graph, capsys, "info", pub.REFERENCE_TOPIC, "-v")
    assert status == 0
    assert out.startswith(
        "Type: trajectory_msgs/msg/JointTrajectory\n\nPublisher count: 1\n\n"
        f"Node name: {pub.NODE_NAME}\nNode namespace: /\n"
    )
    assert "Endpoint type: PUBLISHER\n" in out
    assert re.search(r"^GID: ([0-9a-f]{2}\.){15,}[0-9a-f]{2}$", out, re.MULTILINE)
    assert "  Reliability: RELIABLE\n" in out
    assert "  Durability: TRANSIENT_LOCAL\n" in out
    assert "  Lifespan: Infinite\n  Deadline: Infinite\n  Liveliness: AUTOMATIC\n" in out
    assert out.endswith("Subscription count: 0\n\n")

    status, out, _ = cli(graph, capsys, "info", pub.COMMAND_TOPIC)
    assert status == 0
    assert out == ("Type: sensor_msgs/msg/JointState\nPublisher count: 0\nSubscription count: 1\n")


@pytest.mark.ros
def test_echo_once_decodes_the_published_values(
    graph: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    message = echo_once(graph, capsys, pub.STATE_TOPIC)
    assert list(message) == ["header", "name", "position", "velocity", "effort"]
    assert message["header"]["frame_id"] == pub.FRAME
    assert message["name"] == [pub.JOINT]
    assert message["position"] == [pub.POSITION]
    assert message["velocity"] == [pub.VELOCITY]
    assert message["effort"] == [pub.EFFORT]


@pytest.mark.ros
def test_echo_csv_count_and_field(graph: dict, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = cli(
        graph, capsys, "echo", pub.STATE_TOPIC, "-n", "3", "--csv", "--timeout", "10"
    )
    assert status == 0
    rows = [line.split(",") for line in out.splitlines()]
    assert len(rows) == 3
    for row in rows:
        assert row[2:] == [
            pub.FRAME,
            pub.JOINT,
            str(pub.POSITION),
            str(pub.VELOCITY),
            str(pub.EFFORT),
        ]
    stamps = [int(r[0]) * 10**9 + int(r[1]) for r in rows]
    assert stamps == sorted(stamps) and len(set(stamps)) == 3

    status, out, _ = echo_first(
        graph, capsys, pub.REFERENCE_TOPIC, "--field", "points[0].velocities[0]"
    )
    assert status == 0 and out == f"{pub.REFERENCE_VELOCITY}\n---\n"


@pytest.mark.ros
def test_echo_gets_the_transient_local_message(
    graph: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    """Published once at start: only a transient-local subscription still receives it."""
    message = echo_once(graph, capsys, pub.REFERENCE_TOPIC)
    assert message["joint_names"] == [pub.JOINT]
    assert message["points"][0]["positions"] == [pub.REFERENCE_POSITION]
    assert message["points"][0]["time_from_start"] == {"sec": 0, "nanosec": 1_000_000}

    status, out, err = echo_first(
        graph, capsys, pub.REFERENCE_TOPIC, "--qos-durability", "volatile", timeout=1
    )
    assert status == 2 and out == ""
    assert f"received 0 of 1 message(s) on {pub.REFERENCE_TOPIC}" in err


def summary_rate(out: str) -> float:
    summary = out[out.index("summary:") :]
    match = re.search(r"^average rate: ([0-9.]+)$", summary, re.MULTILINE)
    assert match, out
    return float(match.group(1))


@pytest.mark.ros
def test_hz_measures_the_published_rate(graph: dict, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = cli(graph, capsys, "hz", pub.STATE_TOPIC, "--duration", "2.5")
    assert status == 0
    periodic = re.findall(
        r"^average rate: [0-9.]+\n\tmin: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+$",
        out,
        re.MULTILINE,
    )
    assert len(periodic) >= 3, out  # at least 2 per-second reports and the summary
    assert summary_rate(out) == pytest.approx(RATE, rel=0.3)

    # Header stamps advance 1 ms per message: the simulated rate is 1 kHz whatever the wall rate.
    status, out, _ = cli(
        graph, capsys, "hz", pub.STATE_TOPIC, "--duration", "1.2", "--use-header-stamp"
    )
    assert status == 0
    assert summary_rate(out) == pytest.approx(1000.0, rel=0.05)


@pytest.mark.ros
def test_hz_ends_cleanly_on_ctrl_c(graph: dict) -> None:
    group = graph["group"]
    hz = group.start(
        "hz",
        [
            sys.executable,
            "-m",
            "servo_sil",
            "topic",
            "hz",
            pub.STATE_TOPIC,
            "--domain-id",
            graph["domain"],
        ],
    )
    try:
        reported = group.wait_until(
            lambda: "average rate" in hz.log_tail() or not hz.alive(), timeout=15
        )
        assert reported and hz.alive(), hz.log_tail()
        hz.popen.send_signal(signal.SIGINT)
        status = hz.popen.wait(timeout=10)
    finally:
        group.stop(hz, grace=2.0)
    assert status == 0, hz.log_tail()
    assert "summary: " in hz.log_tail() and "Traceback" not in hz.log_tail()


@pytest.mark.ros
def test_missing_topic_is_a_clear_error(graph: dict, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = cli(graph, capsys, "echo", "/no_such_topic", "--once", "--spin-time", "3.5")
    assert status == 2 and out == ""
    assert f"topic /no_such_topic not found on domain {graph['domain']}; topics seen: " in err
    assert pub.STATE_TOPIC in err


@pytest.mark.ros
def test_empty_domain_says_no_graph(capsys: pytest.CaptureFixture[str]) -> None:
    from servo_sil.cli import main

    # Above the 1..101 that fresh_domain_id() hands to graphs, and above the ephemeral ports.
    domain = str(random.randint(223, 232))
    status = main(["topic", "info", "/joint_states", "--domain-id", domain, "--spin-time", "0.5"])
    _, err = capsys.readouterr()
    assert status == 2
    assert f"topic /joint_states not found on domain {domain}; no other node seen" in err


def test_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    from servo_sil.cli import main

    with pytest.raises(SystemExit):
        main(["topic", "hz", "/x", "--duration", "0"])
    assert "expected a positive number" in capsys.readouterr().err
