"""Summaries in the shape of bench.json: timings ``{p50, p99, max, floor_p50, ratio}`` and rates
``{median, floor, ratio}``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def _r(x: float, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def timing(samples: Sequence[float] | np.ndarray, floor: Sequence[float] | np.ndarray) -> dict:
    """A timing and its floor (same unit): ratio = p50 / floor p50."""
    s = np.asarray(samples, dtype=float)
    f = np.asarray(floor, dtype=float)
    p50, p99 = (np.percentile(s, (50, 99)) if len(s) else (math.nan, math.nan))
    fp50 = float(np.median(f)) if len(f) else math.nan
    return {
        "p50": _r(p50),
        "p99": _r(p99),
        "max": _r(float(s.max()) if len(s) else math.nan),
        "floor_p50": _r(fp50),
        "ratio": _r(p50 / fp50 if fp50 > 0 else math.nan),
    }


def rate(values: Sequence[float], floor: float) -> dict:
    """A rate (median of ``values``) and its floor: ratio = median / floor."""
    median = float(np.median(values)) if len(values) else math.nan
    return {
        "median": _r(median),
        "floor": _r(floor),
        "ratio": _r(median / floor if floor and floor > 0 else math.nan),
    }
