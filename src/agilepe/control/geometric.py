"""Geometric controller: desired acceleration (and heading) → CTBR command, by differential flatness.

    z_des = (a_des + g e_z) / |a_des + g e_z|              desired thrust direction
    T     = (a_des + g e_z) · z_B                          collective thrust along the current body z
    ω_xy  = K_xy · (tilt error: z_B → z_des, in body axes)  reduced attitude, tilt first
    ω_z   = K_z · wrap(ψ_des − ψ)                          then heading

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
    # Tilt first, yaw second (reduced-attitude control): the full SO(3) error mixes a large
    # heading error into the roll and pitch commands, and a drone turning to face its target
    # then tilts the wrong way for a moment, which near a wall is a crash.
    axis = jnp.cross(z_body, z_des)
    s = jnp.linalg.norm(axis, axis=-1, keepdims=True)
    c = jnp.sum(z_body * z_des, axis=-1, keepdims=True)
    angle = jnp.arctan2(s, c)
    tilt_world = jnp.where(s > 1e-9, axis / jnp.maximum(s, 1e-9), 0.0) * angle
    tilt_body = jnp.einsum("...ji,...j->...i", rot, tilt_world)
    heading = jnp.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    yaw_err = jnp.arctan2(jnp.sin(yaw - heading), jnp.cos(yaw - heading))
    err = jnp.concatenate([tilt_body[..., :2], yaw_err[..., None]], axis=-1)
    rates = jnp.asarray(ctrl.attitude_gain, jnp.float32) * err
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
    yaw_rate: Array | None = None,
) -> Array:
    """Normalized action (…, 4) that tracks a position / velocity setpoint at heading `yaw`.

    With `yaw_rate` (rad/s) the heading is not held: the body z rate is commanded directly
    (and `yaw` should be the current heading, so the attitude error has no yaw part).
    """
    a = ctrl.position_gain * (pos_ref - pos) + ctrl.velocity_gain * (vel_ref - vel)
    if accel_ff is not None:
        a = a + accel_ff
    return accelerate(quat, a, yaw, sim_cfg, ctrl, yaw_rate)


def accelerate(
    quat: Array,
    accel: Array,
    yaw: Array,
    sim_cfg: SimConfig,
    ctrl: ControllerConfig,
    yaw_rate: Array | None = None,
) -> Array:
    """Normalized action (…, 4) for a desired acceleration, limited to `max_acceleration`."""
    n = jnp.linalg.norm(accel, axis=-1, keepdims=True)
    accel = accel * jnp.minimum(1.0, ctrl.max_acceleration / jnp.maximum(n, 1e-9))
    thrust, rates = acceleration_to_ctbr(quat, accel, yaw, sim_cfg, ctrl)
    if yaw_rate is not None:
        limit = sim_cfg.yaw_rate_max
        rates = rates.at[..., 2].set(jnp.clip(yaw_rate, -limit, limit))
    return ctbr_to_action(thrust, rates, sim_cfg)
