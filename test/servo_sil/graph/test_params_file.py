"""``--params-file``: controller gains in the config/ format, validated like the config files."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_sil.cli import main
from servo_sil.graph.params_file import read_params_file, write_params_file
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
        ("a: [1, 2\n", "not a valid YAML"),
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
