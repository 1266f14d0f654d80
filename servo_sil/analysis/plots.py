"""Figures of the paper (Figs. 2-15) for one or more runs, and the metrics table beside them.

Every figure overlays all runs of one parameter set (case) on the same axes: angle with reference,
position error with the paper's bound, velocity with reference, sliding variable with the +-eps
band, switching gain and control torque, each with a zoomed inset where the curves overlap; the
phase plot e2 vs e1 gives each run a panel of its own on shared scales (overlaid, the limit cycles
hide each other), plus a 3 x 2 overview. Long runs (the paper's 1e-5 s step gives 200,000
samples) are drawn as min/max envelopes, which look the same as the full trace at the figure's
resolution, and the torque gets a moving average over 1 ms on top of the raw (chattering) trace.

The drawing only: the arrays come from :mod:`servo_sil.analysis.plot_data`, the places of the
insets and legends from :mod:`servo_sil.analysis.placement`. Matplotlib is used with the Agg
backend; import this module only where plots are made.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, MaxNLocator, SymmetricalLogLocator

from servo_sil.analysis.placement import (
    Inset,
    add_inset,
    compact_number,
    legend_place,
    place_note,
)
from servo_sil.analysis.plot_data import (
    MAX_POINTS,
    SLIDING_ZOOM_WINDOW,
    FigureContext,
    PlotRun,
    change_marks,
    context_of,
    difference_lines,
    envelope,
    gain_torque,
    group_by_case,
    moving_average,
    padded_limits,
    panel_grid,
    phase_limits,
    phase_zoom,
    rate_text,
    steady_peak,
    switch_times,
    symlog_limits,
    symlog_ticks,
    torque_average_window,
    torque_zoom_window,
    window_mask,
    window_values,
)
from servo_sil.analysis.runs import Gap, LoadedRun, describe_gaps, find_gaps
from servo_sim.schedule import ACTIVE_CONTROLLER

matplotlib.use("Agg")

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

#: The reference is drawn over the runs (zorder): a law that tracks it exactly would hide it.
REFERENCE_STYLE: dict[str, Any] = {
    "color": "black",
    "linestyle": (0, (4, 2)),
    "linewidth": 1.0,
    "zorder": 3,
}


# --------------------------------------------------------------------------- drawing helpers


def trace(
    ax: Axes, t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS, **style: Any
) -> None:
    """Plot ``y(t)`` decimated to ``max_points`` by min/max envelope."""
    td, yd = envelope(t, y, max_points)
    ax.plot(td, yd, **style)


def mark_switches(ax: Axes, ctx: FigureContext) -> None:
    """A dotted vertical line, labelled, where a run swapped controllers."""
    for pr in ctx.runs:
        for t, name in switch_times(pr.run):
            ax.axvline(t, color=pr.color, linestyle=":", linewidth=1.0)
            ax.text(
                t,
                0.01,
                f" to {name.upper()}",
                transform=ax.get_xaxis_transform(),
                color=pr.color,
                fontsize=7,
                ha="left",
                va="bottom",
            )


def mark_changes(ax: Axes, ctx: FigureContext) -> None:
    """A dash-dot vertical line, labelled at the top, where a parameter changed."""
    for i, (t, text, colour) in enumerate(change_marks(ctx)):
        ax.axvline(t, color=colour, linestyle="-.", linewidth=1.0, alpha=0.8)
        ax.text(
            t,
            0.99 - 0.05 * (i % 4),
            f" {text}",
            transform=ax.get_xaxis_transform(),
            color=colour,
            fontsize=7,
            ha="left",
            va="top",
        )


def finish(
    ax: Axes,
    ylabel: str,
    xlabel: str = "time t (s)",
    inset: Inset | None = None,
    fontsize: float = 8,
    ctx: FigureContext | None = None,
    grow: bool = True,
) -> None:
    """Axis labels, grid, controller swaps, the inset's note and a legend placed away from the
    data and the inset (``grow``: the y axis may grow to make room for it, see
    :func:`~servo_sil.analysis.placement.legend_place`)."""
    if ctx is not None:
        mark_switches(ax, ctx)
        mark_changes(ax, ctx)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if inset is not None and inset.note:
        place_note(inset.axes, inset.note)
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        taken = None if inset is None else inset.corner
        loc = legend_place(ax, taken, len(handles), grow=grow)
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


# --------------------------------------------------------------------------- panels


def draw_with_reference(
    ax: Axes, ctx: FigureContext, column: str, reference: str, label: str
) -> None:
    """Every run's ``column`` over the whole run, with the ``reference`` column dashed."""
    first = ctx.runs[0].log
    trace(ax, first["t"], first[reference], label=label, **REFERENCE_STYLE)
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log[column], label=pr.name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    ax.set_ylim(*padded_limits([first[reference], *(pr.log[column] for pr in ctx.runs)]))


def draw_angle(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Angle x(t) of every run with the reference x_d(t) (Figs. 2, 9); inset: the first 35 ms."""
    draw_with_reference(ax, ctx, "x", "x_ref", "reference $x_d$")
    placed: Inset | None = None
    if inset:
        window = (0.0, min(0.035, ctx.t_end))
        limits = padded_limits(window_values(ctx, "x", window, "x_ref"))
        placed = add_inset(ax, window, limits, note="start: $e_1(0) = \\pi/3600$ rad")
        sub = placed.axes
        _draw_window(sub, ctx, "x", window, reference="x_ref")
    finish(ax, "angle x (rad)", inset=placed, ctx=ctx)


def draw_position_error(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Position error e1 = x - x_d (Figs. 3, 10), inset: the steady state with the 2.5e-4 bound."""
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["e1"], label=pr.name, **pr.style())
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_xlim(0.0, ctx.t_end)
    everything = [pr.log["e1"] for pr in ctx.runs]
    ax.set_ylim(*padded_limits(everything))
    if ctx.t_end > ctx.metrics_start:  # the claim: |e1| within the bound from metrics_start on
        ax.hlines(
            [-ctx.error_bound, ctx.error_bound],
            ctx.metrics_start,
            ctx.t_end,
            color="0.2",
            linestyle=":",
            linewidth=1.0,
            label=f"paper's bound $\\pm${compact_number(ctx.error_bound)} rad",
        )
    peak = steady_peak(ctx, "e1")
    overall = max(float(np.nanmax(np.abs(e))) for e in everything)
    placed: Inset | None = None
    if inset and ctx.t_end > ctx.metrics_start and 0 < peak < 0.6 * overall:
        window = (ctx.metrics_start, ctx.t_end)
        limit = 1.2 * (max(peak, ctx.error_bound) if peak > 0.3 * ctx.error_bound else peak)
        note = f"$t \\geq {ctx.metrics_start:g}$ s"
        if limit >= ctx.error_bound:
            note += f"; dotted: $\\pm${compact_number(ctx.error_bound)} rad (paper)"
        placed = add_inset(ax, window, (-limit, limit), note=note)
        sub = placed.axes
        _draw_window(sub, ctx, "e1", window)
        if limit >= ctx.error_bound:
            for sign in (-1, 1):
                sub.axhline(sign * ctx.error_bound, color="0.3", linestyle=":", linewidth=0.9)
    finish(ax, "position error $e_1 = x - x_d$ (rad)", inset=placed, ctx=ctx)


def draw_velocity(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Velocity x' with the reference x_d' (Figs. 4, 11); inset: the velocity error e2."""
    draw_with_reference(ax, ctx, "v", "v_ref", "reference $\\dot x_d$")
    placed: Inset | None = None
    if inset:
        # x' and x_d' overlap at this scale: the inset shows their difference instead.
        window = (0.0, ctx.t_end)
        limits = padded_limits(window_values(ctx, "e2", window))
        placed = add_inset(
            ax,
            window,
            limits,
            note="velocity error $e_2 = \\dot x - \\dot x_d$ (rad/s)",
            zoom=False,
        )
        sub = placed.axes
        sub.axhline(0.0, color="0.5", linewidth=0.6)
        _draw_window(sub, ctx, "e2", window)
    finish(ax, "velocity $\\dot x$ (rad/s)", inset=placed, ctx=ctx)


def draw_sliding(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Sliding variable s = e2 + lambda e1 with the band +-eps (Figs. 5, 12)."""
    eps = ctx.band_width
    ax.axhspan(-eps, eps, color="0.85", alpha=0.6, label=f"band $|s| \\leq \\epsilon$ = {eps:g}")
    for pr in ctx.runs:
        trace(ax, pr.log["t"], pr.log["s"], label=pr.name, **pr.style())
    ax.set_xlim(0.0, ctx.t_end)
    low, high = padded_limits([pr.log["s"] for pr in ctx.runs], floor=1.5 * eps)
    ax.set_ylim(min(low, -1.45 * eps), max(high, 1.45 * eps))  # the band's edges always show
    placed: Inset | None = None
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
            wlow, whigh = padded_limits(window_values(ctx, "s", window), floor=eps)
            ylim = (max(wlow, low), min(whigh, high))
            note = f"{(window[1] - window[0]) * 1e3:g} ms, shaded: $|s| \\leq \\epsilon$"
        placed = add_inset(ax, window, ylim, note=note)
        sub = placed.axes
        sub.axhspan(-eps, eps, color="0.85", alpha=0.6)
        _draw_window(sub, ctx, "s", window, markers=True)
    finish(ax, "sliding variable $s = e_2 + \\lambda e_1$ (rad/s)", inset=placed, ctx=ctx)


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
    placed: Inset | None = None
    if inset:
        window = (0.0, min(0.05, ctx.t_end))
        series = [
            g[window_mask(pr.log["t"], *window)] for pr, g in zip(ctx.runs, gains, strict=True)
        ]
        placed = add_inset(ax, window, padded_limits(series), note="reaching phase")
        sub = placed.axes
        _draw_window(sub, ctx, "K", window, values=lambda pr: gain_torque(pr.run))
    label = "switching gain (N m)"
    if scaled_any:
        label += "\n$J_0 K$ for laws whose K is in rad/s$^2$"
    finish(ax, label, inset=placed, ctx=ctx)


def draw_torque(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Control torque u (Figs. 7, 14): the raw trace (light), its running mean, and a zoom."""
    for pr in ctx.runs:
        t, u = pr.log["t"], pr.log["u"]
        width = torque_average_window(pr.log.control_period)
        samples = round(width / pr.log.control_period)
        trace(ax, t, u, label=f"{pr.name}, every sample", **pr.style(scale=0.45, alpha=0.3))
        trace(
            ax,
            t,
            moving_average(u, samples),
            label=f"{pr.name}, mean over {width * 1e3:g} ms",
            **pr.style(scale=1.1),
        )
    ax.set_xlim(0.0, ctx.t_end)
    ax.set_ylim(*padded_limits([pr.log["u"] for pr in ctx.runs]))
    placed: Inset | None = None
    if inset:
        window = torque_zoom_window(ctx)
        span = (window[1] - window[0]) * 1e3
        placed = add_inset(
            ax,
            window,
            padded_limits(window_values(ctx, "u", window)),
            note=f"{span:g} ms, every sample (held over Ts)",
        )
        sub = placed.axes
        _draw_window(sub, ctx, "u", window, steps=True)
    finish(ax, "control torque u (N m)", inset=placed, fontsize=7, ctx=ctx)


def phase_panels(ax: Axes, count: int, key: str) -> list[Axes]:
    """``count`` panels in the place of ``ax``, rows of :data:`PHASE_COLUMNS` (``ax`` itself
    for one); ``ax`` keeps its title and shows ``key`` (what the lines are) below it: a legend
    inside a panel this small would hide its data."""
    if count == 1:
        return [ax]
    ax.set_axis_off()
    ax.text(0.5, 1.0, key, transform=ax.transAxes, ha="center", va="top", fontsize=7.5)
    rows, cols = panel_grid(count)
    gap_x, gap_y, top = 0.05, 0.2, 0.86  # axes fractions: between panels, room for the titles
    width = (1.0 - gap_x * (cols - 1)) / cols
    height = (top - gap_y * (rows - 1)) / rows
    return [
        ax.inset_axes((c * (width + gap_x), top - (r + 1) * height - r * gap_y, width, height))
        for r, c in (divmod(i, cols) for i in range(count))
    ]


def draw_surface(ax: Axes, line: np.ndarray, ctx: FigureContext, labelled: bool) -> None:
    """The sliding line s = 0 and the band |s| <= eps over the e1 values ``line``."""
    lam, eps = ctx.surface_slope, ctx.band_width
    ax.fill_between(
        line,
        -lam * line - eps,
        -lam * line + eps,
        color="0.85",
        alpha=0.6,
        label=f"band $|s| \\leq \\epsilon$ = {eps:g}" if labelled else None,
    )
    ax.plot(line, -lam * line, color="0.3", linewidth=0.8, label="$s = 0$" if labelled else None)


def draw_phase_run(
    ax: Axes,
    ctx: FigureContext,
    pr: PlotRun,
    limits: tuple[tuple[float, float], tuple[float, float]],
    inset: bool,
    labelled: bool,
) -> Inset | None:
    """One run's e2 vs e1 on the shared ``limits``, its start marked, and a zoom on its steady
    state where that is small on this scale."""
    xlim, ylim = limits
    line = np.linspace(xlim[0], xlim[1], 50)
    draw_surface(ax, line, ctx, labelled)
    e1, e2 = pr.log["e1"], pr.log["e2"]
    ax.plot(e1, e2, **pr.style(scale=0.7, **({"label": pr.name} if len(ctx.runs) == 1 else {})))
    ax.plot(e1[:1], e2[:1], marker="o", color=pr.color, markersize=4, linestyle="none")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    zoom = phase_zoom(pr, ctx.metrics_start, xlim, ylim) if inset else None
    if zoom is None:
        return None
    # Shared limits stay shared: the inset goes to the emptiest corner, the axes do not grow.
    note = f"$t \\geq {ctx.metrics_start:g}$ s"
    placed = add_inset(ax, *zoom, note=note, grow=len(ctx.runs) == 1)
    if len(ctx.runs) > 1:  # a small panel: fewer ticks, or their labels run into each other
        placed.axes.xaxis.set_major_locator(MaxNLocator(2))
        placed.axes.yaxis.set_major_locator(MaxNLocator(3))
    draw_surface(placed.axes, line, ctx, labelled=False)
    steady = pr.log["t"] >= ctx.metrics_start
    placed.axes.plot(e1[steady], e2[steady], **pr.style(scale=0.5))
    return placed


def draw_phase(ax: Axes, ctx: FigureContext, inset: bool = True) -> None:
    """Phase plot e2 vs e1 (Figs. 8, 15): one panel per run, all on the same scales, each with
    the sliding line s = 0 and the band |s| <= eps; o marks the start."""
    limits = phase_limits(ctx)
    key = f"grey line: $s = 0$; shaded: $|s| \\leq \\epsilon$ = {ctx.band_width:g}; o: start"
    panels = phase_panels(ax, len(ctx.runs), key)
    cols = panel_grid(len(panels))[1]
    for i, (panel, pr) in enumerate(zip(panels, ctx.runs, strict=True)):
        placed = draw_phase_run(panel, ctx, pr, limits, inset, labelled=len(panels) == 1)
        if len(panels) > 1:
            panel.set_title(pr.name, color=pr.color, fontsize=9, pad=3)
            for axis in (panel.xaxis, panel.yaxis):
                axis.set_major_locator(MaxNLocator(4))
                axis.set_major_formatter(FuncFormatter(compact_number))
        ylabel = "velocity error $e_2$ (rad/s)" if i % cols == 0 else ""
        if ylabel == "":
            panel.tick_params(labelleft=False)
        xlabel = "position error $e_1$ (rad)"
        finish(panel, ylabel, xlabel, inset=placed, fontsize=7, grow=len(panels) == 1)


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


def figure_title(spec: FigureSpec, group: str, title: str | None, rate: str = "") -> str:
    """``[title: ]Angle vs. time, nominal parameters (Table 1), Ts = 1 ms (cf. paper Fig. 2)``
    (``rate``: :func:`~servo_sil.analysis.plot_data.rate_text`)."""
    parts = [f"{title}: {spec.title}" if title else spec.title]
    if group in CASE_TITLES:
        parts.append(CASE_TITLES[group])
    text = ", ".join([*parts, *([rate] if rate else [])])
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


def figure_heading(ctx: FigureContext, title: str) -> str:
    """A figure's title, with a line per run whose values differ from its case (if any)."""
    lines = difference_lines(ctx)
    return "\n".join([title, *(f"differs from config/: {line}" for line in lines)])


def plot_panel(
    spec: FigureSpec, ctx: FigureContext, group: str, path: Path, title: str | None
) -> None:
    """One figure of the set, drawn and saved."""
    fig = Figure(figsize=(8.0, 4.6))
    ax = fig.subplots()
    # Fixed margins: constrained layout would double the rendering time.
    top = 0.935 - 0.045 * len(difference_lines(ctx))
    fig.subplots_adjust(left=0.095, right=0.985, bottom=0.1, top=top)
    spec.draw(ax, ctx, True)
    mark_gaps(fig, [ax] if spec.name != "phase" else [], [pr.run for pr in ctx.runs])
    heading = figure_title(spec, group, title, rate_text(ctx))
    ax.set_title(figure_heading(ctx, heading), fontsize=10)
    save_figure(fig, path, dpi=110)


def plot_overview(ctx: FigureContext, group: str, path: Path, title: str | None) -> None:
    """The 3 x 2 overview of a figure set, drawn and saved."""
    by_name = {spec.name: spec for spec in FIGURES}
    fig = Figure(figsize=(13.0, 11.0))
    axes = fig.subplots(3, 2)
    top = 0.945 - 0.02 * len(difference_lines(ctx))
    fig.subplots_adjust(left=0.065, right=0.99, bottom=0.05, top=top, wspace=0.2, hspace=0.3)
    for ax, name in zip(axes.ravel(), OVERVIEW_PANELS, strict=True):
        by_name[name].draw(ax, ctx, True)
        ax.set_title(by_name[name].title, fontsize=10)
    panels = zip(axes.ravel(), OVERVIEW_PANELS, strict=True)
    time_axes = [ax for ax, name in panels if name != "phase"]
    mark_gaps(fig, time_axes, [pr.run for pr in ctx.runs])
    heading = CASE_TITLES.get(group, group)
    names = ", ".join(pr.name for pr in ctx.runs)
    rate = rate_text(ctx)
    text = f"{title + ': ' if title else ''}{names}; {heading}{'; ' + rate if rate else ''}"
    fig.suptitle(figure_heading(ctx, text), fontsize=12)
    save_figure(fig, path, dpi=90)


def mark_gaps(fig: Any, time_axes: Sequence[Axes], runs: Sequence[LoadedRun]) -> None:
    """Samples missing in any run: their spans shaded on the time axes and a red footnote that
    says how many, on which stream and where (``LoadedRun.gaps``)."""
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
        text = "\n".join(lines)
        fig.text(0.005, 0.004, text, fontsize=6.5, color="tab:red", ha="left", va="bottom")


def plot_group(
    runs: Sequence[LoadedRun], group: str, out: Path, fmt: str = "png", title: str | None = None
) -> list[Path]:
    """Write every figure of one case (and its overview) for ``runs``; returns the paths."""
    ctx = context_of(runs)
    written = []
    with matplotlib.rc_context(_STYLE):
        for spec in FIGURES:
            path = out / f"{group}_{spec.name}.{fmt}"
            plot_panel(spec, ctx, group, path, title)
            written.append(path)
        path = out / f"{group}_overview.{fmt}"
        plot_overview(ctx, group, path, title)
        written.append(path)
    return written


#: Window of the recovery figure around a change: this long before it, and after it at most.
CHANGE_WINDOW_BEFORE = 0.1
CHANGE_WINDOW_AFTER = 0.5


def recovery_text(run: PlotRun, t: float) -> str:
    """How a run's |e1| came back within the paper's bound after the change at ``t``."""
    from servo_sim.metrics import change_metrics

    log = run.log
    change_times = sorted({c.t for c in run.run.changes if c.name != ACTIVE_CONTROLLER})
    response = {r["t"]: r for r in change_metrics(log["t"], log["e1"], change_times)}
    recovery = response.get(t, {}).get("recovery_time")
    if recovery is None:
        return "not within the bound at the end"
    if recovery == 0.0:
        return "never left the bound"
    return f"back within the bound after {recovery:g} s"


def draw_change(ax: Axes, ctx: FigureContext, t: float, text: str) -> None:
    """|e1| of every run around the change at ``t`` (symmetric log, linear within the bound)."""
    window = (max(0.0, t - CHANGE_WINDOW_BEFORE), min(ctx.t_end, t + CHANGE_WINDOW_AFTER))
    for pr in ctx.runs:
        mask = window_mask(pr.log["t"], *window)
        label = f"{pr.name}: {recovery_text(pr, t)}"
        ax.plot(pr.log["t"][mask], pr.log["e1"][mask], label=label, **pr.style())
    for sign in (-1, 1):
        ax.axhline(sign * ctx.error_bound, color="0.3", linestyle=":", linewidth=0.9)
    ax.axvline(t, color="black", linestyle="-.", linewidth=1.0)
    ax.set_yscale("symlog", linthresh=ctx.error_bound, linscale=1.5)
    ax.set_xlim(*window)
    ax.set_ylim(*symlog_limits(*ax.get_ylim(), ctx.error_bound))
    ax.set_title(f"{text} at t = {t:g} s", fontsize=10)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("$e_1$ (rad): linear within $\\pm$bound, log outside")
    loc = legend_place(ax, None, len(ctx.runs), width=0.45, grow=True)
    ax.legend(loc=loc, fontsize=8, framealpha=0.9)  # type: ignore[call-overload]
    low, high = ax.get_ylim()
    ax.set_yticks(symlog_ticks(ctx.error_bound, low, high))
    ax.yaxis.set_major_formatter(FuncFormatter(compact_number))
    ax.yaxis.set_minor_locator(
        SymmetricalLogLocator(
            linthresh=ctx.error_bound, base=10.0, subs=[float(k) for k in range(2, 10)]
        )
    )
    ax.grid(True, alpha=0.3)


def plot_changes(
    runs: Sequence[LoadedRun], group: str, out: Path, fmt: str = "png", title: str | None = None
) -> list[Path]:
    """``<group>_changes``: |e1| of every run around each parameter change (up to 3 changes,
    switches aside), on a symmetric log scale that is linear within the paper's bound, with the
    bound drawn and each run's recovery time (``metrics.change_metrics``) in the legend."""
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
        top = 1 - 0.95 / height
        fig.subplots_adjust(left=0.11, right=0.985, bottom=0.45 / height, top=top, hspace=0.5)
        for ax, t in zip(axes, times, strict=True):
            draw_change(ax, ctx, t, texts[t])
        heading = CASE_TITLES.get(group, group)
        bound = compact_number(ctx.error_bound)
        fig.suptitle(
            f"{title + ': ' if title else ''}position error around each parameter change\n"
            f"{heading}; dotted: $\\pm${bound} rad (paper's bound)",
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
