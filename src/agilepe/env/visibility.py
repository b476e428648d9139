"""Who sees whom: a forward FOV cone along body +x, limited range, cylinder occlusion in 3D."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from agilepe.sim import quaternion as Q


def cone_cosine(pos: Array, quat: Array, target: Array) -> tuple[Array, Array]:
    """(cosine of the angle between body +x and the direction to `target`, distance)."""
    d = target - pos
    dist = jnp.linalg.norm(d, axis=-1)
    forward = Q.rotate(quat, jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0], pos.dtype), pos.shape))
    return jnp.sum(forward * d, axis=-1) / jnp.maximum(dist, 1e-9), dist


def within(
    cos_angle: Array, dist: Array, half_angle: Array | float, max_range: Array | float
) -> Array:
    """Cone test from :func:`cone_cosine`'s output; `half_angle` ≥ π sees all around."""
    return (cos_angle >= jnp.cos(jnp.minimum(half_angle, jnp.pi))) & (dist <= max_range)


def in_cone(
    pos: Array, quat: Array, target: Array, half_angle: Array | float, max_range: Array | float
) -> Array:
    """Whether `target` (…, 3) lies in the cone of an observer at `pos`, `quat` (…, 3 / 4).

    The cone's axis is the body +x axis; `half_angle` in radians (≥ π sees all around).
    """
    return within(*cone_cosine(pos, quat, target), half_angle, max_range)


def segment_blocked(a: Array, b: Array, cylinders: Array) -> Array:
    """Whether the segment a→b (…, 3) passes through any vertical cylinder.

    `cylinders` (K, 4) rows are [x, y, radius, height]: a solid cylinder standing on the floor
    from z = 0 up to `height`. The test is in 3D: a sight line that passes over the top is free.
    Returns (…,) bools; with K = 0 nothing is blocked.
    """
    if cylinders.shape[0] == 0:
        return jnp.zeros(a.shape[:-1], bool)
    a = a[..., None, :]
    b = b[..., None, :]
    c, r, h = cylinders[:, :2], cylinders[:, 2], cylinders[:, 3]
    dxy = b[..., :2] - a[..., :2]
    fxy = a[..., :2] - c
    # |f + t d|² = r² on the xy plane → A t² + B t + C = 0.
    qa = jnp.sum(dxy * dxy, -1)
    qb = 2.0 * jnp.sum(fxy * dxy, -1)
    qc = jnp.sum(fxy * fxy, -1) - r * r
    disc = qb * qb - 4.0 * qa * qc
    vertical = qa < 1e-12
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    safe_a = jnp.where(vertical, 1.0, qa)
    t0 = jnp.where(vertical, 0.0, (-qb - sq) / (2.0 * safe_a))
    t1 = jnp.where(vertical, 1.0, (-qb + sq) / (2.0 * safe_a))
    hits_xy = jnp.where(vertical, qc < 0.0, disc > 0.0)
    lo = jnp.clip(t0, 0.0, 1.0)
    hi = jnp.clip(t1, 0.0, 1.0)
    overlap = hits_xy & (lo < hi) | vertical & hits_xy
    # z is linear along the segment: its lowest point inside the xy overlap is at an end.
    za = a[..., 2] + lo * (b[..., 2] - a[..., 2])
    zb = a[..., 2] + hi * (b[..., 2] - a[..., 2])
    below_top = jnp.minimum(za, zb) <= h
    return jnp.any(overlap & below_top, axis=-1)


def visible(
    pos: Array,
    quat: Array,
    target: Array,
    cylinders: Array,
    half_angle: Array | float,
    max_range: Array | float,
) -> Array:
    """In the cone and not occluded by any cylinder."""
    return in_cone(pos, quat, target, half_angle, max_range) & ~segment_blocked(
        pos, target, cylinders
    )
