"""Figures of merit of a run; their definitions are part of the ``simulate --json`` contract."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servo_control.registry import CONTROLLERS
from servo_sim.parameters import build, load_parameters, spec


@dataclass(frozen=True)
class PaperClaims:
    """What the paper claims and the windows the metrics use (``config/paper_claims.yaml``)."""

    metrics_start: float = field(metadata=spec("steady-state window starts here", "s", minimum=0.0))
    settling_time: float = field(metadata=spec("claimed settling time", "s", positive=True))
    position_error_bound: float = field(metadata=spec("claimed max |e1|", "rad", positive=True))
    band_entry_time: float = field(metadata=spec("claimed time to |s| <= eps", "s", positive=True))
    effort_reduction_nominal: float = field(metadata=spec("claimed effort cut, nominal", "1"))
    effort_reduction_perturbed: float = field(metadata=spec("claimed effort cut, perturbed", "1"))


def load_claims() -> PaperClaims:
    """The paper's claims from ``config/paper_claims.yaml``."""
    return build(PaperClaims, load_parameters("paper_claims"), "config/paper_claims")


def load_band_width() -> float:
    """The eps of the metrics: the ASMC band of ``config/asmc.yaml`` (0.03 in the paper)."""
    return float(load_parameters("asmc")["band_width"])


def time_after_which(t: np.ndarray, condition: np.ndarray) -> float | None:
    """Earliest sample time from which ``condition`` holds to the end; None if it ends false."""
    if len(t) == 0 or not condition[-1]:
        return None
    failing = np.flatnonzero(~condition)
    return float(t[0]) if len(failing) == 0 else float(t[failing[-1] + 1])


def compute_metrics(
    t: np.ndarray,
    e1: np.ndarray,
    s: np.ndarray,
    u: np.ndarray,
    gain: np.ndarray,
    control_period: float,
    band_width: float | None = None,
    claims: PaperClaims | None = None,
) -> dict[str, Any]:
    """The metrics of one run, as plain floats (JSON ready).

    Steady-state figures are taken over ``t >= metrics_start`` (0.5 s); torque figures over the
    whole run; ``torque_variation`` is ``sum |u[k+1] - u[k]|`` divided by the duration (samples x
    Ts), N m/s, the chattering figure.
    """
    claims = claims or load_claims()
    eps = load_band_width() if band_width is None else band_width
    t, e1, s, u, gain = (np.asarray(a, dtype=float) for a in (t, e1, s, u, gain))
    steady = t >= claims.metrics_start
    duration = len(t) * control_period
    within = np.abs(s) <= eps

    def steady_max(values: np.ndarray) -> float | None:
        return float(np.max(np.abs(values[steady]))) if steady.any() else None

    return {
        "max_abs_position_error": steady_max(e1),
        "max_abs_sliding": steady_max(s),
        "fraction_within_band": float(np.mean(within[steady])) if steady.any() else None,
        "time_to_band": time_after_which(t, within),
        "settling_time": time_after_which(t, np.abs(e1) <= claims.position_error_bound),
        "rms_torque": float(np.sqrt(np.mean(u**2))),
        "mean_abs_torque": float(np.mean(np.abs(u))),
        "max_abs_torque": float(np.max(np.abs(u))),
        "torque_variation": float(np.sum(np.abs(np.diff(u))) / duration),
        "final_gain": float(gain[-1]),
        "samples": len(t),
        "duration": duration,
    }


def change_metrics(
    t: np.ndarray,
    e1: np.ndarray,
    change_times: Any,
    claims: PaperClaims | None = None,
) -> list[dict[str, Any]]:
    """How the loop met each parameter change (a disturbance, a new gain), in time order.

    For the change at ``T`` with the next one at ``T'`` (or the end of the run):
    ``max_abs_position_error_before`` over ``[max(metrics_start, previous change), T)`` (None
    when that window is empty), ``max_abs_position_error_after`` over ``[T, T')``, and
    ``recovery_time``: from ``T`` until ``|e1| <= position_error_bound`` holds up to ``T'``
    (0 if it never left the bound, None if it is not within it at ``T'``).
    """
    claims = claims or load_claims()
    t, e1 = np.asarray(t, dtype=float), np.asarray(e1, dtype=float)
    times = sorted(float(c) for c in change_times)
    results = []
    for i, start in enumerate(times):
        stop = times[i + 1] if i + 1 < len(times) else np.inf
        before_start = max(claims.metrics_start, times[i - 1] if i else -np.inf)
        before = (t >= before_start) & (t < start)
        after = (t >= start) & (t < stop)
        recovered = time_after_which(t[after], np.abs(e1[after]) <= claims.position_error_bound)
        results.append(
            {
                "t": start,
                "max_abs_position_error_before": (
                    float(np.max(np.abs(e1[before]))) if before.any() else None
                ),
                "max_abs_position_error_after": (
                    float(np.max(np.abs(e1[after]))) if after.any() else None
                ),
                "recovery_time": None if recovered is None else max(0.0, recovered - start),
            }
        )
    return results


CHANGE_METRIC_UNITS: dict[str, str] = {
    "max_abs_position_error_before": "rad",
    "max_abs_position_error_after": "rad",
    "recovery_time": "s",
}


def run_metrics(log: Any, band_width: float | None = None) -> dict[str, Any]:
    """:func:`compute_metrics` of a :class:`~servo_sim.simulation.RunLog`-like object."""
    return compute_metrics(
        log["t"], log["e1"], log["s"], log["u"], log["K"], log.control_period, band_width
    )


#: The figures of merit of :func:`compute_metrics` (all its keys but the sample count and duration).
FIGURES_OF_MERIT: tuple[str, ...] = (
    "max_abs_position_error",
    "max_abs_sliding",
    "fraction_within_band",
    "time_to_band",
    "settling_time",
    "rms_torque",
    "mean_abs_torque",
    "max_abs_torque",
    "torque_variation",
    "final_gain",
)

METRIC_UNITS: dict[str, str] = {
    "max_abs_position_error": "rad",
    "max_abs_sliding": "rad/s",
    "fraction_within_band": "1",
    "time_to_band": "s",
    "settling_time": "s",
    "rms_torque": "N m",
    "mean_abs_torque": "N m",
    "max_abs_torque": "N m",
    "torque_variation": "N m/s",
    "final_gain": "unit of the law's K",
    "samples": "1",
    "duration": "s",
}

#: Metrics in the unit of the law's switching gain K (``ControllerKind.gain_unit``: an
#: acceleration for SMC and DSMC, a torque for ASMC): their unit depends on the run's law.
GAIN_METRICS: tuple[str, ...] = ("final_gain",)


def gain_unit(controller: str | None) -> str:
    """The unit of the switching gain K of ``controller``; ``?`` for a law the registry lacks."""
    kind = CONTROLLERS.get(controller or "")
    return kind.gain_unit if kind is not None else "?"


def metric_units(controller: str | None) -> dict[str, str]:
    """:data:`METRIC_UNITS` of a run of ``controller``: the gain metrics in the unit of its K."""
    return {**METRIC_UNITS, **dict.fromkeys(GAIN_METRICS, gain_unit(controller))}
