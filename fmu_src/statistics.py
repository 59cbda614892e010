"""Summary statistics the project reports everywhere: median, 99th percentile and maximum."""

from __future__ import annotations

import math

import numpy as np


def median_p99_max(values, scale: float = 1.0) -> dict[str, float]:
    """{"median", "p99", "max"} of the finite ``values`` times ``scale`` (NaN if there are none),
    e.g. ``median_p99_max(seconds, 1e6)`` for microseconds."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)] * scale
    if finite.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    return {"median": float(np.median(finite)), "p99": float(np.percentile(finite, 99)),
            "max": float(np.max(finite))}


__all__ = ["median_p99_max"]
