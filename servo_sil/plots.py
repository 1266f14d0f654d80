"""Figures of the paper (Figs. 2-15) for one or more runs, and the metrics table beside them.

Every figure overlays all runs of one parameter set (case) on the same axes: angle with reference,
position error, velocity with reference, sliding variable with the +-eps band, switching gain,
control torque and the phase plot e2 vs e1, each with a zoomed inset where the curves overlap,
plus a 3 x 2 overview. Long runs (the paper's 1e-5 s step gives 200,000 samples) are drawn as
min/max envelopes, which look the same as the full trace at the figure's resolution, and the
torque gets a moving average over 1 ms on top of the raw (chattering) trace.

Matplotlib is used with the Agg backend; import this module only where plots are made.
"""

from __future__ import annotations

import io
import math
import textwrap
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, MaxNLocator

from servo_control.registry import ACCELERATION_GAIN, CONTROLLERS
from servo_sil.runs import LoadedRun, describe_gaps
from servo_sim.metrics import load_band_width, load_claims
from servo_sim.schedule import ACTIVE_CONTROLLER, controller_of_node

matplotlib.use("Agg")

#: Line colours of runs of no registered controller (a controller's own colour is its
#: registry entry's, servo_control.registry.ControllerKind.color).
SPARE_COLORS: tuple[str, ...] = ("tab:purple", "tab:orange", "tab:brown", "tab:cyan", "tab:olive")
LINE_STYLES: tuple[str, ...] = ("-", "--", ":", "-.")

#: Paper figure numbers per case.
PAPER_FIGURES: dict[str, dict[str, int]] = {
    "nominal": {
        "angle": 2, "position_error": 3, "velocity": 4, "sliding": 5,
        "gain": 6, "torque": 7, "phase": 8,
    },
    "perturbed": {
        "angle": 9, "position_error": 10, "velocity": 11, "sliding": 12,
        "gain": 13, "torque": 14, "phase": 15,
    },
}  # fmt: skip

CASE_TITLES: dict[str, str] = {
    "nominal": "nominal parameters (Table 1)",
    "perturbed": "parameters +15 %, T_L = 2.5 N m (Table 2)",
}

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

REFERENCE_STYLE: dict[str, Any] = {"color": "black", "linestyle": (0, (4, 2)), "linewidth": 1.0}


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


# --------------------------------------------------------------------------- data helpers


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


def nominal_inertia(run: LoadedRun) -> float:
    """J0 the SMC used: the bag's ``nominal_inertia`` setting, else Table 1 of ``config/``."""
    value = run.setting("nominal_inertia")
    if isinstance(value, (int, float)) and value > 0:
        return float(value)
    from servo_sim.parameters import load_parameters

    return float(load_parameters("plant_nominal")["inertia"])


def gain_torque(run: LoadedRun) -> np.ndarray:
    """The switching gain as a torque, N m: ``J0 K`` where a law's K is an acceleration
    (``gain_unit`` of its registry entry, rad/s^2: the law applies J0 K sgn)."""
    accelerations = [n for n, kind in CONTROLLERS.items() if kind.gain_unit == ACCELERATION_GAIN]
    factor = np.ones(len(run.log))
    scaled = np.isin(run.active.astype(str), accelerations)
    if scaled.any():
        factor[scaled] = nominal_inertia(run)
    return run.log["K"] * factor


def run_setting(runs: Sequence[LoadedRun], key: str, default: float) -> float:
    """A numeric setting shared by the runs' metadata (the first one found), else ``default``."""
    for run in runs:
        value = run.setting(key)
        if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
            return float(value)
    return default


def surface_slope_default() -> float:
    """lambda of ``config/sliding_surface.yaml``."""
    from servo_sim.parameters import load_parameters

    return float(load_parameters("sliding_surface")["surface_slope"])


# --------------------------------------------------------------------------- grouping, styles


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
        band_width=run_setting(runs, "band_width", load_band_width()),
        surface_slope=run_setting(runs, "surface_slope", surface_slope_default()),
        metrics_start=claims.metrics_start,
        error_bound=claims.position_error_bound,
        t_end=max(float(np.nanmax(r.log["t"])) for r in runs),
    )


# --------------------------------------------------------------------------- drawing helpers

#: Inset size (axes fraction) and the corners it may go to (lower-left anchors).
INSET_SIZE: tuple[float, float] = (0.42, 0.34)
INSET_CORNERS: dict[str, tuple[float, float]] = {
    "upper left": (0.07, 0.61),
    "upper right": (0.55, 0.61),
    "lower left": (0.07, 0.08),
    "lower right": (0.55, 0.08),
}
#: Fraction of an inset's area that may hide data before room is made for it.
COVER_TOLERANCE = 0.01


def trace(
    ax: Axes, t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS, **style: Any
) -> None:
    """Plot ``y(t)`` decimated to ``max_points`` by min/max envelope."""
    td, yd = envelope(t, y, max_points)
    ax.plot(td, yd, **style)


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


#: Notes of insets, written by :func:`finish` once the inset is drawn.
_NOTES: weakref.WeakKeyDictionary[Axes, str] = weakref.WeakKeyDictionary()

#: Cells per side of the occupancy grid used to find empty corners.
GRID_CELLS = 120


def occupancy(ax: Axes) -> np.ndarray:
    """Which cells of a GRID_CELLS x GRID_CELLS grid over the axes the plotted lines pass through.

    Lines are followed segment by segment (densified to half a cell), so a fast transient with
    few samples counts as much as a dense cluster of the same extent.
    """
    grid = np.zeros((GRID_CELLS, GRID_CELLS), dtype=bool)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for line in ax.get_lines():
        xy = np.asarray(line.get_xydata(), dtype=float)
        if len(xy) == 0:
            continue
        px = (xy[:, 0] - x0) / (x1 - x0) * GRID_CELLS
        py = (xy[:, 1] - y0) / (y1 - y0) * GRID_CELLS
        if len(xy) > 1:
            dx, dy = np.diff(px), np.diff(py)
            steps = np.ceil(2.0 * np.hypot(dx, dy))
            steps = np.where(np.isfinite(steps), np.clip(steps, 1, 4 * GRID_CELLS), 1).astype(int)
            owner = np.repeat(np.arange(len(dx)), steps)
            offset = np.arange(len(owner)) - np.repeat(np.cumsum(steps) - steps, steps)
            fraction = offset / steps[owner]
            px = px[owner] + fraction * dx[owner]
            py = py[owner] + fraction * dy[owner]
        keep = np.isfinite(px) & np.isfinite(py)
        keep &= (px >= 0) & (px < GRID_CELLS) & (py >= 0) & (py < GRID_CELLS)
        grid[py[keep].astype(int), px[keep].astype(int)] = True
    return grid


def covered(grid: np.ndarray, box: Sequence[float], margin: float = 0.02) -> float:
    """Fraction of the cells of ``box`` (x0, y0, w, h in axes fractions, plus margin) with ink."""
    x0, y0, w, h = box
    n = grid.shape[0]
    c0, c1 = (max(0, int((x0 - margin) * n)), min(n, int(np.ceil((x0 + w + margin) * n))))
    r0, r1 = (max(0, int((y0 - margin) * n)), min(n, int(np.ceil((y0 + h + margin) * n))))
    cells = grid[r0:r1, c0:c1]
    return float(cells.mean()) if cells.size else 0.0


def compact_number(value: float, _position: object = None) -> str:
    """Short tick text without an offset: ``1.0002``, ``25``, ``-1.2e-4``."""
    if value == 0:
        return "0"
    magnitude = abs(value)
    if magnitude < 0.0095 or magnitude >= 1e5:
        mantissa, exponent = f"{value:.1e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{value:.6g}"


def make_room_on_top(ax: Axes, fraction: float) -> None:
    """Raise the upper y limit so the data fill only the lower ``1 - fraction`` of the axes."""
    low, high = ax.get_ylim()
    ax.set_ylim(low, low + (high - low) / max(1.0 - fraction, 0.2))


def inset_place(ax: Axes, size: tuple[float, float] = INSET_SIZE) -> tuple[list[float], str]:
    """Bounds and corner name of an inset that hides as little data as possible.

    The emptiest corner is used; if every corner would hide data, the y axis is extended so the
    upper left corner is empty.
    """
    grid = occupancy(ax)
    boxes = {name: [x, y, *size] for name, (x, y) in INSET_CORNERS.items()}
    scores = {name: covered(grid, box) for name, box in boxes.items()}
    best = min(boxes, key=lambda name: scores[name])
    if scores[best] > COVER_TOLERANCE:
        make_room_on_top(ax, size[1] + 0.08)
        best = "upper left"
    return boxes[best], best


def add_inset(
    ax: Axes,
    xlim: Sequence[float],
    ylim: Sequence[float],
    note: str = "",
    zoom: bool = True,
) -> tuple[Axes, str]:
    """An inset of ``xlim`` x ``ylim`` where it hides the least data; returns it and its corner.

    ``zoom`` draws the rectangle and connectors of a zoom; ``note`` is written inside the inset,
    in its emptiest corner, by :func:`finish` once the inset's data are drawn.
    """
    bounds, corner = inset_place(ax)
    inset = ax.inset_axes(tuple(bounds))  # type: ignore[arg-type]  # (x, y, width, height)
    inset.set_xlim(*xlim)
    inset.set_ylim(*ylim)
    inset.tick_params(labelsize=7, pad=1.5)
    inset.grid(True, alpha=0.3)
    for axis in (inset.xaxis, inset.yaxis):
        axis.set_major_locator(MaxNLocator(4))
        axis.set_major_formatter(FuncFormatter(compact_number))
    if note:
        _NOTES[inset] = note
    if zoom:
        ax.indicate_inset_zoom(inset, edgecolor="0.4", alpha=0.8)
    return inset, corner


def place_note(inset: Axes, note: str) -> None:
    """Write ``note`` in the corner of ``inset`` that hides the least of its data."""
    grid = occupancy(inset)
    width, height = 0.65, 0.16
    corners = {
        (0.98, 0.96, "right", "top"): (1.0 - width, 1.0 - height),
        (0.02, 0.96, "left", "top"): (0.0, 1.0 - height),
        (0.98, 0.04, "right", "bottom"): (1.0 - width, 0.0),
        (0.02, 0.04, "left", "bottom"): (0.0, 0.0),
    }
    x, y, ha, va = min(
        corners, key=lambda c: covered(grid, [*corners[c], width, height], margin=0.0)
    )
    inset.text(
        x, y, note, transform=inset.transAxes, fontsize=7, ha=ha, va=va, zorder=10,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0},
    )  # fmt: skip


def legend_place(ax: Axes, taken: str | None, entries: int) -> str:
    """The corner for a legend of ``entries`` lines that hides the least data and no inset."""
    grid = occupancy(ax)
    width, height = 0.3, min(0.07 * entries + 0.03, 0.6)
    anchors = {
        "upper right": (0.99 - width, 0.99 - height),
        "upper left": (0.01, 0.99 - height),
        "lower right": (0.99 - width, 0.01),
        "lower left": (0.01, 0.01),
    }
    free = [name for name in anchors if name != taken]
    return min(free, key=lambda n: covered(grid, [*anchors[n], width, height], margin=0.0))


def switch_times(run: LoadedRun) -> list[tuple[float, str]]:
    """``(t, controller)`` of every runtime swap: the first sample of the new controller."""
    active = run.active.astype(str)
    changes = np.flatnonzero(active[1:] != active[:-1]) + 1
    return [(float(run.log["t"][k]), active[k]) for k in changes if active[k]]


def mark_switches(ax: Axes, ctx: FigureContext) -> None:
    """A dotted vertical line, labelled, where a run swapped controllers."""
    for pr in ctx.runs:
        for t, name in switch_times(pr.run):
            ax.axvline(t, color=pr.color, linestyle=":", linewidth=1.0)
            ax.text(
                t, 0.01, f" to {name.upper()}", transform=ax.get_xaxis_transform(),
                color=pr.color, fontsize=7, ha="left", va="bottom",
            )  # fmt: skip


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


def mark_changes(ax: Axes, ctx: FigureContext) -> None:
    """A dash-dot vertical line, labelled at the top, where a parameter changed."""
    for i, (t, text, colour) in enumerate(change_marks(ctx)):
        ax.axvline(t, color=colour, linestyle="-.", linewidth=1.0, alpha=0.8)
        ax.text(
            t, 0.99 - 0.05 * (i % 4), f" {text}", transform=ax.get_xaxis_transform(),
            color=colour, fontsize=7, ha="left", va="top",
        )  # fmt: skip


def finish(
    ax: Axes,
    ylabel: str,
    xlabel: str = "time t (s)",
    taken: str | None = None,
    fontsize: float = 8,
    ctx: FigureContext | None = None,
) -> None:
    """Axis labels, grid, controller swaps and a legend placed away from the data and inset."""
    if ctx is not None:
        mark_switches(ax, ctx)
        mark_changes(ax, ctx)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    for inset in ax.child_axes:
        if isinstance(inset, Axes) and inset in _NOTES:
            place_note(inset, _NOTES.pop(inset))
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        loc = legend_place(ax, taken, len(handles))
        ax.legend(loc=loc, fontsize=fontsize, framealpha=0.9)  # type: ignore[call-overload]


def _draw_window(
    ax: Axes,
    ctx: FigureContext,
    column: str,
    window: tuple[float, float],
    reference: str | None = None,
    steps: bool = False,
    values: Callable[[PlotRun], np.ndarray] | None = None,
    markers: bool = False,
) -> None:
    """Every run's ``column`` (or ``values(run)``) over ``window`` in an inset.

    ``markers`` marks the samples when there are few of them (at most 60 in the window).
    """
    if reference is not None:
        log = ctx.runs[0].log
        mask = window_mask(log["t"], *window)
        ax.plot(log["t"][mask], log[reference][mask], **REFERENCE_STYLE)
    for pr in ctx.runs:
        t = pr.log["t"]
        y = values(pr) if values is not None else pr.log[column]
        mask = window_mask(t, *window)
        style = pr.style(scale=0.8)
        if steps:
            style["drawstyle"] = "steps-post"
        if markers and np.count_nonzero(mask) <= 60:
            style.update(marker=".", markersize=3)
        trace(ax, t[mask], y[mask], max_points=MAX_POINTS // 2, **style)


def _window_values(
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


# --------------------------------------------------------------------------- panels


def draw_angle(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Angle x(t) of every run with the reference x_d(t) (Figs. 2, 9); inset: the first 35 ms."""
    first = ctx.runs[0].log
    trace(ax, first["t"], first["x_ref"], label="reference $x_d$", **REFERENCE_STYLE)
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["x"], label=pr.name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    ax.set_ylim(*padded_limits([first["x_ref"], *(pr.log["x"] for pr in ctx.runs)]))
    corner = None
    if inset:
        window = (0.0, min(0.035, ctx.t_end))
        limits = padded_limits(_window_values(ctx, "x", window, "x_ref"))
        sub, corner = add_inset(ax, window, limits, note="start: $e_1(0) = \\pi/3600$ rad")
        _draw_window(sub, ctx, "x", window, reference="x_ref")
    finish(ax, "angle x (rad)", taken=corner, ctx=ctx)


def draw_position_error(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Position error e1 = x - x_d (Figs. 3, 10), inset: the steady state with the 2.5e-4 bound."""
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["e1"], label=pr.name, **pr.style())
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_xlim(0.0, ctx.t_end)
    everything = [pr.log["e1"] for pr in ctx.runs]
    ax.set_ylim(*padded_limits(everything))
    peak = steady_peak(ctx, "e1")
    overall = max(float(np.nanmax(np.abs(e))) for e in everything)
    corner = None
    if inset and ctx.t_end > ctx.metrics_start and 0 < peak < 0.6 * overall:
        window = (ctx.metrics_start, ctx.t_end)
        limit = 1.2 * (max(peak, ctx.error_bound) if peak > 0.3 * ctx.error_bound else peak)
        note = f"$t \\geq {ctx.metrics_start:g}$ s"
        if limit >= ctx.error_bound:
            note += f"; dotted: $\\pm${compact_number(ctx.error_bound)} rad (paper)"
        sub, corner = add_inset(ax, window, (-limit, limit), note=note)
        _draw_window(sub, ctx, "e1", window)
        if limit >= ctx.error_bound:
            for sign in (-1, 1):
                sub.axhline(sign * ctx.error_bound, color="0.3", linestyle=":", linewidth=0.9)
    finish(ax, "position error $e_1 = x - x_d$ (rad)", taken=corner, ctx=ctx)


def draw_velocity(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Velocity x' with the reference x_d' (Figs. 4, 11); inset: the velocity error e2."""
    first = ctx.runs[0].log
    trace(ax, first["t"], first["v_ref"], label="reference $\\dot x_d$", **REFERENCE_STYLE)
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["v"], label=pr.name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    ax.set_ylim(*padded_limits([first["v_ref"], *(pr.log["v"] for pr in ctx.runs)]))
    corner = None
    if inset:
        # x' and x_d' overlap at this scale: the inset shows their difference instead.
        window = (0.0, ctx.t_end)
        limits = padded_limits(_window_values(ctx, "e2", window))
        sub, corner = add_inset(
            ax, window, limits, note="velocity error $e_2 = \\dot x - \\dot x_d$ (rad/s)",
            zoom=False,
        )  # fmt: skip
        sub.axhline(0.0, color="0.5", linewidth=0.6)
        _draw_window(sub, ctx, "e2", window)
    finish(ax, "velocity $\\dot x$ (rad/s)", taken=corner, ctx=ctx)


def draw_sliding(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Sliding variable s = e2 + lambda e1 with the band +-eps (Figs. 5, 12)."""
    eps = ctx.band_width
    ax.axhspan(-eps, eps, color="0.85", alpha=0.6, label=f"band $|s| \\leq \\epsilon$ = {eps:g}")
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["s"], label=pr.name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    low, high = padded_limits([pr.log["s"] for pr in ctx.runs], floor=1.5 * eps)
    ax.set_ylim(min(low, -1.45 * eps), max(high, 1.45 * eps))  # the band's edges always show
    corner = None
    if inset and ctx.t_end > ctx.metrics_start:
        # The steady state, scaled to where s actually is (most of it, not the rare spikes).
        start = ctx.metrics_start
        window = (start, min(start + 0.1, ctx.t_end))
        limit = 1.3 * max(steady_peak(ctx, "s", 0.999), 1e-6)
        if limit > 0.7 * eps:
            limit = max(limit, 1.3 * eps)
        low, high = ax.get_ylim()
        if limit <= 0.5 * max(-low, high):
            ylim = (-limit, limit)
            inside = "all of it inside" if limit < eps else "shaded:"
            note = f"$t \\geq {start:g}$ s, {inside} $|s| \\leq \\epsilon$"
        else:
            # s chatters across the whole band at every sample: zoom in time only.
            window = (start, min(start + SLIDING_ZOOM_WINDOW, ctx.t_end))
            wlow, whigh = padded_limits(_window_values(ctx, "s", window), floor=eps)
            ylim = (max(wlow, low), min(whigh, high))
            note = f"{(window[1] - window[0]) * 1e3:g} ms, shaded: $|s| \\leq \\epsilon$"
        sub, corner = add_inset(ax, window, ylim, note=note)
        sub.axhspan(-eps, eps, color="0.85", alpha=0.6)
        _draw_window(sub, ctx, "s", window, markers=True)
    finish(ax, "sliding variable $s = e_2 + \\lambda e_1$ (rad/s)", taken=corner, ctx=ctx)


def draw_gain(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Switching gain as a torque (Figs. 6, 13): ASMC K(t); SMC J0 K(e)."""
    scaled_any = False
    gains = [gain_torque(pr.run) for pr in ctx.runs]
    for pr, torque in zip(ctx.runs, gains, strict=True):
        scaled = ~np.isclose(torque, pr.log["K"], equal_nan=True)
        scaled_any |= bool(scaled.any())
        if scaled.all():
            name = f"{pr.name}: $J_0 K$"
        elif scaled.any():
            name = f"{pr.name}: K ($J_0 K$ where K is in rad/s$^2$)"
        else:
            name = f"{pr.name}: $K(t)$"
        trace(ax, pr.log["t"], torque, label=name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    low, high = padded_limits(gains)
    ax.set_ylim(min(0.0, low), high)
    corner = None
    if inset:
        window = (0.0, min(0.05, ctx.t_end))
        series = [
            g[window_mask(pr.log["t"], *window)] for pr, g in zip(ctx.runs, gains, strict=True)
        ]
        sub, corner = add_inset(ax, window, padded_limits(series), note="reaching phase")
        _draw_window(sub, ctx, "K", window, values=lambda pr: gain_torque(pr.run))
    label = "switching gain (N m)"
    if scaled_any:
        label += "\n$J_0 K$ for laws whose K is in rad/s$^2$"
    finish(ax, label, taken=corner, ctx=ctx)


def torque_average_window(period: float) -> float:
    """Averaging window of the torque mean: 1 ms, but at least 10 samples."""
    return max(TORQUE_AVERAGE_WINDOW, 10 * period)


def torque_zoom_window(ctx: FigureContext) -> tuple[float, float]:
    """20 ms, or ``TORQUE_ZOOM_SAMPLES`` samples of the finest run if that is shorter."""
    finest = min(pr.log.control_period for pr in ctx.runs)
    width = min(TORQUE_ZOOM_WINDOW, TORQUE_ZOOM_SAMPLES * finest)
    start = min(TORQUE_ZOOM_START, max(ctx.t_end - width, 0.0))
    return start, start + width


def draw_torque(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Control torque u (Figs. 7, 14): the raw trace (light), its running mean, and a zoom."""
    for pr in ctx.runs:
        t, u = pr.log["t"], pr.log["u"]
        width = torque_average_window(pr.log.control_period)
        samples = round(width / pr.log.control_period)
        trace(ax, t, u, label=f"{pr.name}, every sample", **pr.style(scale=0.45, alpha=0.3))
        trace(
            ax, t, moving_average(u, samples), label=f"{pr.name}, mean over {width * 1e3:g} ms",
            **pr.style(scale=1.1),
        )  # fmt: skip
    ax.set_xlim(0.0, ctx.t_end)
    ax.set_ylim(*padded_limits([pr.log["u"] for pr in ctx.runs]))
    corner = None
    if inset:
        window = torque_zoom_window(ctx)
        span = (window[1] - window[0]) * 1e3
        sub, corner = add_inset(
            ax, window, padded_limits(_window_values(ctx, "u", window)),
            note=f"{span:g} ms, every sample (held over Ts)",
        )  # fmt: skip
        _draw_window(sub, ctx, "u", window, steps=True)
    finish(ax, "control torque u (N m)", taken=corner, fontsize=7, ctx=ctx)


def draw_phase(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Phase plot e2 vs e1 with the sliding line s = 0 and the band (Figs. 8, 15)."""
    lam, eps = ctx.surface_slope, ctx.band_width
    e1_all = [pr.log["e1"] for pr in ctx.runs]
    e2_all = [pr.log["e2"] for pr in ctx.runs]
    for pr in ctx.runs:
        e1, e2 = pr.log["e1"], pr.log["e2"]
        ax.plot(e1, e2, label=pr.name, **pr.style(scale=0.7))
        ax.plot(e1[:1], e2[:1], marker="o", color=pr.color, markersize=4)
    xlim, ylim = padded_limits(e1_all), padded_limits(e2_all)
    line = np.linspace(*xlim, 50)
    ax.plot(line, -lam * line, color="0.3", linewidth=0.8, label="$s = 0$")
    ax.fill_between(line, -lam * line - eps, -lam * line + eps, color="0.85", alpha=0.6,
                    label="band $|s| \\leq \\epsilon$")  # fmt: skip
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    corner = None
    steady = [pr.log["t"] >= ctx.metrics_start for pr in ctx.runs]
    e1s = [e[m] for e, m in zip(e1_all, steady, strict=True)]
    e2s = [e[m] for e, m in zip(e2_all, steady, strict=True)]
    sx, sy = padded_limits(e1s), padded_limits(e2s)
    small = (sx[1] - sx[0]) < 0.5 * (xlim[1] - xlim[0]) or (sy[1] - sy[0]) < 0.5 * (
        ylim[1] - ylim[0]
    )
    if inset and small:
        sub, corner = add_inset(ax, sx, sy, note=f"$t \\geq {ctx.metrics_start:g}$ s")
        sub.fill_between(line, -lam * line - eps, -lam * line + eps, color="0.85", alpha=0.6)
        sub.plot(line, -lam * line, color="0.3", linewidth=0.8)
        for pr, a, b in zip(ctx.runs, e1s, e2s, strict=True):
            sub.plot(a, b, **pr.style(scale=0.5))
    finish(ax, "velocity error $e_2$ (rad/s)", xlabel="position error $e_1$ (rad)", taken=corner)


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the set: file name, title and the panel that draws it."""

    name: str
    title: str
    draw: Callable[[Axes, FigureContext, bool], None]


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("angle", "Angle vs. time", draw_angle),
    FigureSpec("position_error", "Position error vs. time", draw_position_error),
    FigureSpec("velocity", "Velocity vs. time", draw_velocity),
    FigureSpec("sliding", "Sliding variable s vs. time", draw_sliding),
    FigureSpec("gain", "Switching gain vs. time", draw_gain),
    FigureSpec("torque", "Control input u vs. time", draw_torque),
    FigureSpec("phase", "Phase plot e2 vs. e1", draw_phase),
)

OVERVIEW_PANELS: tuple[str, ...] = ("angle", "position_error", "sliding", "gain", "torque", "phase")


def figure_title(spec: FigureSpec, group: str, title: str | None) -> str:
    """``[title: ]Angle vs. time, nominal parameters (Table 1) (cf. paper Fig. 2)``."""
    parts = [f"{title}: {spec.title}" if title else spec.title]
    if group in CASE_TITLES:
        parts.append(CASE_TITLES[group])
    text = ", ".join(parts)
    number = PAPER_FIGURES.get(group, {}).get(spec.name)
    return f"{text}  (cf. paper Fig. {number})" if number else text


def save_figure(fig: Any, path: Path, dpi: int) -> None:
    """Save ``fig``; a PNG is reduced to a 256-colour palette (about a third of the size)."""
    if path.suffix.lower() != ".png":
        fig.savefig(path, dpi=dpi)
        return
    from PIL import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    with Image.open(buffer) as image:
        palette = image.convert("RGB").quantize(
            colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
        palette.save(path, optimize=True)


def mark_gaps(fig: Any, time_axes: Sequence[Axes], runs: Sequence[LoadedRun]) -> None:
    """Samples missing in any run: their spans shaded on the time axes and a red footnote that
    says how many, on which stream and where (``LoadedRun.gaps``)."""
    from servo_sil.runs import Gap, find_gaps

    notes = []
    for run in runs:
        streams = [f"{count} on {stream}" for stream, count in run.missing.items() if count]
        incomplete: tuple[Gap, ...] = find_gaps(run.log["t"], run.complete_mask())
        if not streams and not run.damaged:
            continue
        where = describe_gaps(incomplete).removeprefix(": ")
        damaged = len(run.metadata.get("damage", []))
        notes.append(
            f"{run.label}: samples missing ({', '.join(streams)}), {where}"
            + (f"; {damaged} damaged part(s) of the bag skipped" if damaged else "")
        )
        half = 0.5 * run.log.control_period
        for ax, gap in ((ax, gap) for ax in time_axes for gap in incomplete):
            ax.axvspan(gap.start - half, gap.end + half, color="tab:red", alpha=0.15, lw=0)
    if notes:
        lines = textwrap.wrap("shaded: " + "; ".join(notes), 190, max_lines=2)
        fig.subplots_adjust(bottom=fig.subplotpars.bottom + 0.03 * len(lines))
        fig.text(0.005, 0.004, "\n".join(lines), fontsize=6.5, color="tab:red", ha="left",
                 va="bottom")  # fmt: skip


def plot_group(
    runs: Sequence[LoadedRun], group: str, out: Path, fmt: str = "png", title: str | None = None
) -> list[Path]:
    """Write every figure of one case (and its overview) for ``runs``; returns the paths."""
    ctx = context_of(runs)
    written = []
    with matplotlib.rc_context(_STYLE):
        for spec in FIGURES:
            fig = Figure(figsize=(8.0, 4.6))
            ax = fig.subplots()
            # Fixed margins: constrained layout would double the rendering time.
            fig.subplots_adjust(left=0.095, right=0.985, bottom=0.1, top=0.935)
            spec.draw(ax, ctx, True)
            mark_gaps(fig, [ax] if spec.name != "phase" else [], runs)
            ax.set_title(figure_title(spec, group, title), fontsize=10)
            path = out / f"{group}_{spec.name}.{fmt}"
            save_figure(fig, path, dpi=110)
            written.append(path)
        by_name = {spec.name: spec for spec in FIGURES}
        fig = Figure(figsize=(13.0, 11.0))
        axes = fig.subplots(3, 2)
        fig.subplots_adjust(left=0.065, right=0.99, bottom=0.05, top=0.945, wspace=0.2, hspace=0.3)
        for ax, name in zip(axes.ravel(), OVERVIEW_PANELS, strict=True):
            by_name[name].draw(ax, ctx, True)
            ax.set_title(by_name[name].title, fontsize=10)
        panels = zip(axes.ravel(), OVERVIEW_PANELS, strict=True)
        mark_gaps(fig, [ax for ax, name in panels if name != "phase"], runs)
        heading = CASE_TITLES.get(group, group)
        names = ", ".join(pr.name for pr in ctx.runs)
        fig.suptitle(f"{title + ': ' if title else ''}{names}; {heading}", fontsize=12)
        path = out / f"{group}_overview.{fmt}"
        save_figure(fig, path, dpi=90)
        written.append(path)
    return written


#: Window of the recovery figure around a change: this long before it, and after it at most.
CHANGE_WINDOW_BEFORE = 0.1
CHANGE_WINDOW_AFTER = 0.5


def plot_changes(
    runs: Sequence[LoadedRun], group: str, out: Path, fmt: str = "png", title: str | None = None
) -> list[Path]:
    """``<group>_changes``: |e1| of every run around each parameter change (up to 3 changes,
    switches aside), on a symmetric log scale that is linear within the paper's bound, with the
    bound drawn and each run's recovery time (``metrics.change_metrics``) in the legend."""
    from servo_sim.metrics import change_metrics

    ctx = context_of(runs)
    marks = change_marks(ctx)
    if not marks:
        return []
    times = sorted({t for t, _, _ in marks})[:3]
    texts = {t: "; ".join(text for tt, text, _ in marks if tt == t) for t in times}
    with matplotlib.rc_context(_STYLE):
        height = 0.9 + 3.3 * len(times)
        fig = Figure(figsize=(8.0, height))
        axes = np.atleast_1d(fig.subplots(len(times), 1))
        fig.subplots_adjust(left=0.11, right=0.985, bottom=0.45 / height, top=1 - 0.95 / height,
                            hspace=0.5)  # fmt: skip
        for ax, t in zip(axes, times, strict=True):
            window = (max(0.0, t - CHANGE_WINDOW_BEFORE), min(ctx.t_end, t + CHANGE_WINDOW_AFTER))
            for pr in ctx.runs:
                log = pr.log
                change_times = sorted({c.t for c in pr.run.changes if c.name != ACTIVE_CONTROLLER})
                response = {r["t"]: r for r in change_metrics(log["t"], log["e1"], change_times)}
                recovery = response.get(t, {}).get("recovery_time")
                how = (
                    "not within the bound at the end" if recovery is None
                    else "never left the bound" if recovery == 0.0
                    else f"back within the bound after {recovery:g} s"
                )  # fmt: skip
                mask = window_mask(log["t"], *window)
                ax.plot(log["t"][mask], log["e1"][mask], label=f"{pr.name}: {how}",
                        **pr.style())  # fmt: skip
            for sign in (-1, 1):
                ax.axhline(sign * ctx.error_bound, color="0.3", linestyle=":", linewidth=0.9)
            ax.axvline(t, color="black", linestyle="-.", linewidth=1.0)
            ax.set_yscale("symlog", linthresh=ctx.error_bound, linscale=1.5)
            ax.set_xlim(*window)
            ax.set_title(f"{texts[t]} at t = {t:g} s", fontsize=10)
            ax.set_xlabel("time t (s)")
            ax.set_ylabel("$e_1$ (rad), symlog")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
        heading = CASE_TITLES.get(group, group)
        fig.suptitle(
            f"{title + ': ' if title else ''}position error around each parameter change\n"
            f"{heading}; dotted: $\\pm${compact_number(ctx.error_bound)} rad (paper's bound)",
            fontsize=10,
        )
        path = out / f"{group}_changes.{fmt}"
        save_figure(fig, path, dpi=110)
    return [path]


_STYLE: dict[Any, Any] = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "agg.path.chunksize": 20000,
    "path.simplify": True,
}


def plot_runs(
    runs: Sequence[LoadedRun], out: str | Path, fmt: str = "png", title: str | None = None
) -> list[Path]:
    """All figures for ``runs``, one set per case, in ``out`` (created if needed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for group, members in group_by_case(runs).items():
        written += plot_group(members, group, out, fmt, title)
        written += plot_changes(members, group, out, fmt, title)
    return written
