"""Kinematic CTBR rigid-body model integrated with RK4 (the paper's hardware-aligned backend).

    dp/dt = v
    dv/dt = R_B^W [0, 0, T]^T − g e_z − D v        (T: mass-normalized thrust, D: linear drag)
    dq/dt = ½ q ⊗ [0, ω]                           (ω: body rates, FLU body frame)

Inside, the integrator works on tuples of per-component arrays (struct of arrays): on a CPU
this lets XLA fuse all sub-steps of a batch into a few loops instead of shuffling (…, 3) rows,
which is what makes millions of drone steps per second possible. The public functions take
and return ordinary (…, 3) / (…, 4) arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.sim.config import SimConfig

Comps = tuple[Array, ...]


@struct.dataclass
class KinematicState:
    """Rigid-body kinematic state of one or many drones (world ENU, body FLU)."""

    pos: Array
    """Position (…, 3), m."""
    quat: Array
    """Attitude quaternion (…, 4), (w, x, y, z), body → world."""
    vel: Array
    """Linear velocity (…, 3), m/s, world frame."""


def split(x: Array) -> Comps:
    """(…, k) array → tuple of k arrays (…,)."""
    return tuple(x[..., i] for i in range(x.shape[-1]))


def join(c: Comps) -> Array:
    """Tuple of k arrays (…,) → (…, k) array.

    The barrier keeps XLA from fusing the stack into the producers, which would recompute
    the whole integration chain once per output component.
    """
    return jnp.stack(jax.lax.optimization_barrier(tuple(c)), axis=-1)


def _derivative(q: Comps, v: Comps, thrust: Array, rates: Comps, g: float, drag: Comps | None):
    qw, qx, qy, qz = q
    wx, wy, wz = rates
    # Third column of R_B^W: the body z axis in world coordinates.
    ax = thrust * 2.0 * (qx * qz + qw * qy)
    ay = thrust * 2.0 * (qy * qz - qw * qx)
    az = thrust * (1.0 - 2.0 * (qx * qx + qy * qy)) - g
    if drag is not None:
        ax, ay, az = ax - drag[0] * v[0], ay - drag[1] * v[1], az - drag[2] * v[2]
    dq = (
        0.5 * (-qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
    )
    return v, (ax, ay, az), dq


def _axpy(x: Comps, d: Comps, h: float) -> Comps:
    return tuple(xi + h * di for xi, di in zip(x, d))


def rk4_substep(
    p: Comps,
    q: Comps,
    v: Comps,
    thrust: Array,
    rates: Comps,
    h: float,
    g: float,
    drag: Comps | None = None,
) -> tuple[Comps, Comps, Comps]:
    """One classical RK4 step of length h with inputs held constant; renormalizes q."""
    k1 = _derivative(q, v, thrust, rates, g, drag)
    k2 = _derivative(_axpy(q, k1[2], h / 2), _axpy(v, k1[1], h / 2), thrust, rates, g, drag)
    k3 = _derivative(_axpy(q, k2[2], h / 2), _axpy(v, k2[1], h / 2), thrust, rates, g, drag)
    k4 = _derivative(_axpy(q, k3[2], h), _axpy(v, k3[1], h), thrust, rates, g, drag)

    def combine(x: Comps, i: int) -> Comps:
        return tuple(
            xi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1[i], k2[i], k3[i], k4[i])
        )

    p, v, q = combine(p, 0), combine(v, 1), combine(q, 2)
    inv_norm = jax.lax.rsqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return p, tuple(qi * inv_norm for qi in q), v


def integrate(state, thrust: Array, rates: Array, params: SimConfig, drag: Array | None = None):
    """Advance one control step Δt from the *applied* thrust and body rates.

    Args:
      state: any struct with fields `pos` (…, 3), `quat` (…, 4) and `vel` (…, 3), e.g.
        :class:`KinematicState` or a full drone state; other fields are carried unchanged.
      thrust: applied mass-normalized collective thrust T (…,), m/s², along body +z.
      rates: applied body rates ω (…, 3), rad/s, body frame (FLU).
      params: simulator config: `control_dt`, `substeps` (RK4 sub-steps) and `gravity`.
      drag: optional linear drag coefficients D (…, 3), 1/s, per world axis.

    Returns:
      `state` with `pos`, `quat`, `vel` advanced by `params.substeps` RK4 sub-steps of
      `params.control_dt / params.substeps`, inputs held constant, quaternion renormalized
      after every sub-step.
    """
    thrust = jnp.asarray(thrust, state.vel.dtype)
    w = split(jnp.asarray(rates, state.vel.dtype))
    d = None if drag is None else split(jnp.broadcast_to(drag, state.vel.shape))

    # A rolled loop: unrolled sub-steps let XLA duplicate work across fusions (see drone.py).
    def substep(carry, _):
        return rk4_substep(*carry, thrust, w, params.sub_dt, params.gravity, d), None

    init = (split(state.pos), split(state.quat), split(state.vel))
    (p, q, v), _ = jax.lax.scan(substep, init, None, length=params.substeps)
    return state.replace(pos=join(p), quat=join(q), vel=join(v))
