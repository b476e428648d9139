"""Unit-quaternion helpers, (w, x, y, z) on the last axis, body → world (Hamilton product)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def multiply(a: Array, b: Array) -> Array:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conjugate(q: Array) -> Array:
    """Inverse of a unit quaternion."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def normalize(q: Array) -> Array:
    """Scale to unit norm."""
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def rotate(q: Array, v: Array) -> Array:
    """Rotate vector(s) v (…, 3) from body to world by q."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def rotate_inverse(q: Array, v: Array) -> Array:
    """Rotate vector(s) v (…, 3) from world to body by q."""
    return rotate(conjugate(q), v)


def to_matrix(q: Array) -> Array:
    """Rotation matrix R_B^W (…, 3, 3); its columns are the body axes in world coordinates."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def positive(q: Array) -> Array:
    """q or −q (one attitude), whichever has w ≥ 0: the short way round for a relative one."""
    return jnp.where(q[..., :1] < 0, -q, q)


def from_axes(x_axis: Array, z_axis: Array) -> Array:
    """Unit quaternion (…, 4) with w ≥ 0 of the attitude whose body x and z axes (…, 3) are given.

    The inverse of :func:`to_matrix`'s columns 0 and 2, by the largest of the four candidate
    components (Shepperd's method), so no branch divides by a value near zero.
    """
    y_axis = jnp.cross(z_axis, x_axis)
    r00, r10, r20 = (x_axis[..., i] for i in range(3))
    r01, r11, r21 = (y_axis[..., i] for i in range(3))
    r02, r12, r22 = (z_axis[..., i] for i in range(3))
    trace = r00 + r11 + r22
    candidates = [
        jnp.stack([1 + trace, r21 - r12, r02 - r20, r10 - r01], -1),
        jnp.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], -1),
        jnp.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], -1),
        jnp.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], -1),
    ]
    pivots = [trace, r00, r11, r22]
    # Selects, not an indexed read: under vmap a gather is a slow pass of its own on a CPU.
    q, top = candidates[0], pivots[0]
    for c, p in zip(candidates[1:], pivots[1:]):
        q = jnp.where((p > top)[..., None], c, q)
        top = jnp.maximum(p, top)
    return positive(normalize(q))


def from_axis_angle(axis: Array, angle: Array) -> Array:
    """Quaternion rotating by `angle` (rad) about the unit `axis` (…, 3)."""
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)


def from_euler(roll: Array, pitch: Array, yaw: Array) -> Array:
    """Quaternion from intrinsic Z-Y-X (yaw, pitch, roll) Euler angles."""
    cr, sr = jnp.cos(roll / 2), jnp.sin(roll / 2)
    cp, sp = jnp.cos(pitch / 2), jnp.sin(pitch / 2)
    cy, sy = jnp.cos(yaw / 2), jnp.sin(yaw / 2)
    return jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def yaw(q: Array) -> Array:
    """Heading angle (rad) of the body x axis projected on the world xy plane."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def identity(shape: tuple[int, ...] = ()) -> Array:
    """Identity quaternion(s) of the given batch shape."""
    return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32), (*shape, 4))
