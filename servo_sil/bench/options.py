"""What the benchmark measures and how long (the ``servo-sil bench`` options), and its error."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

from servo_sil.errors import SilError

Say = Callable[[str], None]

LAYOUTS: tuple[str, ...] = ("separate", "composed")


class BenchError(SilError):
    """A benchmark step failed; the message says which and where its logs are."""


Size = TypeVar("Size", int, float)


class _QuickOr(Generic[Size]):
    """An attribute of :class:`BenchOptions`: ``quick`` with ``--quick``, else ``full``."""

    def __init__(self, quick: Size, full: Size) -> None:
        self.quick: Size = quick
        self.full: Size = full

    def __get__(self, options: BenchOptions, owner: type | None = None) -> Size:
        return self.quick if options.quick else self.full


@dataclass(frozen=True)
class BenchOptions:
    """What to measure and how long (the ``servo-sil bench`` options).

    Parameters
    ----------
    quick : bool
        Short runs for a smoke test: fewer plants, shorter graph runs, one repetition.
    repeat : int, optional
        Repetitions of the repeated figures (core, lockstep, startup); 3, or 1 with ``quick``.
    work_dir : Path
        Where the runs, bags and logs go.
    controller : str
        Controller of the graph runs.
    overrides : dict
        Parameter overrides of every graph run (``servo-sil run --set``).
    """

    quick: bool = False
    repeat: int | None = None
    work_dir: Path = field(default_factory=lambda: Path("bench"))
    controller: str = "asmc"
    overrides: dict[str, Any] = field(default_factory=dict)
    layouts: tuple[str, ...] = LAYOUTS
    quality_repeat: int = 1
    #: Add the two-host section (servo_sil.bench.network; needs root for network namespaces).
    network: bool = False
    #: Only these sections (the keys of :func:`run_benchmark`'s list); empty: all of them.
    only: tuple[str, ...] = ()
    #: ROS_DOMAIN_ID of the graph runs (the exported one); None: a free one for each.
    domain_id: int | None = None
    #: Length of each soak run (``--only soak``), s; None: 300 (20 with ``quick``).
    soak_seconds: float | None = None

    #: The sizes ``--quick`` shrinks: plants of the sweep, lockstep runs (s), the live-view
    #: suite's lockstep runs (:mod:`servo_sil.bench.live`, s), real-time runs (s), round trips.
    sweep_samples = _QuickOr(100, 1000)
    lockstep_duration = _QuickOr(0.5, 10.0)
    live_lockstep_duration = _QuickOr(0.5, 2.0)
    realtime_duration = _QuickOr(1.0, 10.0)
    round_trip_count = _QuickOr(300, 3000)

    @property
    def repetitions(self) -> int:
        return self.repeat if self.repeat is not None else (1 if self.quick else 3)

    @property
    def core_duration(self) -> float:
        return 2.0

    @property
    def core_step(self) -> float:
        return 1e-5

    @property
    def sweep_duration(self) -> float:
        return 2.0

    def quality_matrix(self, loaded: bool) -> list[tuple[str, str]]:
        """(law, case) of the real-time runs: every law on both parameter sets idle, every law
        on the nominal set loaded; DSMC nominal only with ``quick``."""
        from servo_control.registry import CONTROLLERS

        if self.quick:
            return [("dsmc", "nominal")]
        cases = ("nominal",) if loaded else ("nominal", "perturbed")
        return [(law, case) for law in CONTROLLERS for case in cases]

    @property
    def startup_duration(self) -> float:
        return 0.5

    @property
    def soak_duration(self) -> float:
        """Each soak run (:mod:`servo_sil.bench.soak`), s."""
        if self.soak_seconds is not None:
            return self.soak_seconds
        return 20.0 if self.quick else 300.0

    def to_json(self) -> dict[str, Any]:
        return {
            "quick": self.quick,
            "repetitions": self.repetitions,
            "controller": self.controller,
            "overrides": dict(self.overrides),
            "core": {"duration_s": self.core_duration, "step_s": self.core_step},
            "sweep": {"plants": self.sweep_samples, "duration_s": self.sweep_duration},
            "layouts": list(self.layouts),
            "quality_repeat": self.quality_repeat,
            "lockstep_duration_s": self.lockstep_duration,
            "realtime_duration_s": self.realtime_duration,
            "startup_duration_s": self.startup_duration,
            "network": self.network,
            "only": list(self.only),
            "soak_duration_s": self.soak_duration,
            "work_dir": str(self.work_dir),
        }


def command_line(options: BenchOptions) -> str:
    """The ``servo-sil bench`` command line that gives these options."""
    words = ["servo-sil bench"]
    if options.quick:
        words.append("--quick")
    if options.repeat is not None:
        words.append(f"--repeat {options.repeat}")
    if options.quality_repeat != 1:
        words.append(f"--quality-repeat {options.quality_repeat}")
    if set(options.layouts) != set(LAYOUTS):
        words.append(f"--layout {' '.join(options.layouts)}")
    words += [f"--set {k}={v}" for k, v in options.overrides.items()]
    if options.network:
        words.append("--network")
    return " ".join(words)
