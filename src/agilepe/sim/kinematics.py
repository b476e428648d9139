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


def rk4_substep_generic(
    p: Comps,
    q: Comps,
    v: Comps,
    thrust: Array,
    rates: Comps,
    h: float,
    g: float,
    drag: Comps | None = None,
) -> tuple[Comps, Comps, Comps]:
    """One classical RK4 step, written as four generic stage evaluations (the reference form)."""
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


def _body_z(q: Comps) -> Comps:
    """Third column of R(q) for a not necessarily unit q (as the generic stages use it)."""
    qw, qx, qy, qz = q
    return (2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))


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
    """One classical RK4 step of length h with inputs held constant; renormalizes q.

    The same arithmetic method as :func:`rk4_substep_generic`, with the quaternion stages in
    closed form: with ω constant, dq/dt = A q where A = ½ Ω(ω) and A² = −(|ω|/2)² I, so
    every RK4 stage quaternion is a q + b (hA q) with scalar a, b. This halves the work and,
    more to the point on a CPU, removes the cross-stage dependencies that XLA would otherwise
    recompute inside every fused output.
    """
    qw, qx, qy, qz = q
    wx, wy, wz = rates
    # hAq = (h/2) q ⊗ [0, ω]
    c = 0.5 * h
    aq = (
        c * (-qx * wx - qy * wy - qz * wz),
        c * (qw * wx + qy * wz - qz * wy),
        c * (qw * wy - qx * wz + qz * wx),
        c * (qw * wz + qx * wy - qy * wx),
    )
    th2 = (c * c) * (wx * wx + wy * wy + wz * wz)  # θ² with (hA)² = −θ² I

    def lin(a, b) -> Comps:
        return tuple(a * qi + b * ai for qi, ai in zip(q, aq))

    # Stage quaternions of classical RK4 for the linear quaternion ODE.
    q2 = tuple(qi + 0.5 * ai for qi, ai in zip(q, aq))
    q3 = lin(1.0 - 0.25 * th2, 0.5)
    q4 = lin(1.0 - 0.5 * th2, 1.0 - 0.25 * th2)
    q_new = lin(1.0 - th2 * (0.5 - th2 / 24.0), 1.0 - th2 / 6.0)

    def accel(qs: Comps, vs: Comps) -> Comps:
        z = _body_z(qs)
        a = (thrust * z[0], thrust * z[1], thrust * z[2] - g)
        if drag is not None:
            a = tuple(ai - di * vi for ai, di, vi in zip(a, drag, vs))
        return a

    a1 = accel(q, v)
    v2 = _axpy(v, a1, 0.5 * h)
    a2 = accel(q2, v2)
    v3 = _axpy(v, a2, 0.5 * h)
    a3 = accel(q3, v3)
    v4 = _axpy(v, a3, h)
    a4 = accel(q4, v4)
    s = h / 6.0
    p_new = tuple(
        pi + s * (vi + 2.0 * v2i + 2.0 * v3i + v4i)
        for pi, vi, v2i, v3i, v4i in zip(p, v, v2, v3, v4)
    )
    v_new = tuple(
        vi + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for vi, b1, b2, b3, b4 in zip(v, a1, a2, a3, a4)
    )
    inv_norm = jax.lax.rsqrt(sum(qi * qi for qi in q_new))
    return p_new, tuple(qi * inv_norm for qi in q_new), v_new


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
