"""The command line's conventions: ``--version``, "did you mean", the deprecated ``node EXE``."""

from __future__ import annotations

import re
import subprocess
from importlib.metadata import version
from pathlib import Path

import pytest

from servo_sil import cli

REPO_ROOT = Path(__file__).resolve().parents[3]

Capture = pytest.CaptureFixture[str]


def exit_status(argv: list[str]) -> int | str | None:
    """The status ``servo-sil ARGV`` exits with through argparse (SystemExit)."""
    with pytest.raises(SystemExit) as stopped:
        cli.main(argv)
    return stopped.value.code


def test_version_names_the_package_version_and_the_checkout_revision(capsys: Capture) -> None:
    assert exit_status(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    head = subprocess.run(
        ["git", "rev-parse", "--short=12", "HEAD"],
        cwd=REPO_ROOT, capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert re.fullmatch(rf"servo-sil {re.escape(version('servo_sil'))} \(git \S+\)", out), out
    assert head in out


def test_an_installed_copy_gives_the_version_alone(monkeypatch: pytest.MonkeyPatch,
                                                   tmp_path: Path) -> None:  # fmt: skip
    site = tmp_path / "site-packages" / "servo_sil"  # no package.xml beside the packages
    site.mkdir(parents=True)
    monkeypatch.setattr(cli, "__file__", str(site / "cli.py"))
    assert cli.version_text() == f"servo-sil {version('servo_sil')}"


@pytest.mark.parametrize(
    ("argv", "typo", "suggestion"),
    [
        (["rnu"], "rnu", "run"),
        (["topic", "lsit"], "lsit", "list"),
        (["node", "inof", "/servo_simulator"], "inof", "info"),
        (["service", "lst"], "lst", "list"),
        (["bag", "repiar", "x"], "repiar", "repair"),
        (["simulate", "--controller", "asmcc"], "asmcc", "asmc"),
    ],
)
def test_a_mistyped_choice_gets_the_nearest(
    argv: list[str], typo: str, suggestion: str, capsys: Capture
) -> None:
    assert exit_status(argv) == 2
    err = capsys.readouterr().err.rstrip()
    assert f"invalid choice: '{typo}'" in err
    assert err.endswith(f"; did you mean '{suggestion}'?"), err


def test_a_choice_far_from_every_other_gets_no_suggestion(capsys: Capture) -> None:
    assert exit_status(["xyzzy"]) == 2
    assert "did you mean" not in capsys.readouterr().err


def test_the_former_node_executable_form_still_runs_exec_with_a_warning(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: Capture
) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path))
    args = ["dsmc_controller", "--domain-id", "7", "--dry-run"]
    assert cli.main(["exec", *args]) == 0
    new = capsys.readouterr()
    assert cli.main(["node", *args]) == 0
    old = capsys.readouterr()
    assert "deprecated" not in new.err
    assert old.err.strip() == f"servo-sil node: warning: {cli.DEPRECATED_NODE_FORM}"
    command = [line for line in old.out.splitlines() if "servo_control.nodes.dsmc" in line]
    assert command and "--params-file" in command[0]


def test_live_options_without_the_live_extra_say_what_to_install(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: Capture
) -> None:
    import servo_sil.live as live

    monkeypatch.setattr(live, "LIVE_EXTRA", {"foxglove-sdk": "foxglove_is_not_installed"})
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path))
    for argv in (["run", "--live", "--duration", "0.1"], ["live"]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith("needs the live extra (foxglove-sdk not installed): pip install"
                            " 'servo_sil[live]' (from a checkout: pip install '.[live]';"
                            " ./sil has it)"), err  # fmt: skip
        assert len(err.splitlines()) == 1
