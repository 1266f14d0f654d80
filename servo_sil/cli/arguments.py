"""Argument types and checks shared by the sub-commands: every number validated, clear messages.

Each type rejects text that is not a number, non-finite values (``nan``, ``inf``) and values
outside its range, with argparse's usual ``argument --x: expected ..., got '...'`` message and
exit status 2, so no numeric option reaches the code unchecked.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

#: ROS 2 domain ids: 0-232 map to valid DDS port ranges (101 and up only on some systems).
DOMAIN_ID_MAX = 232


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


def add_schedule_arguments(parser: argparse.ArgumentParser, controllers: list[str]) -> None:
    """``--set-at T NODE:NAME=VALUE`` (repeatable) and its special case ``--switch-at T --to C``."""
    parser.add_argument(
        "--set-at", nargs=2, action="append", default=[], metavar=("T", "NODE:NAME=VALUE"),
        help="at simulation time T (s) set a parameter, exactly at the first sample t >= T, e.g."
        " --set-at 1.0 servo_simulator:load_torque=4.0 --set-at 0.5"
        " asmc_controller:gain_rate=5000 (repeatable)",
    )  # fmt: skip
    parser.add_argument("--switch-at", type=non_negative_float, metavar="T",
                        help="switch controller at T s (= --set-at T"
                        " servo_simulator:active_controller=C)")  # fmt: skip
    parser.add_argument("--to", choices=controllers, metavar="CONTROLLER",
                        help="controller to switch to at --switch-at")  # fmt: skip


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


def add_set_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--set PARAM=VALUE`` (repeatable): parameter overrides, parsed by
    :func:`servo_sil.graph.overrides.parse_overrides`."""
    parser.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE", help=help)


def add_params_file_argument(parser: argparse.ArgumentParser) -> None:
    """``--params-file FILE``: controller gains over config/ (``servo-sil tune`` writes them)."""
    parser.add_argument(
        "--params-file",
        metavar="FILE",
        help="controller parameters over config/, in its format with one section per controller"
        " node (e.g. runs/tune/dsmc_tuned.yaml written by servo-sil tune)",
    )
