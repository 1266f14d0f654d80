"""``servo-sil``: one command line for offline runs, the SIL graph, bags, plots and benchmarks.

Each sub-command lives in ``servo_sil.cli.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports (rclpy, matplotlib) happen inside ``run``.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import importlib.util
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from servo_sil import exit_status
from servo_sil.errors import SilError
from servo_sim.parameters import ParameterError

COMMANDS: dict[str, str] = {
    "demo": "the main job: SIL runs of every controller on both parameter sets, recorded, plotted",
    "simulate": "offline closed-loop run of the pure core (--paper: the paper comparison)",
    "run": "start the SIL node graph (simulator, reference, controllers, recorder)",
    "exec": "start one node of the graph (like ros2 run), e.g. a controller on another host",
    "replay": "republish a recorded bag with its original timing",
    "bag": "bag tools: info, repair",
    "plot": "plot one or more runs (bags or CSV files) like the paper's figures",
    "node": "the nodes of a live graph: list, info (like ros2 node)",
    "topic": "inspect a live graph: list, info, echo, hz",
    "service": "the services of a live graph: list, type (like ros2 service)",
    "param": "a live node's parameters: list, get, describe, set (like ros2 param)",
    "live": "serve a running graph to the Foxglove app over the Foxglove WebSocket protocol",
    "bench": "measure speed and timing of the core and the graph",
    "sweep": "robustness sweep over the Table A.1 box, vectorised across plants",
    "tune": "robust tuning of a law's gains over the Table A.1 box (writes a --params-file)",
}

#: Example lines of ``servo-sil CMD --help`` (test/test_docs_commands.py runs each one; ``N`` is
#: the ROS_DOMAIN_ID a run printed).
EXAMPLES: dict[str, tuple[str, ...]] = {
    "simulate": (
        "servo-sil simulate --controller asmc --case nominal --json",
        "servo-sil simulate --controller dsmc --set-at 1.0 servo_simulator:load_torque=4.0",
    ),
    "run": (
        "servo-sil run --controller asmc --case perturbed",
        "servo-sil run --controller asmc --switch-at 1.0 --to dsmc",
        "servo-sil run --controller asmc --standby smc --duration 60",
        "servo-sil run --controller smc --namespace /robot1",
    ),
    "topic": (
        "servo-sil topic list -t --domain-id N",
        "servo-sil topic hz /joint_states --domain-id N --duration 5",
        "servo-sil topic echo /servo/asmc/internals --once --domain-id N",
    ),
    "param": (
        "servo-sil param set servo_simulator active_controller smc --domain-id N",
        "servo-sil param list servo_simulator --domain-id N",
    ),
    "node": (
        "servo-sil node list --domain-id N",
        "servo-sil node info /servo_simulator --domain-id N",
    ),
    "service": ("servo-sil service list -t --domain-id N",),
}

#: ``servo-sil node EXECUTABLE`` was ``exec`` before ``node`` inspected nodes; it still works in
#: this release, with a warning.
DEPRECATED_NODE_FORM = (
    "servo-sil node EXECUTABLE is deprecated and goes in the next release: use"
    " servo-sil exec EXECUTABLE (servo-sil node now lists and inspects nodes, like ros2 node)"
)


class Parser(argparse.ArgumentParser):
    """An argument parser that takes no option by abbreviation (``--set`` is never read as
    ``--set-at``) and suggests the nearest choice for a mistyped one.

    Sub-commands and their verbs are choices too (argparse makes their parsers of this class).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def _check_value(self, action: argparse.Action, value: object) -> None:
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as error:
            choices = [str(c) for c in action.choices or ()]
            nearest = difflib.get_close_matches(str(value), choices, n=1, cutoff=0.6)
            if not nearest:
                raise
            message = f"{error.message}; did you mean '{nearest[0]}'?"
            raise argparse.ArgumentError(action, message) from None


class VersionAction(argparse.Action):
    """``--version``: the package's version and, from a checkout, its git revision."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_args: object) -> None:
        print(version_text())
        parser.exit()


def version_text() -> str:
    """``servo-sil 0.1.0``, with ``(git <describe>)`` when the source is a git checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        text = f"servo-sil {version('servo_sil')}"
    except PackageNotFoundError:
        text = "servo-sil (not installed: version unknown)"
    source = Path(__file__).resolve().parents[2]
    if (source / "package.xml").is_file():  # a source tree, not an installed copy
        from servo_sil.graph.versions import git_revision

        if (revision := git_revision()) is not None:
            text += f" (git {revision})"
    return text


def without_deprecated_forms(argv: list[str]) -> list[str]:
    """``argv`` with ``node EXECUTABLE`` spelt ``exec EXECUTABLE`` (and a warning on stderr)."""
    positional = [i for i, arg in enumerate(argv) if not arg.startswith("-")]
    if len(positional) < 2 or argv[positional[0]] != "node":
        return argv
    from servo_sil.cli.exec import executables

    if argv[positional[1]] not in executables():
        return argv
    print(f"servo-sil node: warning: {DEPRECATED_NODE_FORM}", file=sys.stderr)
    return [*argv[: positional[0]], "exec", *argv[positional[0] + 1 :]]


def examples_epilog(name: str) -> str | None:
    """The ``examples:`` part of a command's help (None: it has none)."""
    lines = EXAMPLES.get(name)
    return "examples:\n" + "\n".join(f"  {line}" for line in lines) if lines else None


def chosen_command(argv: Sequence[str]) -> str | None:
    """The sub-command ``argv`` names (its first argument that is not an option), if any."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every sub-command whose module is installed.

    With ``only``, just that command's module is imported and given its arguments (the others
    are listed with their summary): importing every command (numpy, the laws, the demo) took
    6.8 s of a ``servo-sil param get`` on this machine, and over 40 s with six at once.
    """
    parser = Parser(
        prog="servo-sil", description="Servo actuator software-in-the-loop (ROS 2 Jazzy)."
    )
    parser.add_argument(
        "--version", action=VersionAction, help="the package version (and git revision) and exit"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, summary in COMMANDS.items():
        module_name = f"servo_sil.cli.{name}"
        if only is not None and name != only:
            if importlib.util.find_spec(module_name) is not None:
                sub.add_parser(name, help=summary, description=summary)
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name == module_name:
                continue
            raise
        command = sub.add_parser(
            name,
            help=summary,
            description=summary,
            epilog=examples_epilog(name),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(command)
        command.set_defaults(handler=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``servo-sil`` console script.

    Errors a user can act on are one line and exit status 2; Ctrl-C is "interrupted" and 130
    (also while the modules load); anything else is reported as an internal error (status 70)
    without a traceback, unless ``SERVO_SIL_TRACEBACK=1``.
    """
    command = "servo-sil"
    try:
        argv = without_deprecated_forms(sys.argv[1:] if argv is None else list(argv))
        parser = build_parser(chosen_command(argv))
        args = parser.parse_args(argv)
        command = f"servo-sil {args.command}"
        return int(args.handler(args) or 0)
    except (SilError, ParameterError, FileNotFoundError) as error:
        print(f"{command}: error: {error}", file=sys.stderr)
        return exit_status.BAD_INPUT
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return exit_status.SIGNAL_BASE + signal.SIGINT
    except MemoryError:
        print(
            f"{command}: error: out of memory; ask for less work (shorter --duration,"
            " fewer samples)",
            file=sys.stderr,
        )
        return exit_status.BAD_INPUT
    except OSError as error:
        print(f"{command}: error: {error}", file=sys.stderr)
        return exit_status.BAD_INPUT
    except Exception as error:  # a bug: say so in one line, keep the traceback on request
        if os.environ.get("SERVO_SIL_TRACEBACK") == "1":
            raise
        print(
            f"{command}: internal error (a bug; SERVO_SIL_TRACEBACK=1 shows the traceback):"
            f" {type(error).__name__}: {error}",
            file=sys.stderr,
        )
        return exit_status.INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
