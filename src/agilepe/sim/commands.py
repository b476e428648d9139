"""The one map between normalized actions a ∈ [−1, 1]⁴ and CTBR commands (T, ω)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from agilepe.sim.config import SimConfig


def clip_action(action: Array) -> Array:
    """Any action → float32 in [−1, 1]: NaN becomes 0, ±inf and out-of-range values clip."""
    return jnp.clip(jnp.nan_to_num(jnp.asarray(action, jnp.float32), nan=0.0), -1.0, 1.0)


def action_to_ctbr(action: Array, cfg: SimConfig) -> tuple[Array, Array]:
    """Normalized action (…, 4) → thrust T (…,) in [T_min, T_max], rates ω (…, 3) in ±ω_max.

    Out-of-range actions are clipped and non-finite entries treated as 0, so any input gives
    a command inside the limits.
    """
    a = clip_action(action)
    thrust = cfg.thrust_min + 0.5 * (a[..., 0] + 1.0) * (cfg.thrust_max - cfg.thrust_min)
    rates = a[..., 1:] * jnp.asarray(cfg.rate_max, jnp.float32)
    return thrust, rates


def ctbr_to_action(thrust: Array, rates: Array, cfg: SimConfig) -> Array:
    """Inverse map: CTBR command → normalized action, clipped to [−1, 1]."""
    a0 = 2.0 * (thrust - cfg.thrust_min) / (cfg.thrust_max - cfg.thrust_min) - 1.0
    a = jnp.concatenate([a0[..., None], rates / jnp.asarray(cfg.rate_max, jnp.float32)], -1)
    return jnp.clip(a, -1.0, 1.0)


def hover_action(cfg: SimConfig) -> Array:
    """The action commanding T = g and zero rates."""
    return ctbr_to_action(jnp.asarray(cfg.gravity), jnp.zeros(3), cfg)
