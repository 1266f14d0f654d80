"""The graph settings' specs: the table against config/graph.yaml, ranges, types, the nodes' use."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from servo_sil.ros.graph_settings import (
    MAX_LOOKAHEAD,
    GraphSettings,
    checked_graph_values,
    graph_defaults,
    graph_specs,
    table_problems,
)
from servo_sim.parameters import CONFIG_DIR_ENV, ParameterError, specs_of

REPO_CONFIG = Path(__file__).resolve().parents[3] / "config"


def graph_yaml() -> dict[str, Any]:
    document = yaml.safe_load((REPO_CONFIG / "graph.yaml").read_text())
    return dict(document["/**"]["ros__parameters"])


def test_every_setting_of_graph_yaml_has_a_spec_and_every_spec_a_value() -> None:
    values = graph_yaml()
    assert table_problems(values) == []
    assert list(graph_specs()) == list(values)  # the table in the file's order


def test_the_defaults_are_the_file_values_with_the_spec_types() -> None:
    values = graph_yaml()
    defaults = graph_defaults()
    assert defaults == values
    for name, spec in graph_specs().items():
        assert type(defaults[name]) is spec.kind, name


def test_a_spec_without_a_value_is_an_error() -> None:
    values = graph_yaml()
    del values["lookahead"]
    with pytest.raises(ParameterError, match=r"no value for the graph setting\(s\) lookahead"):
        checked_graph_values(values)


def test_a_value_without_a_spec_is_an_error() -> None:
    values = {**graph_yaml(), "clock_dividr": 3}
    with pytest.raises(ParameterError, match=r"clock_dividr has no spec in .*graph_settings"):
        checked_graph_values(values)


def test_a_graph_yaml_without_a_setting_is_refused_when_loaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "config"
    shutil.copytree(REPO_CONFIG, folder)
    text = (folder / "graph.yaml").read_text()
    (folder / "graph.yaml").write_text(
        text.replace("    stream_chunk: 10", "    stream_chunk_: 10")
    )
    monkeypatch.setenv(CONFIG_DIR_ENV, str(folder))
    with pytest.raises(ParameterError) as caught:
        graph_defaults()
    assert "no value for the graph setting(s) stream_chunk" in str(caught.value)
    assert "stream_chunk_ has no spec" in str(caught.value)


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("clock_divider", 0, "clock_divider must be >= 1 periods, got 0"),
        ("clock_divider", 2.5, "clock_divider must be a whole number (periods), got 2.5"),
        ("clock_divider", 2.0, "clock_divider must be a whole number (periods), got 2.0"),
        ("clock_divider", True, "clock_divider must be a whole number (periods), got True"),
        ("stream_chunk", -1, "stream_chunk must be >= 1 samples, got -1"),
        ("state_queue_depth", "deep", "state_queue_depth must be a whole number (states)"),
        ("lookahead", MAX_LOOKAHEAD + 1, f"lookahead must lie in [1, {MAX_LOOKAHEAD}] samples"),
        ("lookahead", 0, f"lookahead must lie in [1, {MAX_LOOKAHEAD}] samples, got 0"),
        ("chunk", 51, "chunk must lie in [1, lookahead = 50], got 51"),
        ("realtime_priority", 100, "realtime_priority must lie in [0, 99] 1, got 100"),
        ("lockstep_timeout", -0.5, "lockstep_timeout must be >= 0 s, got -0.5"),
        ("lockstep_timeout", math.nan, "lockstep_timeout must be finite"),
        ("first_command_timeout", "long", "first_command_timeout must be a number (s)"),
        ("startup_timeout", math.inf, "startup_timeout must be finite"),
    ],
)
def test_bad_values_are_refused_with_the_spec_message(name: str, value: Any, message: str) -> None:
    with pytest.raises(ParameterError) as caught:
        checked_graph_values({**graph_yaml(), name: value})
    assert message in str(caught.value)
    assert str(caught.value).startswith("config/graph.yaml: ")


def test_in_range_values_keep_their_type() -> None:
    values = checked_graph_values({**graph_yaml(), "clock_divider": 1, "lockstep_timeout": 2})
    assert values["clock_divider"] == 1 and type(values["clock_divider"]) is int
    assert values["lockstep_timeout"] == 2.0 and type(values["lockstep_timeout"]) is float


def test_graph_defaults_apply_only_the_overrides_of_graph_settings() -> None:
    values = graph_defaults({"clock_divider": 5, "inertia": 1.0})
    assert values["clock_divider"] == 5 and "inertia" not in values
    with pytest.raises(ParameterError, match="clock_divider must be >= 1"):
        graph_defaults({"clock_divider": 0})


def test_read_only_settings_say_why() -> None:
    writable = {s.name for s in specs_of(GraphSettings) if not s.read_only}
    assert writable == {"first_command_timeout", "lockstep_timeout"}
    for spec in graph_specs().values():
        assert spec.description and spec.unit


# -- the nodes declare them through one path ---------------------------------------------------


def _nodes() -> dict[str, Callable[[], Any]]:
    from servo_control.nodes.base import ControllerNode
    from servo_sim.nodes.reference import ReferenceNode
    from servo_sim.nodes.simulator import ServoSimulatorNode

    return {
        "simulator": ServoSimulatorNode,
        "reference": ReferenceNode,
        "controller": lambda: ControllerNode("dsmc"),
    }


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_the_nodes_declare_the_graph_settings_from_their_specs() -> None:
    import rclpy
    from rclpy.parameter import Parameter

    rclpy.init(args=[])
    try:
        nodes = [make() for make in _nodes().values()]
        specs = graph_specs()
        used: set[str] = set()
        for node in nodes:
            for name in set(node._parameters) & set(specs):
                used.add(name)
                spec = specs[name]
                descriptor = node.describe_parameter(name)
                assert descriptor.read_only == spec.read_only, name
                assert descriptor.description.startswith(spec.description), name
                wanted = Parameter.Type.INTEGER if spec.integer else Parameter.Type.DOUBLE
                assert node.get_parameter(name).type_ == wanted, name
                if spec.integer and math.isfinite(spec.maximum):
                    (bounds,) = descriptor.integer_range
                    assert (bounds.from_value, bounds.to_value) == (spec.minimum, spec.maximum)
            control_period = node.describe_parameter("control_period")
            assert control_period.read_only
        for node in nodes:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    # Every setting of the table is used by a node (realtime_priority: the simulator records it).
    assert used == set(specs)


@pytest.mark.ros
@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("node", "override", "message"),
    [
        ("simulator", "clock_divider:=0", "clock_divider must be >= 1 periods, got 0"),
        ("simulator", "stream_chunk:=0", "stream_chunk must be >= 1 samples, got 0"),
        ("controller", "stream_chunk:=0", "stream_chunk must be >= 1 samples, got 0"),
        ("controller", "state_queue_depth:=0", "state_queue_depth must be >= 1 states, got 0"),
        ("reference", "chunk:=60", "chunk must lie in [1, lookahead = 50], got 60"),
        ("controller", "chunk:=60", "chunk must lie in [1, lookahead = 50], got 60"),
        ("reference", "lookahead:=0", "lookahead"),
        ("simulator", "lockstep_timeout:=-1.0", "lockstep_timeout must be >= 0 s, got -1"),
    ],
)
def test_a_node_refuses_a_bad_graph_setting_at_start_up(
    node: str, override: str, message: str
) -> None:
    import rclpy

    from servo_sil.ros.node_support import NodeStartupError

    rclpy.init(args=["--ros-args", "-p", override])
    try:
        with pytest.raises(NodeStartupError) as caught:
            _nodes()[node]()
        assert message in str(caught.value)
    finally:
        rclpy.try_shutdown()


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_a_writable_setting_is_checked_at_runtime_too() -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from servo_sim.nodes.simulator import ServoSimulatorNode

    rclpy.init(args=[])
    try:
        node = ServoSimulatorNode()
        (refused,) = node.set_parameters([Parameter("lockstep_timeout", value=-0.1)])
        assert not refused.successful and "lockstep_timeout must be >= 0 s" in refused.reason
        (accepted,) = node.set_parameters([Parameter("lockstep_timeout", value=0.25)])
        assert accepted.successful and node.lockstep_timeout == 0.25
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
