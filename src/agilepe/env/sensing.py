"""Sensing latency: the observation built from poses and velocities a little in the past.

A deployed drone never observes its present state: a motion-capture pose is a few ms old when
it arrives and waits up to a frame for the next control tick, and a velocity differentiated
from poses lags further (a least-squares slope over the last 5 samples at 120 Hz is 17 ms
late). The environment keeps a short window of every drone's true state (position, velocity,
attitude) at the last control steps and reads the observation's states out of it at each
drone's own ages, interpolated between steps. Reward, metrics and visibility keep the true
present state.

Ages are drawn per drone and episode: nominal × (1 ± jitter · strength), from the drone's noise
seed (no PRNG key through the step), so a resumed run replays them; nominal when the
simulator's randomization is off.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

from agilepe.env.config import EnvConfig
from agilepe.sim import quaternion as Q
from agilepe.sim.actuator import uniforms

_SALT = 0x2545F491
"""Mixed into a drone's noise seed for its sensing-age draw."""

STATE = 10
"""Numbers per drone and step in the window: position (3), velocity (3), quaternion (4)."""


def enabled(cfg: EnvConfig) -> bool:
    """Whether observations lag the true state (a static switch: off, the step is unchanged)."""
    return cfg.pose_latency > 0.0 or cfg.velocity_latency > 0.0


def window_length(cfg: EnvConfig) -> int:
    """Control steps the window holds (0 when off): enough for the oldest age drawn, plus one."""
    if not enabled(cfg):
        return 0
    oldest = max(cfg.pose_latency, cfg.velocity_latency) * (1.0 + cfg.latency_jitter)
    return int(math.floor(oldest / cfg.sim.control_dt)) + 2


def pack(pos: Array, vel: Array, quat: Array) -> Array:
    """One window entry (A, 10) from the drones' state."""
    return jnp.concatenate([pos, vel, quat], axis=-1)


def initial_window(cfg: EnvConfig, pos: Array, vel: Array, quat: Array) -> Array:
    """The window (A, K·10) of a fresh episode: the initial state at every entry.

    Kept flat, newest entry first, as the opponent history is: XLA's CPU backend lays out a
    concatenation along a 3-D window's middle axis several times slower."""
    return jnp.tile(pack(pos, vel, quat), (1, window_length(cfg)))


def push(window: Array, pos: Array, vel: Array, quat: Array) -> Array:
    """The window with this step's state as its newest entry."""
    return jnp.concatenate([pack(pos, vel, quat), window[:, :-STATE]], axis=-1)


def draw_ages(cfg: EnvConfig, seed: Array, strength: Array) -> Array:
    """Per-drone ages (A, 2) in seconds, [pose, velocity], for an episode."""
    # One draw scales both: the velocity is estimated from the same late poses.
    u = uniforms(seed ^ jnp.uint32(_SALT), jnp.zeros_like(seed), (0,))
    s = jnp.clip(strength, 0.0, 1.0) if cfg.sim.randomization.enabled else 0.0
    spread = 1.0 + cfg.latency_jitter * s * (2.0 * u - 1.0)
    nominal = jnp.asarray([cfg.pose_latency, cfg.velocity_latency], jnp.float32)
    return nominal * spread


def _weights(age: Array, k: int, dt: float) -> list[Array]:
    """Linear-interpolation weights (A, 1) of the k entries for an age (A,): a hat per entry."""
    steps = jnp.clip(age / dt, 0.0, k - 1.0)[:, None]
    return [jnp.maximum(1.0 - jnp.abs(steps - j), 0.0) for j in range(k)]


def sensed(window: Array, ages: Array, dt: float) -> tuple[Array, Array, Array]:
    """(position, velocity, quaternion) as observed: poses at the pose age, velocity at its own."""
    k = window.shape[-1] // STATE
    entries = [window[:, j * STATE : (j + 1) * STATE] for j in range(k)]
    w_pose, w_vel = _weights(ages[:, 0], k, dt), _weights(ages[:, 1], k, dt)
    newest = entries[0][:, 6:]
    pos = sum(w * e[:, :3] for w, e in zip(w_pose, entries))
    vel = sum(w * e[:, 3:6] for w, e in zip(w_vel, entries))
    # q and −q are one attitude: blend each entry on the newest one's side, then renormalize.
    quat = sum(
        w * jnp.where(jnp.sum(newest * e[:, 6:], -1, keepdims=True) < 0.0, -1.0, 1.0) * e[:, 6:]
        for w, e in zip(w_pose, entries)
    )
    return pos, vel, Q.normalize(quat)
