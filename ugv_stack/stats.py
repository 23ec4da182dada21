"""Small statistics for the benchmarks' reports."""

from __future__ import annotations

import math

import numpy as np


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (default 95 %, z = 1.96).

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0 or n successes;
    a benchmark of 300 episodes at 93 % success is only known to about +/- 3 points.
    """
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be positive, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: k={k} not in [0, {n}]")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def trailing_sum(x, window: int) -> np.ndarray:
    """Sum of the last ``window`` values at every index (fewer at the start: index i sums
    ``x[max(0, i - window + 1) : i + 1]``), from one cumulative sum."""
    a = np.asarray(x, dtype=np.float64)
    c = np.concatenate([[0.0], np.cumsum(a)])
    i = np.arange(1, len(a) + 1)
    return c[i] - c[np.maximum(i - window, 0)]
