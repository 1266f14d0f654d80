"""Where the time of a graph process's steps goes: wait, take, publish, law, plant, recorder,
services, and the rest (``servo-sil bench`` prints it beside the ceiling's).

Off by default, at no cost: with ``$SERVO_SIL_BUDGET`` set to a file, the process wraps the
calls of each category (:meth:`StepBudget.wrap`), counts between :meth:`StepBudget.start` and
:meth:`StepBudget.stop` (the simulator's stepping), and writes the seconds per category to that
file at the end. Each call is timed exclusively: a category nested in another (a take inside
the wait's takes, the law inside a take's handler) is counted once, in the innermost.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

BUDGET_ENV = "SERVO_SIL_BUDGET"
CATEGORIES = ("wait", "take", "publish", "law", "plant", "recorder", "services")

F = TypeVar("F", bound=Callable[..., Any])


class StepBudget:
    """Exclusive seconds per category over the counted span (see the module doc)."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(CATEGORIES, 0.0)
        self._stack: list[float] = []
        self._counting = False
        self._started = 0.0
        self.wall = 0.0
        self.steps = 0

    def wrap(self, category: str, function: F) -> F:
        """``function`` timed into ``category``."""
        if category not in self.seconds:
            raise ValueError(f"unknown budget category {category!r}")
        seconds, stack, clock = self.seconds, self._stack, time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            if not self._counting:
                return function(*args, **kwargs)
            began = clock()
            stack.append(0.0)
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = clock() - began
                seconds[category] += elapsed - stack.pop()
                if stack:
                    stack[-1] += elapsed

        return timed  # type: ignore[return-value]

    def start(self) -> None:
        """Count from now on."""
        for name in self.seconds:
            self.seconds[name] = 0.0
        self._counting = True
        self._started = time.perf_counter()

    def stop(self, steps: int) -> None:
        """Stop counting after ``steps`` steps."""
        if self._counting:
            self.wall = time.perf_counter() - self._started
            self.steps = steps
            self._counting = False

    def per_step_us(self) -> dict[str, float]:
        """Microseconds per step of each category and of ``rest`` (the wall time not in one)."""
        steps = max(1, self.steps)
        out = {name: 1e6 * value / steps for name, value in self.seconds.items()}
        out["rest"] = 1e6 * (self.wall - sum(self.seconds.values())) / steps
        out["step"] = 1e6 * self.wall / steps
        return out

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the per-step figures (JSON)."""
        Path(path).write_text(json.dumps({"steps": self.steps, "us": self.per_step_us()}))


def budget_from_environment() -> StepBudget | None:
    """A budget if ``$SERVO_SIL_BUDGET`` asks for one."""
    return StepBudget() if os.environ.get(BUDGET_ENV) else None
