"""Argument types and checks shared by the sub-commands: every number validated, clear messages.

Each type rejects text that is not a number, non-finite values (``nan``, ``inf``) and values
outside its range, with argparse's usual ``argument --x: expected ..., got '...'`` message and
exit status 2, so no numeric option reaches the code unchecked.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from servo_sil.graph.processes import DOMAIN_ID_MAX
from servo_sil.interfaces import check_namespace


def _number(kind: type, accept: Callable[[float], bool], wanted: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}") from None
        if not math.isfinite(value) or not accept(value):
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}")
        return value

    parse.__name__ = wanted  # argparse names the type in some messages
    return parse


finite_float = _number(float, lambda v: True, "a finite number")
positive_float = _number(float, lambda v: v > 0.0, "a positive number")
non_negative_float = _number(float, lambda v: v >= 0.0, "a number >= 0")
fraction = _number(float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
spread_fraction = _number(float, lambda v: 0.0 <= v < 1.0, "a number in [0, 1)")
positive_int = _number(int, lambda v: v >= 1, "a whole number >= 1")
non_negative_int = _number(int, lambda v: v >= 0, "a whole number >= 0")
domain_id = _number(
    int, lambda v: 0 <= v <= DOMAIN_ID_MAX, f"a ROS domain id, a whole number 0-{DOMAIN_ID_MAX}"
)


port_number = _number(int, lambda v: 0 <= v <= 65535, "a TCP port in [0, 65535]")


def namespace(text: str) -> str:
    """``--namespace``: ``robot1`` -> ``/robot1``, ``""`` and ``/`` none; argparse's error for
    anything that is not a namespace."""
    try:
        return check_namespace(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_schedule_arguments(parser: argparse.ArgumentParser, controllers: list[str]) -> None:
    """``--set-at T NODE:NAME=VALUE`` (repeatable) and its special case ``--switch-at T --to C``."""
    parser.add_argument(
        "--set-at",
        nargs=2,
        action="append",
        default=[],
        metavar=("T", "NODE:NAME=VALUE"),
        help="at simulation time T (s) set a parameter, exactly at the first sample t >= T, e.g."
        " --set-at 1.0 servo_simulator:load_torque=4.0 --set-at 0.5"
        " asmc_controller:gain_rate=5000 (repeatable)",
    )
    parser.add_argument(
        "--switch-at",
        type=non_negative_float,
        metavar="T",
        help="switch controller at T s (= --set-at T servo_simulator:active_controller=C)",
    )
    parser.add_argument(
        "--to",
        choices=controllers,
        metavar="CONTROLLER",
        help="controller to switch to at --switch-at",
    )


def schedule_from_args(args: argparse.Namespace):  # -> servo_sim.schedule.Schedule
    """The schedule of ``--set-at`` and ``--switch-at/--to`` (a :class:`ParameterError` if bad)."""
    from servo_sim.parameters import ParameterError
    from servo_sim.schedule import (
        ACTIVE_CONTROLLER,
        SIMULATOR_NODE,
        ParameterChange,
        Schedule,
        schedule_from_specs,
    )

    schedule = schedule_from_specs(args.set_at)
    if (args.switch_at is None) != (args.to is None):
        raise ParameterError("--switch-at and --to go together")
    if args.switch_at is not None:
        switch = ParameterChange(args.switch_at, SIMULATOR_NODE, ACTIVE_CONTROLLER, args.to)
        schedule = Schedule((*schedule.changes, switch))
    return schedule


def add_domain_id_argument(parser: argparse.ArgumentParser, help: str, **extra: Any) -> None:
    """``--domain-id N``, checked as a ROS domain id; ``help`` says whose domain it is and its
    default, ``extra`` goes to ``add_argument``."""
    parser.add_argument("--domain-id", type=domain_id, help=help, **extra)


def add_set_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--set PARAM=VALUE`` (repeatable): parameter overrides, parsed by
    :func:`servo_sil.graph.overrides.parse_overrides`."""
    parser.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE", help=help)


def add_draw_arguments(
    parser: argparse.ArgumentParser, draw: str, prefix: str = "", default: str = ""
) -> None:
    """``--[prefix]samples`` and ``--[prefix]seed``: how many plants ``draw`` takes from the
    box, and its seed (``default``: where their defaults come from)."""
    where = f" (default: {default})" if default else ""
    parser.add_argument(f"--{prefix}samples", type=positive_int, help=f"plants of {draw}{where}")
    parser.add_argument(f"--{prefix}seed", type=non_negative_int, help=f"seed of {draw}{where}")


def add_params_file_argument(parser: argparse.ArgumentParser) -> None:
    """``--params-file FILE``: controller gains over config/ (``servo-sil tune`` writes them)."""
    parser.add_argument(
        "--params-file",
        metavar="FILE",
        help="controller parameters over config/, in its format with one section per controller"
        " node (e.g. runs/tune/dsmc_tuned.yaml written by servo-sil tune)",
    )


def add_loop_arguments(parser: argparse.ArgumentParser, *, changes: bool = True) -> None:
    """The options every command that runs the closed loop takes for the same things (``run``,
    ``simulate``, ``sweep``, ``tune``): the case, the simulated time, the sample period and
    integration step, ``--set``, ``--params-file``; with ``changes`` also standby laws and the
    scheduled changes (``--set-at``, ``--switch-at --to``)."""
    from servo_control.registry import CONTROLLERS
    from servo_sim.parameters import CASES

    controllers = sorted(CONTROLLERS)
    parser.add_argument("--case", choices=sorted(CASES), default="nominal")
    parser.add_argument("--duration", type=positive_float, help="simulated time, s (config: 2 s)")
    parser.add_argument("--control-period", type=positive_float, help="Ts, s (config: 1e-3)")
    parser.add_argument(
        "--substep", type=positive_float, help="RK4 step h, s; Ts/h integer (default: Ts)"
    )
    add_set_argument(
        parser, "set a parameter by name wherever it is declared, e.g. --set inertia=0.25"
    )
    add_params_file_argument(parser)
    if changes:
        parser.add_argument(
            "--standby",
            nargs="*",
            default=[],
            choices=controllers,
            help="also run these controllers on every sample (hot standby, switchable)",
        )
        add_schedule_arguments(parser, controllers)


def loop_values(args: argparse.Namespace) -> dict[str, Any]:
    """Values by parameter name of ``--duration``, ``--control-period``, ``--substep`` (a
    period alone sets the step too), then ``--set``, checked (:mod:`servo_sil.graph.overrides`)."""
    from servo_sil.graph.overrides import parse_overrides

    values: dict[str, Any] = {}
    if args.duration is not None:
        values["duration"] = args.duration
    if args.control_period is not None:
        values["control_period"] = values["substep"] = args.control_period
    if args.substep is not None:
        values["substep"] = args.substep
    return {**values, **parse_overrides(args.set)}


def loop_from_args(args: argparse.Namespace, controllers: list[str]):  # -> LoopSpec
    """The checked closed loop of an offline command (``simulate``, ``sweep``, ``tune``): every
    refusal of a bad value happens here, before any work starts. A ``--set`` of a graph setting
    is refused: there is no graph offline."""
    from servo_sil.errors import SilError
    from servo_sil.graph.params_file import gains_for
    from servo_sil.ros.graph_settings import graph_specs
    from servo_sim.loop_spec import resolve_loop
    from servo_sim.schedule import Schedule

    values = loop_values(args)
    graph_only = [name for name in values if name in graph_specs()]
    if graph_only:
        raise SilError(
            f"--set {graph_only[0]}: a setting of the node graph; {args.command} runs no graph"
            " (servo-sil run takes it)"
        )
    schedule = schedule_from_args(args) if hasattr(args, "set_at") else Schedule()
    names = [*controllers, *schedule.switch_targets()]
    return resolve_loop(
        args.case, controllers, values, gains_for(args.params_file, names), schedule
    )
