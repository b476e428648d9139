"""Summary statistics with confidence intervals for per-episode evaluation results."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054
"""Two-sided 95 % quantile of the standard normal."""


def mean_ci(x, z: float = Z95) -> tuple[float, float]:
    """(mean, half-width of the normal-approximation 95 % CI) of per-episode values `x`."""
    x = np.asarray(x, np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("mean_ci needs at least one value")
    if x.size == 1:
        return float(x[0]), float("nan")
    return float(x.mean()), float(z * x.std(ddof=1) / math.sqrt(x.size))


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """(rate, low, high): the Wilson score 95 % interval of a binomial rate (0 ≤ successes ≤ n)."""
    if n <= 0:
        raise ValueError("wilson needs n ≥ 1")
    if not 0 <= successes <= n:
        raise ValueError(f"successes = {successes} must be in [0, {n}]")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)
