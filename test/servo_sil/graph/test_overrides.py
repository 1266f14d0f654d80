"""``--set``: unknown names, wrong types, bad values are errors; settings record what is applied."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from servo_sil.cli import main
from servo_sil.errors import SilError
from servo_sil.graph.overrides import LAUNCHER_MANAGED, parse_overrides, settable_parameters
from servo_sil.graph.prepare import run_settings, write_launch_parameters
from servo_sil.graph.spec import GraphRun, resolve


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("inertia=abc", "inertia wants a number (double), got 'abc'"),
        ("clock_divider=2.5", "clock_divider wants a whole number (integer), got '2.5'"),
        ("clock_divider=true", "clock_divider wants a whole number (integer)"),
        ("nonexistent=1", "no node of the graph has a parameter 'nonexistent'"),
        ("inerta=0.3", "nearest: inertia"),
        ("swiching_gain=2", "nearest: switching_gain"),
        ("inertia=-0.2", "inertia must be > 0 kg m^2, got -0.2"),
        ("inertia=.nan", "inertia must be finite"),
        ("clock_mode=realtime", "use --clock"),
        ("inertia", "expected PARAM=VALUE"),
        ("inertia=", "expected PARAM=VALUE"),
    ],
)
def test_bad_overrides_are_errors(item: str, message: str) -> None:
    with pytest.raises(SilError, match=None) as caught:
        parse_overrides([item])
    assert message in str(caught.value)


def test_good_overrides_have_the_parameter_type() -> None:
    values = parse_overrides(["inertia=1", "clock_divider=5", "command_timeout=2e-2"])
    assert values == {"inertia": 1.0, "clock_divider": 5, "command_timeout": 0.02}
    assert isinstance(values["inertia"], float) and isinstance(values["clock_divider"], int)


@pytest.mark.parametrize("item", ["inertia=abc", "clock_divider=2.5", "nonexistent=1"])
def test_the_run_command_refuses_before_starting(
    item: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    assert main(["run", "--no-bag", "--set", item]) == 2
    err = capsys.readouterr().err
    assert err.startswith("servo-sil run: error: --set") and "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_settings_record_the_applied_values(tmp_path: Path) -> None:
    run = GraphRun(
        overrides={"inertia": 1, "control_period": 0.002, "substep": 0.001, "clock_divider": 5},
        clock_mode="realtime",
        runs_root=tmp_path,
        bags_root=tmp_path,
    )
    spec = resolve(run)
    settings = run_settings(spec, 7)
    recorded = settings["spec"]
    assert recorded["loop"]["plant"]["inertia"] == 1.0
    assert recorded["loop"]["simulation"]["control_period"] == settings["control_period"] == 0.002
    assert recorded["graph"]["clock_divider"] == 5
    assert recorded["graph"]["state_queue_depth"] == 1  # realtime runs answer the newest state
    assert recorded["overrides"] == {
        "inertia": 1.0,
        "control_period": 0.002,
        "substep": 0.001,
        "clock_divider": 5,
    }
    launch_params = write_launch_parameters(spec, settings, tmp_path / "launch_params.yaml")
    sections = yaml.safe_load(launch_params.read_text())
    assert sections["/servo_simulator"]["ros__parameters"]["inertia"] == 1.0
    assert sections["/servo_simulator"]["ros__parameters"]["clock_divider"] == 5
    controller = sections["/asmc_controller"]["ros__parameters"]
    assert controller["control_period"] == 0.002 and controller["state_queue_depth"] == 1
    assert "inertia" not in controller and "clock_divider" not in controller  # not its own
    assert json.loads(json.dumps(settings)) == settings


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_the_catalogue_is_what_the_nodes_declare() -> None:
    """Every parameter a graph node declares is settable or managed by the launcher."""
    import rclpy

    from servo_control.nodes.base import ControllerNode
    from servo_control.registry import CONTROLLERS
    from servo_sim.nodes.reference import ReferenceNode
    from servo_sim.nodes.simulator import ServoSimulatorNode

    rclpy.init(args=[])
    try:
        nodes = [ServoSimulatorNode(), ReferenceNode()]
        nodes += [ControllerNode(name) for name in CONTROLLERS]
        declared = {name for node in nodes for name in node._parameters}
        for node in nodes:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    builtin = {"use_sim_time", "start_type_description_service"}
    known = set(settable_parameters()) | set(LAUNCHER_MANAGED)
    assert declared - builtin <= known, sorted(declared - builtin - known)
    assert set(settable_parameters()) <= declared, sorted(set(settable_parameters()) - declared)


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("clock_divider=0", "--set clock_divider=0: clock_divider must be >= 1 periods, got 0"),
        ("lookahead=6000", "lookahead must lie in [1, 5000] samples, got 6000"),
        ("lockstep_timeout=-1", "lockstep_timeout must be >= 0 s, got -1"),
        ("lockstep_timeout=abc", "lockstep_timeout wants a number (double), got 'abc'"),
    ],
)
def test_graph_settings_are_checked_against_their_specs(item: str, message: str) -> None:
    with pytest.raises(SilError) as caught:
        parse_overrides([item])
    assert message in str(caught.value)
    assert settable_parameters()["clock_divider"].kind is int


FLOAT_NAMES = sorted(n for n, e in settable_parameters().items() if e.kind is float)
INT_NAMES = sorted(n for n, e in settable_parameters().items() if e.kind is int)


@given(
    name=st.sampled_from(FLOAT_NAMES),
    value=st.floats(allow_nan=False, allow_infinity=False),
    spelling=st.sampled_from(["r", "e", "E", "g", ".17g"]),
)
def test_set_reads_a_number_in_any_spelling_or_refuses_it_by_its_spec(
    name: str, value: float, spelling: str
) -> None:
    text = repr(value) if spelling == "r" else format(value, spelling)
    try:
        parsed = parse_overrides([f"{name}={text}"])
    except SilError as error:
        message = str(error)
        assert "\n" not in message and f"--set {name}={text}: " in message
        assert "wants a number" not in message  # refused by the spec's range, not as text
        return
    assert parsed == {name: float(text)}


@given(name=st.sampled_from(INT_NAMES), value=st.integers(-(10**9), 10**9))
def test_set_keeps_integers_integers(name: str, value: int) -> None:
    try:
        parsed = parse_overrides([f"{name}={value}"])
    except SilError as error:
        assert "\n" not in str(error) and "wants a whole number" not in str(error)
        return
    assert parsed == {name: value} and isinstance(parsed[name], int)


@given(item=st.text(max_size=40))
def test_set_refuses_any_bad_text_with_one_line(item: str) -> None:
    try:
        parse_overrides([item])
    except SilError as error:
        assert "\n" not in str(error) or "\n" in item
