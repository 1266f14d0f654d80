"""Where an inset, its note and a legend go on an axes: the corner that hides the least data.

The axes are divided into a grid of cells, and a cell counts as taken when a plotted line passes
through it (:func:`occupancy`); each candidate box is scored by the share of its cells that are
taken. An inset carries its note (:class:`Inset`) until the panel is finished and its data are
drawn: :func:`place_note` then writes it where it hides the least of them. Nothing is kept
between calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.ticker import FuncFormatter, MaxNLocator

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


#: Cells per side of the occupancy grid used to find empty corners.
GRID_CELLS = 120


def occupancy(ax: Axes) -> np.ndarray:
    """Which cells of a GRID_CELLS x GRID_CELLS grid over the axes the plotted lines pass through.

    Lines are followed segment by segment (densified to half a cell), so a fast transient with
    few samples counts as much as a dense cluster of the same extent.
    """
    grid = np.zeros((GRID_CELLS, GRID_CELLS), dtype=bool)
    to_axes = ax.transScale + ax.transLimits  # data to axes fractions, log scales included
    for line in ax.get_lines():
        xy = np.asarray(line.get_xydata(), dtype=float)
        if len(xy) == 0:
            continue
        fractions = to_axes.transform(xy)
        px, py = fractions[:, 0] * GRID_CELLS, fractions[:, 1] * GRID_CELLS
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
    """Raise the upper y limit so the data fill only the lower ``1 - fraction`` of the axes (on
    the axis' scale: a log axis gains decades)."""
    scale = ax.yaxis.get_transform()
    low, high = scale.transform(np.array(ax.get_ylim()))
    top = low + (high - low) / max(1.0 - fraction, 0.2)
    ax.set_ylim(ax.get_ylim()[0], float(scale.inverted().transform(np.array([top]))[0]))


def inset_place(
    ax: Axes, size: tuple[float, float] = INSET_SIZE, grow: bool = True
) -> tuple[list[float], str]:
    """Bounds and corner name of an inset that hides as little data as possible.

    The emptiest corner is used; if every corner would hide data, the y axis is extended so the
    upper left corner is empty (unless ``grow`` is false: axes whose limits are shared with
    others keep them, and the inset goes to the emptiest corner).
    """
    grid = occupancy(ax)
    boxes = {name: [x, y, *size] for name, (x, y) in INSET_CORNERS.items()}
    scores = {name: covered(grid, box) for name, box in boxes.items()}
    best = min(boxes, key=lambda name: scores[name])
    if grow and scores[best] > COVER_TOLERANCE:
        make_room_on_top(ax, size[1] + 0.08)
        best = "upper left"
    return boxes[best], best


@dataclass(frozen=True)
class Inset:
    """An inset axes, the corner of its parent it went to, and the note it is to carry."""

    axes: Axes
    corner: str
    note: str = ""


def add_inset(
    ax: Axes,
    xlim: Sequence[float],
    ylim: Sequence[float],
    note: str = "",
    zoom: bool = True,
    grow: bool = True,
) -> Inset:
    """An inset of ``xlim`` x ``ylim`` where it hides the least data.

    ``zoom`` draws the rectangle and connectors of a zoom; ``note`` goes inside the inset, in
    its emptiest corner, once the inset's data are drawn (:func:`place_note`); ``grow`` as in
    :func:`inset_place`.
    """
    bounds, corner = inset_place(ax, grow=grow)
    inset = ax.inset_axes(tuple(bounds))  # type: ignore[arg-type]  # (x, y, width, height)
    inset.set_xlim(*xlim)
    inset.set_ylim(*ylim)
    inset.tick_params(labelsize=7, pad=1.5)
    inset.grid(True, alpha=0.3)
    for axis in (inset.xaxis, inset.yaxis):
        axis.set_major_locator(MaxNLocator(4))
        axis.set_major_formatter(FuncFormatter(compact_number))
    if zoom:
        ax.indicate_inset_zoom(inset, edgecolor="0.4", alpha=0.8)
    return Inset(inset, corner, note)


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
        x,
        y,
        note,
        transform=inset.transAxes,
        fontsize=7,
        ha=ha,
        va=va,
        zorder=10,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0},
    )


def legend_place(
    ax: Axes, taken: str | None, entries: int, width: float = 0.3, grow: bool = False
) -> str:
    """The corner for a legend of ``entries`` lines (``width``: axes fraction) that hides the
    least data and no inset; with ``grow``, where every corner would hide data, the y axis is
    extended and the legend goes on top."""
    grid = occupancy(ax)
    height = min(0.07 * entries + 0.03, 0.6)
    anchors = {
        "upper right": (0.99 - width, 0.99 - height),
        "upper left": (0.01, 0.99 - height),
        "lower right": (0.99 - width, 0.01),
        "lower left": (0.01, 0.01),
    }
    free = [name for name in anchors if name != taken]
    scores = {n: covered(grid, [*anchors[n], width, height], margin=0.0) for n in free}
    best = min(free, key=lambda n: scores[n])
    if grow and scores[best] > COVER_TOLERANCE:
        make_room_on_top(ax, height + 0.04)
        return "upper right" if taken != "upper right" else "upper left"
    return best
