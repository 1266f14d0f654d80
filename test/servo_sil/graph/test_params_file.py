"""``--params-file``: controller gains in the config/ format, validated like the config files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_control.registry import CONTROLLERS, controller_kind
from servo_sil.cli import main
from servo_sil.graph.params_file import gains_for, read_params_file, write_params_file
from servo_sim.parameters import ParameterError


def test_written_file_reads_back_as_floats(tmp_path: Path) -> None:
    gains = {"dsmc": {"surface_slope": 150.0, "switching_gain": 700.0}, "smc": {"gain_margin": 1.0}}
    path = write_params_file(gains, tmp_path / "sub" / "tuned.yaml", "first line\nsecond line")
    text = path.read_text()
    assert text.startswith("# first line\n# second line\n/dsmc_controller:")
    assert read_params_file(path) == gains


def test_integers_are_read_as_floats_and_a_plain_node_name_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("dsmc_controller:\n  ros__parameters:\n    surface_slope: 20\n")
    assert read_params_file(path) == {"dsmc": {"surface_slope": 20.0}}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "not found"),
        ("a: [1, 2\n", "is not valid YAML"),
        ("[1, 2]\n", "expected sections"),
        ("/**:\n  ros__parameters:\n    surface_slope: 20.0\n", "names no controller node"),
        ("/dsmc_controller:\n  surface_slope: 20.0\n", "no 'ros__parameters'"),
        ("/dsmc_controller:\n  ros__parameters:\n    surface_slop: 20.0\n", "surface_slope"),
        ("/dsmc_controller:\n  ros__parameters:\n    surface_slope: fast\n", "must be a number"),
        ("/dsmc_controller:\n  ros__parameters:\n    reaching_factor: 1.0\n", "below 1"),
        ("/asmc_controller:\n  ros__parameters:\n    band_width: -1.0\n", "band_width must be"),
    ],
)
def test_bad_files_are_refused_with_the_reason(
    tmp_path: Path, text: str | None, message: str
) -> None:
    path = tmp_path / "bad.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ParameterError, match=message) as error:
        read_params_file(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", "--controller", "dsmc", "--duration", "0.1"],
        ["sweep", "--controller", "dsmc", "--samples", "2", "--duration", "0.1"],
        ["run", "--controller", "dsmc", "--no-bag", "--duration", "0.1"],
        ["tune", "--controller", "dsmc", "--quick"],
    ],
)
def test_every_command_refuses_a_bad_file_without_traceback(
    tmp_path: Path, command: list[str], capsys, monkeypatch
) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("/dsmc_controller:\n  ros__parameters:\n    switching_gain: -5.0\n")
    assert main([*command, "--params-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "switching_gain must be > 0" in err and str(bad) in err and "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_simulate_applies_the_file(tmp_path: Path, capsys) -> None:
    path = write_params_file({"dsmc": {"surface_slope": 40.0}}, tmp_path / "p.yaml")
    args = ["simulate", "--controller", "dsmc", "--duration", "0.6", "--json"]
    assert main(args) == 0
    default = capsys.readouterr().out
    assert main([*args, "--params-file", str(path)]) == 0
    tuned = capsys.readouterr().out
    assert default != tuned


@pytest.mark.parametrize(("text", "value"), [("5e3", 5000.0), ("1e3", 1000.0), ("2.5E+2", 250.0)])
def test_yaml_1_2_floats_are_numbers_as_ros_reads_them(tmp_path: Path, text, value) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(f"/dsmc_controller:\n  ros__parameters:\n    switching_gain: {text}\n")
    assert read_params_file(path) == {"dsmc": {"switching_gain": value}}
    path.write_text("/dsmc_controller:\n  ros__parameters:\n    switching_gain: 1e308\n")
    try:
        assert read_params_file(path) == {"dsmc": {"switching_gain": 1e308}}
    except ParameterError as error:  # a bound of the law may refuse it, never as "not a number"
        assert "must be a number" not in str(error)


def test_config_files_read_yaml_1_2_floats(tmp_path: Path) -> None:
    from servo_sim.parameters import load_parameter_file

    path = tmp_path / "plant.yaml"
    path.write_text("/**:\n  ros__parameters:\n    inertia: 5e-1\n    load_torque: 1e0\n")
    assert load_parameter_file(path) == {"inertia": 0.5, "load_torque": 1.0}


def test_sections_that_change_nothing_are_warned_about(tmp_path: Path, capsys) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(
        "/smc_controller:\n  ros__parameters: {}\n/asmc_controller:\n"
        "/dsmc_controller:\n  ros__parameters:\n    surface_slope: 40.0\n"
    )
    assert gains_for(path, ["dsmc"]) == {"smc": {}, "asmc": {}, "dsmc": {"surface_slope": 40.0}}
    assert capsys.readouterr().err.splitlines() == [
        f"warning: {path}: section /smc_controller sets nothing (no ros__parameters in it)",
        f"warning: {path}: section /asmc_controller sets nothing (no ros__parameters in it)",
    ]
    assert gains_for(path, ["asmc"])["dsmc"] == {"surface_slope": 40.0}
    assert (
        "section /dsmc_controller sets surface_slope, but /dsmc_controller is not in this run"
        " (asmc); the section is ignored" in capsys.readouterr().err
    )
    args = ["simulate", "--controller", "smc", "--duration", "0.05", "--json"]
    assert main([*args, "--params-file", str(path)]) == 0
    assert "/dsmc_controller is not in this run (smc)" in capsys.readouterr().err


def test_run_warns_before_it_starts(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    path = write_params_file({"dsmc": {"surface_slope": 40.0}}, tmp_path / "p.yaml")
    bad = ["run", "--controller", "smc", "--no-bag", "--duration", "0.1", "--name", "a b"]
    assert main([*bad, "--params-file", str(path)]) == 2  # refused before anything starts
    assert "/dsmc_controller is not in this run (smc)" in capsys.readouterr().err


PARAMETERS = {
    name: [f.name for f in dataclasses.fields(controller_kind(name).parameter_class)]
    for name in CONTROLLERS
}
VALUES = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.text(max_size=8),
    st.none(),
    st.lists(st.integers(), max_size=3),
)


@st.composite
def parameter_documents(draw: st.DrawFn) -> object:
    """Parameter-file documents, most of the right shape, with random names and values."""
    sections = {}
    for controller in draw(st.lists(st.sampled_from(list(CONTROLLERS)), max_size=3, unique=True)):
        names = st.sampled_from(PARAMETERS[controller]) | st.text(min_size=1, max_size=8)
        values = draw(st.dictionaries(names, VALUES, max_size=3))
        heading = draw(st.sampled_from(["/", "", "/x"])) + f"{controller}_controller"
        sections[heading] = draw(
            st.sampled_from([{"ros__parameters": values}, values, None, [1, 2]])
        )
    return draw(st.sampled_from([sections, sections, [sections], "text", 5]))


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(document=parameter_documents())
def test_any_parameter_file_reads_back_or_is_refused_in_one_line(tmp_path: Path, document) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(document))
    try:
        gains = read_params_file(path)
    except ParameterError as error:
        assert str(path) in str(error) and "\n" not in str(error)
        return
    assert read_params_file(write_params_file(gains, tmp_path / "again.yaml")) == gains


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200))
def test_any_bytes_as_a_parameter_file_are_refused_in_one_line(tmp_path: Path, data) -> None:
    path = tmp_path / "p.yaml"
    path.write_bytes(data)
    try:
        read_params_file(path)
    except ParameterError as error:
        assert "\n" not in str(error)
