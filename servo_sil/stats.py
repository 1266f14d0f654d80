"""Small statistics shared by run summaries and benchmarks."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt


def summarize(values: Sequence[float] | npt.NDArray[Any]) -> dict[str, Any] | None:
    """Count, min, p50, p99, max and mean of ``values`` (None when empty)."""
    if len(values) == 0:
        return None
    data = np.asarray(values, dtype=float)
    return {
        "count": int(data.size),
        "min": float(data.min()),
        "p50": float(np.percentile(data, 50)),
        "p99": float(np.percentile(data, 99)),
        "max": float(data.max()),
        "mean": float(data.mean()),
    }
