"""Domain randomization: the physical parameters each simulated drone flies with.

Two time scales. Per episode (drawn at reset): thrust-to-weight scale, drag, a gain bias per
channel, a delay centre per channel and, where a spread is configured, a factor on each
body rate's torque limit. During the episode (advanced by the actuator every
control step): multiplicative gain noise, drawn afresh each step, and a delay that wanders
around its centre as a bounded random walk (:mod:`agilepe.sim.actuator` says why a walk).
The per-episode draw holds the amplitudes of the in-episode parts, already scaled by the
runtime `strength`, and a per-drone noise seed; the actuator state holds the walk's position.
"""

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
    """Actuator thrust gain (…,) for the episode: the configured nominal gain × its bias."""
    rate_gain: Array
    """Actuator body-rate gains (…, 3) for the episode: nominal gains × biases."""
    thrust_delay: Array
    """Centre of the thrust delay (…,) in RK4 sub-steps, int32."""
    rate_delay: Array
    """Centre of the body-rate delay (…,) in RK4 sub-steps, int32."""
    thrust_noise: Array
    """Per-step thrust gain noise amplitude a (…,): each step's gain × (1 + a·ξ), ξ ∈ [−1, 1]."""
    rate_noise: Array
    """Per-step body-rate gain noise amplitude (…,), each axis drawn on its own."""
    thrust_walk: Array
    """Bound of the thrust delay's walk (…,) in sub-steps, int32: delay ∈ centre ± bound."""
    rate_walk: Array
    """Bound of the body-rate delay's walk (…,) in sub-steps, int32."""
    seed: Array
    """Seed (…,) of the drone's in-episode noise stream, uint32."""
    rate_accel_scale: Array
    """Factor (…, 3) on each axis's torque limit for the episode (1: the configured limit)."""


def delay_substeps(delay_s: float, cfg: SimConfig) -> int:
    """A delay in seconds, resolved to the nearest whole RK4 sub-step."""
    return int(round(delay_s / cfg.sub_dt))


def max_delay_substeps(cfg: SimConfig) -> int:
    """Largest delay (sub-steps) any drone can reach; sizes the actuator's window."""
    if not cfg.actuator.enabled:
        return 0
    r = cfg.randomization
    on = r.enabled
    jt = r.thrust_delay_jitter + r.thrust_delay_fluctuation if on else 0.0
    jw = r.rate_delay_jitter + r.rate_delay_fluctuation if on else 0.0
    return max(
        math.ceil(cfg.actuator.thrust_delay * (1 + jt) / cfg.sub_dt),
        math.ceil(cfg.actuator.rate_delay * (1 + jw) / cfg.sub_dt),
    )


def nominal(cfg: SimConfig, shape: tuple[int, ...] = ()) -> DroneParams:
    """Nominal parameters: unit scales, the configured gains, zero drag and noise, fixed
    nominal delays."""
    ones = jnp.ones(shape, jnp.float32)
    zero_i = jnp.zeros(shape, jnp.int32)
    return DroneParams(
        thrust_scale=ones,
        drag=jnp.zeros((*shape, 3), jnp.float32),
        thrust_gain=ones * cfg.actuator.thrust_gain,
        rate_gain=jnp.ones((*shape, 3), jnp.float32) * jnp.asarray(cfg.actuator.rate_gain),
        thrust_delay=jnp.full(shape, delay_substeps(cfg.actuator.thrust_delay, cfg), jnp.int32),
        rate_delay=jnp.full(shape, delay_substeps(cfg.actuator.rate_delay, cfg), jnp.int32),
        thrust_noise=jnp.zeros(shape, jnp.float32),
        rate_noise=jnp.zeros(shape, jnp.float32),
        thrust_walk=zero_i,
        rate_walk=zero_i,
        seed=jnp.zeros(shape, jnp.uint32),
        rate_accel_scale=jnp.ones((*shape, 3), jnp.float32),
    )


UNIFORMS_PER_DRONE = 10
"""Uniform numbers one drone's parameters are made from (see :func:`sample_from_uniform`)."""


def mix32(x: Array) -> Array:
    """A 32-bit integer hash with full avalanche (Wellons' "lowbias32"), uint32 → uint32."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def _seed_from(u: Array) -> Array:
    """A 32-bit seed (…,) hashed from a drone's uniforms (…, k) at 16-bit resolution.

    Hashing the numbers the parameters are drawn from, instead of drawing more of them, keeps
    every spawn and parameter draw of a given key what it was before the in-episode noise."""
    q = jnp.floor(u * 65536.0).astype(jnp.uint32)
    h = jnp.zeros(u.shape[:-1], jnp.uint32)
    for i in range(u.shape[-1]):
        h = mix32(h ^ (q[..., i] + jnp.uint32((0x9E3779B9 * (i + 1)) & 0xFFFFFFFF)))
    return h


def _uniforms_of_seed(seed: Array, k: int) -> Array:
    """k further uniforms (…, k) in [0, 1) hashed from a drone's seed (…,).

    Parameters added after the first ten draw from here: the PRNG draw, and with it every
    spawn and earlier parameter of a given key, stays what it was."""
    salt = jnp.uint32(0x5BD1E995)
    h = [mix32(mix32(seed ^ (salt * jnp.uint32(i + 1))) + salt) for i in range(k)]
    return (jnp.stack(h, -1) >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def sample(
    key: Array, cfg: SimConfig, shape: tuple[int, ...] = (), strength: Array | float = 1.0
) -> DroneParams:
    """Sample per-episode parameters; `strength` ∈ [0, 1] scales every range (0 = nominal).

    `strength` is a runtime value, so a curriculum can ramp it without recompiling. It scales
    the in-episode noise and delay walk as well, through the amplitudes drawn here.
    """
    if not cfg.randomization.enabled:
        return nominal(cfg, shape)
    # One PRNG call for all parameters: many small calls cost several times more on a CPU.
    u = jax.random.uniform(key, (*shape, UNIFORMS_PER_DRONE))
    return sample_from_uniform(u, cfg, strength)


def sample_from_uniform(u: Array, cfg: SimConfig, strength: Array | float = 1.0) -> DroneParams:
    """Parameters from uniform numbers u (…, 10) in [0, 1): a deterministic map, for callers
    that draw their randomness in one go (16-bit resolution is enough for every entry)."""
    r = cfg.randomization
    shape = u.shape[:-1]
    if not r.enabled:
        return nominal(cfg, shape)
    s = jnp.clip(jnp.asarray(strength, jnp.float32), 0.0, 1.0)
    sym = lambda x, err: 1.0 + s * err * (2.0 * x - 1.0)

    def delay(x, tau, jitter):
        d = tau * sym(x, jitter) / cfg.sub_dt
        return jnp.clip(jnp.round(d), 0, max_delay_substeps(cfg)).astype(jnp.int32)

    def walk(tau, fluctuation):
        bound = jnp.round(s * fluctuation * tau / cfg.sub_dt).astype(jnp.int32)
        return jnp.broadcast_to(bound, shape)

    lo, hi = r.drag_range
    seed = _seed_from(u)
    if r.spreads_limits:
        x = 2.0 * _uniforms_of_seed(seed, 3) - 1.0
        limit_scale = jnp.exp(s * math.log(r.rate_accel_limit_spread) * x)
    else:
        limit_scale = jnp.ones((*shape, 3), jnp.float32)
    return DroneParams(
        thrust_scale=sym(u[..., 0], r.thrust_scale_error),
        drag=s * (lo + (hi - lo) * u[..., 1:4]),
        thrust_gain=cfg.actuator.thrust_gain * sym(u[..., 4], r.thrust_gain_error),
        rate_gain=jnp.asarray(cfg.actuator.rate_gain) * sym(u[..., 5:8], r.rate_gain_error),
        thrust_delay=delay(u[..., 8], cfg.actuator.thrust_delay, r.thrust_delay_jitter),
        rate_delay=delay(u[..., 9], cfg.actuator.rate_delay, r.rate_delay_jitter),
        thrust_noise=jnp.broadcast_to(s * r.thrust_gain_noise, shape).astype(jnp.float32),
        rate_noise=jnp.broadcast_to(s * r.rate_gain_noise, shape).astype(jnp.float32),
        thrust_walk=walk(cfg.actuator.thrust_delay, r.thrust_delay_fluctuation),
        rate_walk=walk(cfg.actuator.rate_delay, r.rate_delay_fluctuation),
        seed=seed,
        rate_accel_scale=limit_scale,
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
        "thrust_noise": params.thrust_noise,
        "rate_noise": params.rate_noise,
        "thrust_delay_walk_s": params.thrust_walk * cfg.sub_dt,
        "rate_delay_walk_s": params.rate_walk * cfg.sub_dt,
        "rate_accel_limit": params.rate_accel_scale * jnp.asarray(cfg.actuator.rate_accel_limit),
    }
