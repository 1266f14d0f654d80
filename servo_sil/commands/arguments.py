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
