"""Arrays and numbers the figures are drawn from (servo_sil.analysis.plot_data)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from numpy.testing import assert_allclose

from servo_sil.analysis.plot_data import (
    panel_grid,
    phase_zoom,
    rate_text,
    symlog_limits,
    symlog_ticks,
)


def test_panels_go_three_to_a_row() -> None:
    assert [panel_grid(n) for n in (1, 2, 3, 4, 7)] == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3)]


def fake_run(t: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(log={"t": t, "e1": e1, "e2": e2})


def test_a_phase_zoom_only_where_the_steady_state_is_small_in_both_errors() -> None:
    t = np.linspace(0.0, 1.0, 101)
    wide = (-1.0, 1.0)
    # Shrinks to a 1e-3 blob after 0.5 s: zoomed on that blob.
    shrinking = fake_run(t, np.where(t < 0.5, 0.9, 1e-3 * np.sin(t)), np.where(t < 0.5, -0.9, 0))
    zoom = phase_zoom(shrinking, 0.5, wide, wide)
    assert zoom is not None
    (x0, x1), (y0, y1) = zoom
    assert x0 < 1e-3 * np.sin(0.5) and x1 > 1e-3 * np.sin(1.0) and x1 - x0 < 1e-3
    assert y0 < 0.0 < y1
    # A limit cycle as wide as the panel in e1 (the SMC at 1 kHz): the panel shows it as is.
    cycling = fake_run(t, 0.9 * np.sin(40 * t), 0.1 * np.cos(40 * t))
    assert phase_zoom(cycling, 0.5, wide, wide) is None
    assert phase_zoom(shrinking, 2.0, wide, wide) is None  # no steady state in the run


def test_symlog_axis_labels_the_bound_and_decades_only() -> None:
    bound = 2.5e-4
    assert_allclose(
        symlog_ticks(bound, -0.01, 2e-3),
        [-0.01, -1e-3, -bound, 0.0, bound, 1e-3],
    )
    assert symlog_ticks(bound, -1e-4, 1e-4) == [0.0]  # inside the linear part: 0 only
    assert_allclose(symlog_limits(-8e-3, 1.5e-3, bound), (-0.01, 0.01))
    assert symlog_limits(-1e-4, 2e-4, bound) == (-1e-4, 2e-4)  # within the bound: as they are


def test_the_sample_period_is_named_when_the_runs_share_it() -> None:
    def ctx(*periods: float) -> SimpleNamespace:
        runs = [SimpleNamespace(log=SimpleNamespace(control_period=p)) for p in periods]
        return SimpleNamespace(runs=runs)

    assert rate_text(ctx(1e-3, 1e-3)) == "Ts = 1 ms"  # type: ignore[arg-type]
    assert rate_text(ctx(1e-5)) == "Ts = 0.01 ms"  # type: ignore[arg-type]
    assert rate_text(ctx(1e-3, 1e-5)) == ""  # type: ignore[arg-type]
