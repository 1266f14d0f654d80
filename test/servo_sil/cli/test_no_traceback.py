"""Random options at every command: a clear error or a run, never a traceback (property-based).

The work a valid command line would start (a graph, a sweep, a tuning run, a benchmark, a replay) is
replaced by raising :class:`WouldRun` (a BaseException the CLI does not catch), so what is
exercised is everything before it: parsing, validation, the memory and disk checks, the run's
set-up. ``bench --network-only`` runs for real over instant fake measurements
(:mod:`fake_network`): its figures, table and JSON are exercised too.
Commands that only talk to a live graph (topic, node, service, param) are parsed, not run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_sil import cli
from servo_sil.graph.overrides import settable_parameters

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import fake_network


class WouldRun(BaseException):
    """A valid command line reached the expensive part."""


def would_run(*_args: object, **_kwargs: object) -> None:
    raise WouldRun


@pytest.fixture(autouse=True)
def no_real_work(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[None]:
    import servo_sil.bag.player_node as player
    import servo_sil.bench as bench
    import servo_sil.cli.demo as demo
    import servo_sil.cli.run as run
    import servo_sil.cli.simulate as simulate
    import servo_sil.cli.sweep as sweep
    import servo_sil.cli.tune as tune
    import servo_sim.paper as paper

    for module, name in (
        (run, "launch"),
        (demo, "launch"),
        (simulate, "simulate"),
        (sweep, "run_sweep"),
        (tune, "tune"),
        (paper, "paper_comparison"),
        (bench, "run_benchmark"),
        (player, "play_bag"),
    ):
        monkeypatch.setattr(module, name, would_run)
    fake_network.install(monkeypatch)
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    monkeypatch.setenv("SERVO_SIL_BAGS_ROOT", str(tmp_path / "bags"))
    monkeypatch.chdir(tmp_path)
    yield


def options_of(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Command path (``"bag info"``) -> its parser, for every (sub-)command."""
    found: dict[str, argparse.ArgumentParser] = {}

    def walk(prefix: str, p: argparse.ArgumentParser) -> None:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            found[prefix] = p
        for action in subs:
            for name, child in action.choices.items():
                walk(f"{prefix} {name}".strip(), child)

    walk("", parser)
    return found


PARSERS = options_of(cli.build_parser())
NASTY = [
    "-5",
    "0",
    "-0",
    "1",
    "2.5",
    "10",
    "1e9",
    "1e-9",
    "1e308",
    "1e999",
    "nan",
    "inf",
    "-inf",
    "abc",
    "",
    " 3",
    "0x10",
    "1_0",
    "true",
    "[1, 2]",
    "=",
    "smc",
    "asmc",
    "dsmc",
    "nominal",
    "lockstep",
    "/joint_states",
    "-1e-300",
    "4294967296",
]
PARAMETERS = sorted(settable_parameters())


def values() -> st.SearchStrategy[str]:
    return st.one_of(
        st.sampled_from(NASTY),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.integers(-(2**70), 2**70).map(str),
        st.text(max_size=6),
    )


@st.composite
def command_lines(draw: st.DrawFn) -> list[str]:
    path = draw(st.sampled_from(sorted(PARSERS)))
    parser = PARSERS[path]
    argv = path.split()
    positionals = [a for a in parser._actions if not a.option_strings]
    options = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    for _action in positionals:
        argv.append(draw(st.sampled_from(["missing_bag", "smc", "/joint_states", "x"])))
    for action in draw(st.lists(st.sampled_from(options), max_size=5)) if options else []:
        argv.append(action.option_strings[-1])
        if action.nargs == 0:
            continue
        if action.dest == "set":
            name = draw(st.one_of(st.sampled_from(PARAMETERS), st.text(max_size=5)))
            argv.append(f"{name}={draw(values())}")
        else:
            argv.append(draw(values()))
    return argv


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(argv=command_lines())
def test_random_options_never_raise_a_traceback(argv: list[str], capsys) -> None:
    live_graph = argv[0] in ("topic", "node", "service", "param")
    try:
        if live_graph:
            cli.build_parser().parse_args(argv)
            return
        status = cli.main(argv)
    except SystemExit as exit_:  # argparse: usage and a one-line error
        assert exit_.code in (0, 2), argv
        assert "Traceback" not in capsys.readouterr().err
        return
    except WouldRun:
        return
    err = capsys.readouterr().err
    assert "internal error" not in err and "Traceback" not in err, (argv, err)
    assert status in (0, 1, 2), (argv, err)
