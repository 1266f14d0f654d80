"""The command line takes no option by abbreviation, and the commands that run the closed loop
take the same options for the same things (``--set`` in all of them)."""

from __future__ import annotations

import argparse
import json

import pytest

from servo_sil import cli

#: Commands that run the closed loop, and the options they share.
LOOP_COMMANDS = ("run", "simulate", "sweep", "tune")
SHARED = ("--case", "--duration", "--control-period", "--substep", "--set", "--params-file")


def every_parser(
    parser: argparse.ArgumentParser, path: str = ""
) -> dict[str, argparse.ArgumentParser]:
    """Command path -> parser, the top and every (sub-)command."""
    found = {path: parser}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                found |= every_parser(child, f"{path} {name}".strip())
    return found


def option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action:
    return next(a for a in parser._actions if flag in a.option_strings)


def test_no_parser_takes_an_abbreviation() -> None:
    parsers = every_parser(cli.build_parser())
    assert {"", "run", "simulate", "bag info", "topic echo", "param set"} <= set(parsers)
    assert [path for path, parser in parsers.items() if parser.allow_abbrev] == []


def test_an_abbreviation_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as caught:
        cli.main(["simulate", "--switch", "1", "--to", "smc"])
    assert caught.value.code == 2
    assert "unrecognized arguments: --switch" in capsys.readouterr().err


def test_the_loop_commands_share_their_options() -> None:
    parsers = {name: cli.build_parser(name) for name in LOOP_COMMANDS}
    commands = {name: every_parser(parser)[name] for name, parser in parsers.items()}
    for flag in SHARED:
        actions = [option(commands[name], flag) for name in LOOP_COMMANDS]
        assert len({(a.type, tuple(a.choices or ()), a.help) for a in actions}) == 1, flag


def test_simulate_takes_set(capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --set X=V`` was read as ``--set-at`` (argparse's abbreviation)."""
    args = ["simulate", "--duration", "0.6", "--json", "--set"]
    assert cli.main([*args, "inertia=0.25"]) == 0
    changed = json.loads(capsys.readouterr().out)
    assert cli.main(["simulate", "--duration", "0.6", "--json"]) == 0
    nominal = json.loads(capsys.readouterr().out)
    assert changed["max_abs_position_error"] != nominal["max_abs_position_error"]


def test_offline_commands_refuse_a_graph_setting(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["simulate", "--set", "clock_divider=5"]) == 2
    assert "clock_divider: a setting of the node graph" in capsys.readouterr().err
