"""The arena: bounds, obstacle placement, spawn sampling, distances to the boundary."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.env.config import EnvConfig

CANDIDATES = 16
"""Rejection-sampling candidates per obstacle; the last one is taken if none fits."""

SPAWN_CANDIDATES = 8
"""Proposals per spawn (most fit at once: evaders are proposed at the right distance)."""


def lower_upper(cfg: EnvConfig) -> tuple[Array, Array]:
    """Arena corners (3,): x, y centred on the origin, z from the floor."""
    x, y, z = cfg.arena
    return jnp.array([-x / 2, -y / 2, 0.0]), jnp.array([x / 2, y / 2, z])


def out_of_bounds(pos: Array, cfg: EnvConfig) -> Array:
    """Outside the box, or on (or under) the floor (…,)."""
    lo, hi = lower_upper(cfg)
    return jnp.any((pos <= lo) | (pos >= hi), axis=-1)


def boundary_distances(pos: Array, cfg: EnvConfig) -> Array:
    """Distances (…, 6) to the six faces: −x, +x, −y, +y, floor, ceiling."""
    lo, hi = lower_upper(cfg)
    return jnp.concatenate([pos - lo, hi - pos], axis=-1)


def _first_valid(candidates: Array, ok: Array) -> Array:
    """The first candidate whose `ok` is True (the last one if none is)."""
    idx = jnp.where(jnp.any(ok), jnp.argmax(ok), ok.shape[0] - 1)
    return candidates[idx]


def place_obstacles(key: Array, cfg: EnvConfig) -> Array:
    """Random non-overlapping cylinders (K, 4) as [x, y, radius, height]."""
    k = cfg.num_obstacles
    if k == 0:
        return jnp.zeros((0, 4), jnp.float32)
    lo, hi = lower_upper(cfg)
    placed = jnp.zeros((k, 4), jnp.float32)
    for i in range(k):
        key, kr, kh, kxy = jax.random.split(key, 4)
        r = jax.random.uniform(kr, (), minval=cfg.obstacle_radius[0], maxval=cfg.obstacle_radius[1])
        h = jax.random.uniform(kh, (), minval=cfg.obstacle_height[0], maxval=cfg.obstacle_height[1])
        xy = jax.random.uniform(kxy, (CANDIDATES, 2), minval=lo[:2] + r, maxval=hi[:2] - r)
        gap = jnp.linalg.norm(xy[:, None, :] - placed[None, :i, :2], axis=-1)
        ok = jnp.all(gap >= r + placed[None, :i, 2] + cfg.obstacle_gap, axis=-1)
        placed = placed.at[i].set(jnp.concatenate([_first_valid(xy, ok), jnp.stack([r, h])]))
    return placed


def clear_of_obstacles(pos: Array, cylinders: Array, margin: float) -> Array:
    """Whether points (…, 3) are at least `margin` outside every cylinder (or above it)."""
    if cylinders.shape[0] == 0:
        return jnp.ones(pos.shape[:-1], bool)
    d = jnp.linalg.norm(pos[..., None, :2] - cylinders[:, :2], axis=-1) - cylinders[:, 2]
    above = pos[..., None, 2] > cylinders[:, 3] + margin
    return jnp.all((d >= margin) | above, axis=-1)


def inside_obstacle(pos: Array, cylinders: Array, radius: float) -> Array:
    """Whether a drone of `radius` at `pos` (…, 3) touches any cylinder."""
    return ~clear_of_obstacles(pos, cylinders, radius)


def spawn_positions(key: Array, cfg: EnvConfig, cylinders: Array) -> Array:
    """Pursuer then evader positions (A, 3) inside the spawn box, clear of obstacles.

    Pursuers are uniform in the box. Each evader is proposed at a distance drawn from
    `spawn_separation` and a random bearing from a random pursuer, so most proposals already
    have the right separation; a proposal is kept if it is inside the box, clear of obstacles
    and at least the safety distance from every earlier spawn (the last one otherwise).
    """
    lo, hi = lower_upper(cfg)
    m = cfg.spawn_margin
    box_lo = jnp.array([lo[0] + m, lo[1] + m, cfg.spawn_height[0]])
    box_hi = jnp.array([hi[0] - m, hi[1] - m, cfg.spawn_height[1]])
    clearance = cfg.obstacle_gap + cfg.drone_radius
    n, a = cfg.num_pursuers, cfg.num_agents
    # One draw for everything: a few large PRNG calls are much cheaper than many small ones.
    u = jax.random.uniform(key, (a, SPAWN_CANDIDATES, 4))
    placed: list[Array] = []
    for i in range(a):
        ui = u[i]
        if i < n:
            cand = box_lo + ui[:, :3] * (box_hi - box_lo)
        else:
            s_lo, s_hi = cfg.spawn_separation
            dist = s_lo + ui[:, 0] * (s_hi - s_lo)
            bearing = 2.0 * jnp.pi * ui[:, 1]
            anchor = jnp.stack(placed[:n])[jnp.minimum((ui[:, 3] * n).astype(jnp.int32), n - 1)]
            z = box_lo[2] + ui[:, 2] * (box_hi[2] - box_lo[2])
            dz = z - anchor[:, 2]
            horiz = jnp.sqrt(jnp.maximum(dist * dist - dz * dz, 0.0))
            cand = jnp.stack(
                [
                    anchor[:, 0] + horiz * jnp.cos(bearing),
                    anchor[:, 1] + horiz * jnp.sin(bearing),
                    z,
                ],
                -1,
            )
        ok = clear_of_obstacles(cand, cylinders, clearance)
        ok &= jnp.all((cand >= box_lo) & (cand <= box_hi), axis=-1)
        if placed:
            d = jnp.linalg.norm(cand[:, None, :] - jnp.stack(placed)[None], axis=-1)
            ok &= jnp.all(d >= cfg.safety_distance, axis=-1)
            if i >= n:
                nearest = jnp.min(d[:, :n], axis=-1)
                ok &= (nearest >= cfg.spawn_separation[0] - 1e-4) & (
                    nearest <= cfg.spawn_separation[1] + 1e-4
                )
        placed.append(_first_valid(cand, ok))
    return jnp.stack(placed)
