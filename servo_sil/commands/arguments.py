"""Argument types shared by the sub-commands: numbers with a sign rule, with a clear message."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def _number(kind: type, accept: Callable[[float], bool], wanted: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}") from None
        if not accept(value):
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}")
        return value

    return parse


positive_float = _number(float, lambda v: v > 0.0, "a positive number")
non_negative_float = _number(float, lambda v: v >= 0.0, "a number >= 0")
positive_int = _number(int, lambda v: v >= 1, "a whole number >= 1")
non_negative_int = _number(int, lambda v: v >= 0, "a whole number >= 0")
port_number = _number(int, lambda v: 0 <= v <= 65535, "a TCP port in [0, 65535]")


def add_schedule_arguments(parser: argparse.ArgumentParser, controllers: list[str]) -> None:
    """``--set-at T NODE:NAME=VALUE`` (repeatable) and its special case ``--switch-at T --to C``."""
    parser.add_argument(
        "--set-at", nargs=2, action="append", default=[], metavar=("T", "NODE:NAME=VALUE"),
        help="at simulation time T (s) set a parameter, exactly at the first sample t >= T, e.g."
        " --set-at 1.0 servo_simulator:load_torque=4.0 --set-at 0.5"
        " asmc_controller:gain_rate=5000 (repeatable)",
    )  # fmt: skip
    parser.add_argument("--switch-at", type=float, metavar="T",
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
