"""Running mean / variance statistics for observation and value-target normalization.

Batches are merged with the parallel algorithm of Chan et al. (1979):

    n = n_a + n_b,   δ = μ_b − μ_a
    μ = μ_a + δ n_b / n,   σ² = (σ_a² n_a + σ_b² n_b + δ² n_a n_b / n) / n

so any sequence of (masked) updates gives the population mean and variance of all rows seen.
Fresh statistics (count 0, mean 0, var 1) normalize as the identity.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct
from jax import Array

EPS = 1e-8
"""Added to the variance before the square root, so constant features do not divide by zero."""


@struct.dataclass
class RunningStats:
    """Per-feature running mean and (population) variance of everything seen, and its count."""

    mean: Array
    var: Array
    count: Array

    @staticmethod
    def init(shape: tuple[int, ...] = ()) -> RunningStats:
        """Fresh statistics for features of `shape` (see :func:`init`)."""
        return init(shape)

    def update(self, x: Array, mask: Array | None = None) -> RunningStats:
        """Statistics with the rows of `x` merged in (see :func:`update`)."""
        return update(self, x, mask)

    def normalize(self, x: Array, clip: float | None = None) -> Array:
        """(x − mean) / std, optionally clipped (see :func:`normalize`)."""
        return normalize(self, x, clip)

    def denormalize(self, x: Array) -> Array:
        """x · std + mean (see :func:`denormalize`)."""
        return denormalize(self, x)


def init(shape: tuple[int, ...] = ()) -> RunningStats:
    """Fresh statistics for features of `shape`: count 0, mean 0, var 1 (identity normalization)."""
    return RunningStats(
        mean=jnp.zeros(shape, jnp.float32),
        var=jnp.ones(shape, jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def update(stats: RunningStats, x: Array, mask: Array | None = None) -> RunningStats:
    """Merge the rows of `x` (…, *shape) in, over all leading axes; `mask` (…) weights the rows."""
    lead = x.ndim - stats.mean.ndim
    axes = tuple(range(lead))
    x = jnp.asarray(x, jnp.float32)
    w = jnp.ones(x.shape[:lead]) if mask is None else jnp.asarray(mask, jnp.float32)
    w = jnp.broadcast_to(w, x.shape[:lead])
    n_b = jnp.sum(w)
    w = w.reshape(w.shape + (1,) * stats.mean.ndim)
    # An all-masked batch leaves the statistics unchanged; the guards only keep NaN out of it.
    safe_n_b = jnp.maximum(n_b, EPS)
    mean_b = jnp.sum(w * x, axis=axes) / safe_n_b
    var_b = jnp.sum(w * (x - mean_b) ** 2, axis=axes) / safe_n_b
    n = stats.count + n_b
    safe_n = jnp.maximum(n, EPS)
    delta = mean_b - stats.mean
    mean = stats.mean + delta * (n_b / safe_n)
    m2 = stats.var * stats.count + var_b * n_b + delta**2 * (stats.count * n_b / safe_n)
    var = jnp.where(n > 0, m2 / safe_n, stats.var)
    return RunningStats(mean=mean, var=var, count=n)


def normalize(stats: RunningStats, x: Array, clip: float | None = None) -> Array:
    """(x − mean) / sqrt(var + EPS), clipped to [−clip, clip] when `clip` is given."""
    y = (x - stats.mean) / jnp.sqrt(stats.var + EPS)
    return y if clip is None else jnp.clip(y, -clip, clip)


def denormalize(stats: RunningStats, x: Array) -> Array:
    """Inverse of an unclipped :func:`normalize`: x · sqrt(var + EPS) + mean."""
    return x * jnp.sqrt(stats.var + EPS) + stats.mean
