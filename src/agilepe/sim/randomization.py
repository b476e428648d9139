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


UNIFORMS_PER_DRONE = 10
"""Uniform numbers one drone's parameters are made from (see :func:`sample_from_uniform`)."""


def sample(
    key: Array, cfg: SimConfig, shape: tuple[int, ...] = (), strength: Array | float = 1.0
) -> DroneParams:
    """Sample per-episode parameters; `strength` ∈ [0, 1] scales every range (0 = nominal).

    `strength` is a runtime value, so a curriculum can ramp it without recompiling.
    """
    if not cfg.randomization.enabled:
        return nominal(cfg, shape)
    # One PRNG call for all parameters: many small calls cost several times more on a CPU.
    u = jax.random.uniform(key, (*shape, UNIFORMS_PER_DRONE))
    return sample_from_uniform(u, cfg, strength)


def sample_from_uniform(u: Array, cfg: SimConfig, strength: Array | float = 1.0) -> DroneParams:
    """Parameters from uniform numbers u (…, 10) in [0, 1): a deterministic map, for callers
    that draw their randomness in one go."""
    r = cfg.randomization
    shape = u.shape[:-1]
    if not r.enabled:
        return nominal(cfg, shape)
    s = jnp.clip(jnp.asarray(strength, jnp.float32), 0.0, 1.0)
    sym = lambda x, err: 1.0 + s * err * (2.0 * x - 1.0)

    def delay(x, tau, jitter):
        d = tau * sym(x, jitter) / cfg.sub_dt
        return jnp.clip(jnp.round(d), 0, max_delay_substeps(cfg)).astype(jnp.int32)

    lo, hi = r.drag_range
    return DroneParams(
        thrust_scale=sym(u[..., 0], r.thrust_scale_error),
        drag=s * (lo + (hi - lo) * u[..., 1:4]),
        thrust_gain=sym(u[..., 4], r.thrust_gain_error),
        rate_gain=sym(u[..., 5:8], r.rate_gain_error),
        thrust_delay=delay(u[..., 8], cfg.actuator.thrust_delay, r.thrust_delay_jitter),
        rate_delay=delay(u[..., 9], cfg.actuator.rate_delay, r.rate_delay_jitter),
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
