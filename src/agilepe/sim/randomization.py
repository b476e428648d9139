"""Per-episode domain randomization: the physical parameters each simulated drone flies with."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.sim.config import SimConfig


@struct.dataclass
class DroneParams:
    """Sampled per-episode parameters of one or many drones; all visible for reporting."""

    thrust_scale: Array
    """Thrust-to-weight scale s (…,): applied thrust × s (1 = nominal mass)."""
    drag: Array
    """Linear drag coefficients D (…, 3), 1/s, per world axis (0 = nominal)."""
    thrust_gain: Array
    """Actuator thrust gain (…,) (1 = nominal)."""
    rate_gain: Array
    """Actuator body-rate gains (…, 3) (1 = nominal)."""
    thrust_delay: Array
    """Thrust delay (…,) in RK4 sub-steps, int32."""
    rate_delay: Array
    """Body-rate delay (…,) in RK4 sub-steps, int32."""


def delay_substeps(delay_s: float, cfg: SimConfig) -> int:
    """A delay in seconds, resolved to the nearest whole RK4 sub-step."""
    return int(round(delay_s / cfg.sub_dt))


def max_delay_substeps(cfg: SimConfig) -> int:
    """Largest delay (sub-steps) any sampled drone can have; sizes the actuator's window."""
    if not cfg.actuator.enabled:
        return 0
    r = cfg.randomization
    jt = r.thrust_delay_jitter if r.enabled else 0.0
    jw = r.rate_delay_jitter if r.enabled else 0.0
    return max(
        math.ceil(cfg.actuator.thrust_delay * (1 + jt) / cfg.sub_dt),
        math.ceil(cfg.actuator.rate_delay * (1 + jw) / cfg.sub_dt),
    )


def nominal(cfg: SimConfig, shape: tuple[int, ...] = ()) -> DroneParams:
    """Nominal parameters: unit scales and gains, zero drag, nominal delays."""
    ones = jnp.ones(shape, jnp.float32)
    return DroneParams(
        thrust_scale=ones,
        drag=jnp.zeros((*shape, 3), jnp.float32),
        thrust_gain=ones,
        rate_gain=jnp.ones((*shape, 3), jnp.float32),
        thrust_delay=jnp.full(shape, delay_substeps(cfg.actuator.thrust_delay, cfg), jnp.int32),
        rate_delay=jnp.full(shape, delay_substeps(cfg.actuator.rate_delay, cfg), jnp.int32),
    )


def sample(
    key: Array, cfg: SimConfig, shape: tuple[int, ...] = (), strength: Array | float = 1.0
) -> DroneParams:
    """Sample per-episode parameters; `strength` ∈ [0, 1] scales every range (0 = nominal).

    `strength` is a runtime value, so a curriculum can ramp it without recompiling.
    """
    r = cfg.randomization
    if not r.enabled:
        return nominal(cfg, shape)
    s = jnp.clip(jnp.asarray(strength, jnp.float32), 0.0, 1.0)
    k = jax.random.split(key, 6)

    def sym(key, err, sub_shape=()):
        return 1.0 + s * err * jax.random.uniform(
            key, (*shape, *sub_shape), minval=-1.0, maxval=1.0
        )

    def delay(key, tau, jitter):
        d = tau * sym(key, jitter) / cfg.sub_dt
        return jnp.clip(jnp.round(d), 0, max_delay_substeps(cfg)).astype(jnp.int32)

    lo, hi = r.drag_range
    drag = s * jax.random.uniform(k[1], (*shape, 3), minval=lo, maxval=hi)
    return DroneParams(
        thrust_scale=sym(k[0], r.thrust_scale_error),
        drag=drag,
        thrust_gain=sym(k[2], r.thrust_gain_error),
        rate_gain=sym(k[3], r.rate_gain_error, (3,)),
        thrust_delay=delay(k[4], cfg.actuator.thrust_delay, r.thrust_delay_jitter),
        rate_delay=delay(k[5], cfg.actuator.rate_delay, r.rate_delay_jitter),
    )


def describe(params: DroneParams, cfg: SimConfig) -> dict[str, Array]:
    """The parameters in physical units (delays in seconds), for evaluation reports."""
    return {
        "thrust_scale": params.thrust_scale,
        "drag": params.drag,
        "thrust_gain": params.thrust_gain,
        "rate_gain": params.rate_gain,
        "thrust_delay_s": params.thrust_delay * cfg.sub_dt,
        "rate_delay_s": params.rate_delay * cfg.sub_dt,
    }
