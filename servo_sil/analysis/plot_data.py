"""The data of the paper's figures: arrays from a loaded run, the runs of one figure with their
names and line styles, and the values every panel needs (:class:`FigureContext`).

No matplotlib here: what is drawn, and where, is decided from these arrays, and tested on them.
Every value a figure needs from the run itself (lambda, eps, J0) comes from what the run
recorded (its spec in the bag); :func:`recorded` falls back to ``config/`` only for a bag of an
older version, which :meth:`LoadedRun.notes` says.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_control.registry import ACCELERATION_GAIN, CONTROLLERS
from servo_sil.analysis.runs import LoadedRun
from servo_sim.metrics import load_band_width, load_claims
from servo_sim.schedule import ACTIVE_CONTROLLER, controller_of_node

#: Line colours of runs of no registered controller (a controller's own colour is its
#: registry entry's, servo_control.registry.ControllerKind.color).
SPARE_COLORS: tuple[str, ...] = ("tab:purple", "tab:orange", "tab:brown", "tab:cyan", "tab:olive")
LINE_STYLES: tuple[str, ...] = ("-", "--", ":", "-.")


#: Points drawn per trace on a full-width axis; longer traces become min/max envelopes.
MAX_POINTS = 4000
#: Window of the moving average drawn over the raw torque, s.
TORQUE_AVERAGE_WINDOW = 1e-3
#: Window of the torque inset, s, at most this many samples of the finest run.
TORQUE_ZOOM_WINDOW = 0.02
TORQUE_ZOOM_SAMPLES = 40
#: Window of the sliding-variable inset when s chatters across the band, s.
SLIDING_ZOOM_WINDOW = 0.03
#: Where the torque inset starts, s (steady state; clipped to the run).
TORQUE_ZOOM_START = 1.0


@dataclass(frozen=True)
class PlotRun:
    """A run with its legend name and line style within one figure set."""

    run: LoadedRun
    name: str
    color: str
    linestyle: str
    width: float = 1.1

    @property
    def log(self) -> Any:
        return self.run.log

    def style(self, scale: float = 1.0, **extra: Any) -> dict[str, Any]:
        """Keyword arguments of ``plot`` for this run's line (width times ``scale``)."""
        return {
            "color": self.color,
            "linestyle": self.linestyle,
            "linewidth": self.width * scale,
            **extra,
        }


@dataclass(frozen=True)
class FigureContext:
    """What every panel of one figure set needs: its runs, eps, lambda and the time span."""

    runs: tuple[PlotRun, ...]
    band_width: float
    surface_slope: float
    metrics_start: float
    error_bound: float
    t_end: float


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """Decimate a trace to at most ``max_points`` points, keeping each bin's minimum and maximum.

    Drawn as a line, the result covers exactly the pixels the full trace covers (chattering
    included) when a bin is narrower than a pixel. NaN samples stay NaN (gaps stay gaps).
    """
    n = len(t)
    if n <= max_points:
        return t, y
    bins = max(1, max_points // 2)
    size = math.ceil(n / bins)
    bins = math.ceil(n / size)
    padded = np.full(bins * size, np.nan)
    padded[:n] = y
    table = padded.reshape(bins, size)
    low = np.where(np.isnan(table), np.inf, table).argmin(axis=1)
    high = np.where(np.isnan(table), -np.inf, table).argmax(axis=1)
    base = np.arange(bins) * size
    index = np.column_stack([base + np.minimum(low, high), base + np.maximum(low, high)]).ravel()
    index = index[index < n]
    return t[index], y[index]


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (shorter at the ends)."""
    if window <= 1 or len(y) < window:
        return y.copy()
    kernel = np.ones(window)
    total = np.convolve(np.nan_to_num(y), kernel, mode="same")
    count = np.convolve(np.isfinite(y).astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def window_mask(t: np.ndarray, start: float, stop: float) -> np.ndarray:
    """Samples with ``start <= t <= stop``."""
    return (t >= start) & (t <= stop)


def recorded_value(run: LoadedRun, name: str) -> float | None:
    """A positive number the run recorded under ``name`` (its spec), else None."""
    value = run.setting(name)
    if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
        return float(value)
    return None


def config_value(file: str, name: str) -> Callable[[], float]:
    """``name`` of ``config/<file>.yaml``: the fallback for a bag of an older version."""

    def read() -> float:
        from servo_sim.parameters import load_parameters

        return float(load_parameters(file)[name])

    return read


def run_setting(runs: Sequence[LoadedRun], key: str, fallback: Callable[[], float]) -> float:
    """A numeric setting the runs recorded (the first one found), else ``fallback()``."""
    for run in runs:
        value = recorded_value(run, key)
        if value is not None:
            return value
    return fallback()


def nominal_inertia(run: LoadedRun) -> float:
    """J0 the law used: the run's ``nominal_inertia`` (recorded), else Table 1 of ``config/``."""
    value = recorded_value(run, "nominal_inertia")
    return value if value is not None else config_value("plant_nominal", "inertia")()


def gain_torque(run: LoadedRun) -> np.ndarray:
    """The switching gain as a torque, N m: ``J0 K`` where a law's K is an acceleration
    (``gain_unit`` of its registry entry, rad/s^2: the law applies J0 K sgn)."""
    accelerations = [n for n, kind in CONTROLLERS.items() if kind.gain_unit == ACCELERATION_GAIN]
    factor = np.ones(len(run.log))
    scaled = np.isin(run.active.astype(str), accelerations)
    if scaled.any():
        factor[scaled] = nominal_inertia(run)
    return run.log["K"] * factor


#: Differences from the case that a figure leaves out: its time axis shows the duration.
UNMENTIONED: tuple[str, ...] = ("duration",)


def rate_text(ctx: FigureContext) -> str:
    """``Ts = 1 ms`` when every run of the figure has that sample period, else empty (the legend
    names then tell the periods apart)."""
    periods = {pr.log.control_period for pr in ctx.runs}
    return f"Ts = {periods.pop() * 1e3:g} ms" if len(periods) == 1 else ""


def difference_lines(ctx: FigureContext) -> list[str]:
    """``ASMC: inertia 0.2 -> 0.25 kg m^2`` for every run of the figure whose values differ from
    its case as configured when it ran (``--set``, ``--params-file``: its recorded spec)."""
    lines = []
    for pr in ctx.runs:
        labels = [d.label for d in pr.run.differences if d.name not in UNMENTIONED]
        if labels:
            lines.append(f"{pr.name}: {', '.join(labels)}")
    return lines


def group_by_case(runs: Sequence[LoadedRun]) -> dict[str, list[LoadedRun]]:
    """Runs per case, in the order given; runs of unknown case form the group ``"runs"``."""
    groups: dict[str, list[LoadedRun]] = {}
    for run in runs:
        groups.setdefault(run.case or "runs", []).append(run)
    return groups


def legend_names(runs: Sequence[LoadedRun]) -> list[str]:
    """Names that tell the runs of one figure apart (controller, then Ts, then the source)."""
    base = [
        "+".join(c.upper() for c in run.controllers) if run.controllers else run.label
        for run in runs
    ]
    names = list(base)
    if len(set(names)) < len(names):
        periods = {run.log.control_period for run in runs}
        if len(periods) > 1:
            names = [
                f"{n}, Ts = {r.log.control_period:g} s" for n, r in zip(names, runs, strict=True)
            ]
    if len(set(names)) < len(names):
        names = [f"{n} ({r.source.name})" for n, r in zip(names, runs, strict=True)]
    # A label given by the user wins.
    return [run.label if run.label_given else name for run, name in zip(runs, names, strict=True)]


def plot_runs_of(runs: Sequence[LoadedRun]) -> tuple[PlotRun, ...]:
    """Colours by controller, line styles to tell repeated controllers apart.

    Runs drawn first get wider lines, so a run that lies exactly under a later one still shows
    at its edges.
    """
    spare = iter(SPARE_COLORS * 4)
    seen: dict[str, int] = {}
    styled: list[PlotRun] = []
    for run, name in zip(runs, legend_names(runs), strict=True):
        key = run.controller or run.label
        kind = CONTROLLERS.get(key) if run.controller else None
        color = kind.color if kind is not None else None
        count = seen.get(key, 0)
        seen[key] = count + 1
        if color is None:
            color = next(spare)
        width = 1.0 + 0.6 * (len(runs) - 1 - len(styled))
        styled.append(PlotRun(run, name, color, LINE_STYLES[count % len(LINE_STYLES)], width))
    return tuple(styled)


def context_of(runs: Sequence[LoadedRun]) -> FigureContext:
    """Figure context of one group of runs."""
    claims = load_claims()
    return FigureContext(
        runs=plot_runs_of(runs),
        band_width=run_setting(runs, "band_width", load_band_width),
        surface_slope=run_setting(
            runs, "surface_slope", config_value("sliding_surface", "surface_slope")
        ),
        metrics_start=claims.metrics_start,
        error_bound=claims.position_error_bound,
        t_end=max(float(np.nanmax(r.log["t"])) for r in runs),
    )


def padded_limits(
    values: Sequence[np.ndarray], pad: float = 0.1, floor: float = 0.0
) -> tuple[float, float]:
    """Data limits over several arrays with a margin (at least ``+-floor`` around the middle)."""
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return -1.0, 1.0
    low = min(float(v.min()) for v in finite)
    high = max(float(v.max()) for v in finite)
    span = max(high - low, 2 * floor, 1e-12)
    middle = 0.5 * (low + high)
    low, high = min(low, middle - span / 2), max(high, middle + span / 2)
    return low - pad * span, high + pad * span


#: Phase-plot panels per row (one panel per run).
PHASE_COLUMNS = 3


def panel_grid(count: int, columns: int = PHASE_COLUMNS) -> tuple[int, int]:
    """Rows and columns of ``count`` panels, at most ``columns`` to a row."""
    cols = max(1, min(count, columns))
    return math.ceil(count / cols), cols


def phase_limits(ctx: FigureContext) -> tuple[tuple[float, float], tuple[float, float]]:
    """e1 and e2 limits over every run of the figure: every panel of the phase plot shares them,
    so the panels compare at a glance."""
    return (
        padded_limits([pr.log["e1"] for pr in ctx.runs]),
        padded_limits([pr.log["e2"] for pr in ctx.runs]),
    )


def phase_zoom(
    run: PlotRun, start: float, xlim: tuple[float, float], ylim: tuple[float, float]
) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The window of a run's steady state (``t >= start``) in the phase plane, when it spans
    less than half of the panel (``xlim`` x ``ylim``) in both e1 and e2; else None (the panel
    shows it well enough)."""
    steady = run.log["t"] >= start
    if not steady.any():
        return None
    sx = padded_limits([run.log["e1"][steady]])
    sy = padded_limits([run.log["e2"][steady]])
    small_x = (sx[1] - sx[0]) < 0.5 * (xlim[1] - xlim[0])
    small_y = (sy[1] - sy[0]) < 0.5 * (ylim[1] - ylim[0])
    return (sx, sy) if small_x and small_y else None


def switch_times(run: LoadedRun) -> list[tuple[float, str]]:
    """``(t, controller)`` of every runtime swap: the first sample of the new controller."""
    active = run.active.astype(str)
    changes = np.flatnonzero(active[1:] != active[:-1]) + 1
    return [(float(run.log["t"][k]), active[k]) for k in changes if active[k]]


def change_marks(ctx: FigureContext) -> list[tuple[float, str, str]]:
    """``(t, label, colour)`` of every parameter change but controller switches (marked apart):
    one mark per change, in black when several runs of the figure share it."""
    colours: dict[tuple[float, str], list[str]] = {}
    for pr in ctx.runs:
        for change in pr.run.changes:
            if change.name == ACTIVE_CONTROLLER:
                continue
            law = controller_of_node(change.node)
            text = f"{law.upper()}: {change.label}" if law else change.label
            colours.setdefault((change.t, text), []).append(pr.color)
    return [
        (t, text, used[0] if len(used) == 1 else "black")
        for (t, text), used in sorted(colours.items())
    ]


def window_values(
    ctx: FigureContext, column: str, window: tuple[float, float], reference: str | None = None
) -> list[np.ndarray]:
    """The values of ``column`` (and ``reference``) of every run inside ``window``."""
    series = [pr.log[column][window_mask(pr.log["t"], *window)] for pr in ctx.runs]
    if reference is not None:
        log = ctx.runs[0].log
        series.append(log[reference][window_mask(log["t"], *window)])
    return series


def steady_peak(ctx: FigureContext, column: str, quantile: float = 1.0) -> float:
    """Largest (or ``quantile`` of) ``|column|`` over the steady window, across runs."""
    peaks = []
    for pr in ctx.runs:
        y = np.abs(pr.log[column][pr.log["t"] >= ctx.metrics_start])
        y = y[np.isfinite(y)]
        if y.size:
            peaks.append(float(np.quantile(y, quantile)) if quantile < 1.0 else float(y.max()))
    return max(peaks, default=0.0)


def symlog_limits(low: float, high: float, bound: float) -> tuple[float, float]:
    """Limits of a symmetric-log axis linear within ``+-bound``: a side that goes beyond the
    bound ends at the next decade, so a labelled tick says how far the data go."""

    def out(value: float) -> float:
        return 10.0 ** math.ceil(math.log10(value)) if value > bound else value

    return -out(-low), out(high)


def symlog_ticks(bound: float, low: float, high: float) -> list[float]:
    """Ticks of a symmetric-log axis over ``[low, high]`` that is linear within ``+-bound``: 0,
    the bound and every decade beyond it, both signs (no power of ten inside the linear part)."""
    peak = max(-low, high, bound)
    first, last = math.floor(math.log10(bound)) + 1, math.floor(math.log10(peak))
    positive = [bound, *(10.0**k for k in range(first, last + 1))]
    ticks = [0.0, *positive, *(-v for v in positive)]
    return sorted(v for v in ticks if low <= v <= high)


def torque_average_window(period: float) -> float:
    """Averaging window of the torque mean: 1 ms, but at least 10 samples."""
    return max(TORQUE_AVERAGE_WINDOW, 10 * period)


def torque_zoom_window(ctx: FigureContext) -> tuple[float, float]:
    """20 ms, or ``TORQUE_ZOOM_SAMPLES`` samples of the finest run if that is shorter."""
    finest = min(pr.log.control_period for pr in ctx.runs)
    width = min(TORQUE_ZOOM_WINDOW, TORQUE_ZOOM_SAMPLES * finest)
    start = min(TORQUE_ZOOM_START, max(ctx.t_end - width, 0.0))
    return start, start + width
