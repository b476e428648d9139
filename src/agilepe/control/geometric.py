"""Geometric controller: desired acceleration (and heading) → CTBR command, by differential flatness.

    z_des = (a_des + g e_z) / |a_des + g e_z|              desired thrust direction
    T     = (a_des + g e_z) · z_B                          collective thrust along the current body z
    R_des = [x_des, y_des, z_des], x_des ⟂ z_des facing the heading ψ
    ω     = −K_R · ½ vee(R_desᵀ R − Rᵀ R_des)              body rates from the SO(3) attitude error

clipped to the command limits. A position / velocity tracking layer on top gives a_des from
setpoints, for scripted behaviours. Pure JAX, shapes (…, 3) and (…, 4), vmap-able.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
from jax import Array

from agilepe.config import Validated, bounded
from agilepe.sim import quaternion as Q
from agilepe.sim.commands import ctbr_to_action
from agilepe.sim.config import SimConfig


@dataclass(frozen=True)
class ControllerConfig(Validated):
    """Gains of the geometric controller and its tracking layer."""

    attitude_gain: tuple[float, float, float] = bounded((6.0, 6.0, 3.0), 0.0, 100.0)
    """K_R (1/s) per body axis: body-rate command per radian of attitude error."""
    position_gain: float = bounded(2.0, 0.0, 100.0)
    """k_p (1/s²) of the tracking layer."""
    velocity_gain: float = bounded(2.5, 0.0, 100.0)
    """k_d (1/s) of the tracking layer."""
    max_acceleration: float = bounded(8.0, 0.1, 100.0)
    """Largest horizontal-plus-vertical desired acceleration (m/s²) the tracking layer asks for."""


def _vee(m: Array) -> Array:
    """vee map of a skew-symmetric matrix (…, 3, 3) → (…, 3)."""
    return jnp.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def acceleration_to_ctbr(
    quat: Array, accel: Array, yaw: Array, sim_cfg: SimConfig, ctrl: ControllerConfig
) -> tuple[Array, Array]:
    """(thrust (…,), body rates (…, 3)) that realize world acceleration `accel` at heading `yaw`."""
    g = jnp.array([0.0, 0.0, sim_cfg.gravity], jnp.float32)
    f = accel + g
    norm = jnp.linalg.norm(f, axis=-1, keepdims=True)
    # Free fall is not realizable with positive thrust: keep the last direction (body z) then.
    rot = Q.to_matrix(quat)
    z_body = rot[..., :, 2]
    z_des = jnp.where(norm > 1e-6, f / jnp.maximum(norm, 1e-6), z_body)
    thrust = jnp.clip(jnp.sum(f * z_body, axis=-1), sim_cfg.thrust_min, sim_cfg.thrust_max)
    heading = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), jnp.zeros_like(yaw)], axis=-1)
    y_des = jnp.cross(z_des, heading)
    y_norm = jnp.linalg.norm(y_des, axis=-1, keepdims=True)
    # Heading parallel to the thrust direction (a 90° tilt): fall back to the body y axis.
    y_des = jnp.where(y_norm > 1e-6, y_des / jnp.maximum(y_norm, 1e-6), rot[..., :, 1])
    x_des = jnp.cross(y_des, z_des)
    r_des = jnp.stack([x_des, y_des, z_des], axis=-1)
    err = 0.5 * _vee(jnp.swapaxes(r_des, -1, -2) @ rot - jnp.swapaxes(rot, -1, -2) @ r_des)
    rates = -jnp.asarray(ctrl.attitude_gain, jnp.float32) * err
    limit = jnp.asarray(sim_cfg.rate_max, jnp.float32)
    return thrust, jnp.clip(rates, -limit, limit)


def track(
    pos: Array,
    vel: Array,
    quat: Array,
    pos_ref: Array,
    vel_ref: Array,
    yaw: Array,
    sim_cfg: SimConfig,
    ctrl: ControllerConfig,
    accel_ff: Array | None = None,
) -> Array:
    """Normalized action (…, 4) that tracks a position / velocity setpoint at heading `yaw`."""
    a = ctrl.position_gain * (pos_ref - pos) + ctrl.velocity_gain * (vel_ref - vel)
    if accel_ff is not None:
        a = a + accel_ff
    n = jnp.linalg.norm(a, axis=-1, keepdims=True)
    a = a * jnp.minimum(1.0, ctrl.max_acceleration / jnp.maximum(n, 1e-9))
    thrust, rates = acceleration_to_ctbr(quat, a, yaw, sim_cfg, ctrl)
    return ctbr_to_action(thrust, rates, sim_cfg)
