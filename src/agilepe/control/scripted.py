"""Rule-based pursuers and evaders: pure functions (view, memory, key) → (action, memory).

Every behaviour produces a desired velocity or acceleration and a heading; one flight layer
(:func:`fly`) adds wall, floor, ceiling and obstacle repulsion, an integral on the vertical
velocity error, and the geometric controller. The registry in :mod:`agilepe.policies.scripted`
names them ``scripted:<name>`` for configs and the command line.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.config import Validated, bounded, nested
from agilepe.control.geometric import ControllerConfig, accelerate
from agilepe.control.perception import Memory, View, nearest_opponent, safe_box, unit
from agilepe.env.pursuit_evasion import PursuitEvasion
from agilepe.sim import quaternion as Q


@dataclass(frozen=True)
class ScriptConfig(Validated):
    """Parameters of the scripted behaviours (speeds in m/s before the runtime speed scale)."""

    controller: ControllerConfig = nested(ControllerConfig)
    """The geometric controller the scripts fly with."""
    pursuer_speed: float = bounded(3.0, 0.1, 20.0)
    """Top speed of scripted pursuers."""
    evader_speed: float = bounded(2.5, 0.1, 20.0)
    """Top speed of scripted evaders."""
    standoff: float = bounded(1.0, 0.0, 5.0)
    """Distance pursuers hold from the target (keeps clear of the 0.6 m safety distance)."""
    pn_gain: float = bounded(3.0, 0.0, 10.0)
    """N of proportional navigation."""
    closing_gain: float = bounded(1.5, 0.0, 20.0)
    """PN closing-speed term (1/s): drives the closing speed toward k·(distance − standoff)."""
    velocity_gain: float = bounded(3.0, 0.1, 20.0)
    """Velocity-error gain (1/s) of the flight layer."""
    integral_gain: float = bounded(2.0, 0.0, 20.0)
    """Gain (1/s²) on the integrated vertical velocity error."""
    brake_acceleration: float = bounded(2.5, 0.1, 20.0)
    """Deceleration (m/s²) the wall speed limit plans with (well below the thrust limit, so
    the actuator delay and the tilt-up time fit inside it)."""
    stop_distance: float = bounded(0.5, 0.0, 2.0)
    """Distance (m) from a wall or cylinder at which the planned stop ends."""
    wall_margin: float = bounded(0.5, 0.1, 3.0)
    """Distance to a wall, floor, ceiling or cylinder at which repulsion starts (m)."""
    wall_gain: float = bounded(6.0, 0.0, 100.0)
    """Repulsion acceleration (m/s²) at contact."""
    cruise_height: float = bounded(1.5, 0.2, 50.0)
    """Height evaders return toward (m)."""
    break_distance: float = bounded(2.5, 0.1, 20.0)
    """Break-turn evaders dodge when the pursuer is closer than this (m)."""
    weave_period: float = bounded(2.0, 0.1, 20.0)
    """Period (s) of the weaving evader's lateral oscillation."""
    orbit_radius: float = bounded(1.5, 0.1, 10.0)
    """Radius (m) of the fast-spinning evader's orbit about the arena centre."""
    spin_rate: float = bounded(3.14159, 0.0, 20.0)
    """Yaw rate (rad/s) of the fast-spinning evader (clipped to the command limit)."""
    search_rate: float = bounded(1.5, 0.0, 20.0)
    """Yaw rate (rad/s) a pursuer turns at while it has no target in view."""
    waypoint_timeout: float = bounded(4.0, 0.1, 60.0)
    """Seconds before a waypoint evader picks a new waypoint anyway."""
    press_distance: float = bounded(0.9, 0.3, 5.0)
    """Distance (m) the pressing evader holds from the pursuer."""


@dataclass(frozen=True)
class Ctx:
    """What a behaviour needs besides the view and memory (static, hashable)."""

    env: PursuitEvasion
    cfg: ScriptConfig


def heading_to(pos: Array, target: Array) -> Array:
    """Yaw (rad) that points body +x from `pos` toward `target` in the horizontal plane."""
    d = target - pos
    return jnp.arctan2(d[1], d[0])


def _horizontal(v: Array) -> Array:
    return v * jnp.array([1.0, 1.0, 0.0])


def repulsion(ctx: Ctx, view: View) -> Array:
    """Acceleration (3,) away from walls, floor, ceiling and observed cylinders, damping the
    velocity toward each one inside the margin, so scripts stay inside the arena."""
    cfg = ctx.cfg
    sx, sy, sz = ctx.env.cfg.arena
    lo = jnp.array([-sx / 2, -sy / 2, 0.0])
    hi = jnp.array([sx / 2, sy / 2, sz])
    m = cfg.wall_margin
    p, v = view.pos, view.vel
    near_lo = jnp.clip((m - (p - lo)) / m, 0.0, 1.0)
    near_hi = jnp.clip((m - (hi - p)) / m, 0.0, 1.0)
    push = cfg.wall_gain * (near_lo - near_hi)
    damp = cfg.velocity_gain * (near_lo * jnp.maximum(-v, 0.0) - near_hi * jnp.maximum(v, 0.0))
    acc = push + damp
    if view.obstacles.shape[0]:
        rel = view.obstacles[:, :2]  # cylinder centre − self
        dist = jnp.linalg.norm(rel, axis=-1)
        gap = dist - view.obstacles[:, 2] - ctx.env.cfg.drone_radius
        below = p[2] < view.obstacles[:, 3] + 0.3
        w = jnp.clip((m - gap) / m, 0.0, 1.0) * view.obstacles[:, 4] * below
        away = -rel / jnp.maximum(dist, 1e-6)[:, None]
        toward_speed = jnp.maximum(-jnp.sum(v[:2] * away, -1), 0.0)
        a_xy = jnp.sum(
            (w * (cfg.wall_gain + cfg.velocity_gain * toward_speed))[:, None] * away, axis=0
        )
        acc = acc + jnp.concatenate([a_xy, jnp.zeros(1)])
    return acc


def fly(
    ctx: Ctx,
    view: View,
    mem: Memory,
    accel: Array,
    yaw: Array,
    yaw_rate: Array | None = None,
) -> tuple[Array, Memory]:
    """Normalized action for a desired acceleration, with repulsion and the vertical integral."""
    dt = ctx.env.cfg.sim.control_dt
    accel = accel + repulsion(ctx, view)
    # The integral acts on the vertical velocity error the command implies: under a thrust
    # scale error a pure PD loop settles with an altitude offset of g·error/k_p.
    vz_err = accel[2] / ctx.cfg.velocity_gain
    integral = jnp.clip(mem.integral + dt * vz_err, -2.0, 2.0)
    accel = accel.at[2].add(ctx.cfg.integral_gain * integral)
    action = accelerate(view.quat, accel, yaw, ctx.env.cfg.sim, ctx.cfg.controller, yaw_rate)
    return action, mem.replace(integral=integral)


def limit_approach(ctx: Ctx, view: View, v: Array) -> Array:
    """Cap the velocity toward each known opponent, each observed cylinder, and each wall, the
    floor and the ceiling, at the speed from which the braking acceleration still stops in
    front of it (outside the safety distance for opponents)."""
    cfg = ctx.cfg
    sx, sy, sz = ctx.env.cfg.arena
    p = view.pos
    # The distance left shrinks by the current approach speed times the loop's lag (velocity
    # loop time constant plus actuator delay), so the drone starts braking in time.
    lag = 1.0 / cfg.velocity_gain + 0.1

    def stop(d, approach):
        room = d - cfg.stop_distance - lag * jnp.maximum(approach, 0.0)
        return jnp.sqrt(2.0 * cfg.brake_acceleration * jnp.maximum(room, 0.0))

    # Opponents (a collision ends the episode with a penalty for both): the closing speed
    # toward each known one is capped by what still stops outside the safety distance.
    clear = ctx.env.cfg.safety_distance - cfg.stop_distance
    for j in range(view.opp_pos.shape[0]):
        rel = view.opp_pos[j] - p
        dist = jnp.linalg.norm(rel)
        toward = rel / jnp.maximum(dist, 1e-6)
        opp_along = jnp.dot(view.opp_vel[j], toward)
        closing = jnp.dot(view.vel, toward) - opp_along
        allowed = stop(dist - clear, closing) + opp_along
        excess = jnp.maximum(jnp.dot(v, toward) - allowed, 0.0) * view.opp_known[j]
        v = v - excess * toward
    for j in range(view.obstacles.shape[0]):
        o = view.obstacles[j]
        dist = jnp.linalg.norm(o[:2])
        toward = jnp.concatenate([o[:2] / jnp.maximum(dist, 1e-6), jnp.zeros(1)])
        gap = dist - o[2] - ctx.env.cfg.drone_radius
        active = (o[4] > 0.5) & (p[2] < o[3] + 0.3)
        excess = jnp.maximum(jnp.dot(v, toward) - stop(gap, jnp.dot(view.vel, toward)), 0.0)
        excess = excess * active
        v = v - excess * toward
    # Walls last: they take priority over everything else.
    lo = p - jnp.array([-sx / 2, -sy / 2, 0.0])
    hi = jnp.array([sx / 2, sy / 2, sz]) - p
    v = jnp.clip(v, -stop(lo, -view.vel), stop(hi, view.vel))
    return v


def velocity_accel(ctx: Ctx, view: View, v_des: Array, speed: Array) -> Array:
    """Acceleration that drives the velocity toward `v_des`, limited to `speed` and to what
    can still stop before the walls."""
    n = jnp.linalg.norm(v_des)
    v_des = v_des * jnp.minimum(1.0, speed / jnp.maximum(n, 1e-6))
    v_des = limit_approach(ctx, view, v_des)
    return ctx.cfg.velocity_gain * (v_des - view.vel)


def fly_velocity(
    ctx: Ctx,
    view: View,
    mem: Memory,
    v_des: Array,
    speed: Array,
    yaw: Array,
    yaw_rate: Array | None = None,
) -> tuple[Array, Memory]:
    """Normalized action for a desired velocity: :func:`velocity_accel`, then :func:`fly`."""
    return fly(ctx, view, mem, velocity_accel(ctx, view, v_des, speed), yaw, yaw_rate)


def goto_velocity(ctx: Ctx, view: View, target: Array, v_ff: Array) -> Array:
    """Velocity toward a position setpoint clamped into the safe box, plus a feedforward."""
    lo, hi = safe_box(ctx.env)
    err = jnp.clip(target, lo, hi) - view.pos
    return v_ff + ctx.cfg.controller.position_gain * err


# ----- pursuers ---------------------------------------------------------------------------


def _search(ctx: Ctx, view: View, mem: Memory, speed: Array):
    """No target known: back to the arena centre at cruise height, turning to look around."""
    centre = jnp.array([0.0, 0.0, ctx.cfg.cruise_height])
    v = goto_velocity(ctx, view, centre, jnp.zeros(3))
    return fly_velocity(
        ctx,
        view,
        mem,
        v,
        speed,
        Q.yaw(view.quat),
        jnp.float32(ctx.cfg.search_rate),
    )


def _lost(view: View, target: Array, known: Array, standoff: float) -> Array:
    """Search instead of chase: never seen, or at the last-seen point without seeing it."""
    arrived = jnp.linalg.norm(target - view.pos) < standoff + 0.3
    return ~known | (arrived & ~jnp.any(view.opp_visible))


def chase_or_search(
    ctx: Ctx, view: View, mem: Memory, v: Array, speed: Array, tgt: Array, known: Array
) -> tuple[Array, Memory]:
    """Fly velocity `v` with the camera on the target, or search when it is lost."""
    chase = fly_velocity(ctx, view, mem, v, speed, heading_to(view.pos, tgt))
    return _pick(_lost(view, tgt, known, ctx.cfg.standoff), _search(ctx, view, mem, speed), chase)


def pure_pursuit(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Fly straight at the target (no lead), stopping at the standoff, camera on the target."""
    tgt, _, _, known = nearest_opponent(view)
    los = tgt - view.pos
    dist = jnp.linalg.norm(los)
    v = unit(los) * jnp.clip(1.5 * (dist - ctx.cfg.standoff), -speed, speed)
    return chase_or_search(ctx, view, mem, v, speed, tgt, known)


def proportional_navigation(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """True PN, a = N·V_c·(Ω × r̂), plus a closing-speed term toward the standoff distance."""
    cfg = ctx.cfg
    tgt, tvel, _, known = nearest_opponent(view)
    r = tgt - view.pos
    v_rel = tvel - view.vel
    dist = jnp.maximum(jnp.linalg.norm(r), 1e-3)
    r_hat = r / dist
    omega = jnp.cross(r, v_rel) / dist**2
    closing = -jnp.dot(r, v_rel) / dist
    a_pn = cfg.pn_gain * jnp.maximum(closing, 0.5) * jnp.cross(omega, r_hat)
    closing_des = jnp.clip(1.5 * (dist - cfg.standoff), -speed, speed)
    a_close = cfg.closing_gain * (closing_des - closing) * r_hat
    # As a velocity command one loop time ahead, so the speed cap and the wall and opponent
    # limits of the velocity layer apply to PN too.
    v = view.vel + (a_pn + a_close) / cfg.velocity_gain
    return chase_or_search(ctx, view, mem, v, speed, tgt, known)


def direct_tracker(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Rigid direct tracking: hold a fixed offset behind the line of sight at the target's
    height, matching its velocity, so the target stays on the camera axis."""
    tgt, tvel, _, known = nearest_opponent(view)
    los = _horizontal(tgt - view.pos)
    ref = tgt - ctx.cfg.standoff * 1.3 * unit(los)
    v = goto_velocity(ctx, view, ref, tvel)
    return chase_or_search(ctx, view, mem, v, speed, tgt, known)


# ----- evaders ----------------------------------------------------------------------------


def cruise_velocity(ctx: Ctx, view: View) -> Array:
    """Vertical velocity back toward cruise height."""
    return jnp.array([0.0, 0.0, 1.0]) * (ctx.cfg.cruise_height - view.pos[2])


def watch_heading(view: View, mem: Memory, threat: Array, known: Array) -> Array:
    """Heading toward the pursuer when known (to keep it in view); else a yaw setpoint half a
    radian ahead of the current heading, so the evader turns to look for it."""
    return jnp.where(known, heading_to(view.pos, threat), Q.yaw(view.quat) + 0.5 * mem.side)


def flee(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Run along the line of sight away from the pursuer; a potential field of walls and
    cylinders bends the path so the evader slides along walls instead of hitting them."""
    threat, _, _, known = nearest_opponent(view)
    away = _horizontal(unit(view.pos - threat))
    # Walls as a potential: (1/d − 1/d0) pushes grow steeply near the boundary; the centre
    # pull keeps a cornered evader from settling where the flee and wall forces cancel.
    sx, sy, _ = ctx.env.cfg.arena
    d0 = 1.5
    p = view.pos
    d_lo = jnp.maximum(p[:2] - jnp.array([-sx / 2, -sy / 2]), 0.05)
    d_hi = jnp.maximum(jnp.array([sx / 2, sy / 2]) - p[:2], 0.05)
    field = jnp.where(d_lo < d0, 1 / d_lo - 1 / d0, 0.0) - jnp.where(
        d_hi < d0, 1 / d_hi - 1 / d0, 0.0
    )
    push = jnp.concatenate([0.6 * field, jnp.zeros(1)])
    centre_pull = -0.15 * _horizontal(p)
    v = speed * unit(away + push + centre_pull) + cruise_velocity(ctx, view)
    v = jnp.where(known, v, goto_velocity(ctx, view, mem.home, jnp.zeros(3)))
    return fly_velocity(ctx, view, mem, v, speed, watch_heading(view, mem, threat, known))


def break_turn(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Wait near home; when the pursuer is close and (believed) pointing at it, dodge hard
    sideways out of its cone, to the side with more room."""
    threat, _, p_heading, known = nearest_opponent(view)
    los = _horizontal(view.pos - threat)
    dist = jnp.linalg.norm(view.pos - threat)
    in_cone = jnp.dot(p_heading, unit(view.pos - threat)) > jnp.cos(
        jnp.radians(ctx.env.cfg.fov_half_angle) + 0.2
    )
    perp = unit(jnp.array([-los[1], los[0], 0.0]))
    side = jnp.where(jnp.dot(perp, -view.pos) >= 0.0, 1.0, -1.0)
    dodge = (speed * (side * perp + 0.3 * unit(los))) + cruise_velocity(ctx, view)
    hold = goto_velocity(ctx, view, mem.home, jnp.zeros(3))
    trigger = known & (dist < ctx.cfg.break_distance) & in_cone
    v = jnp.where(trigger, dodge, hold)
    return fly_velocity(ctx, view, mem, v, speed, watch_heading(view, mem, threat, known))


def weave(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Move away from the pursuer while oscillating sideways across its line of sight."""
    threat, _, _, known = nearest_opponent(view)
    los = jnp.where(known, _horizontal(view.pos - threat), jnp.array([1.0, 0.0, 0.0]))
    perp = unit(jnp.array([-los[1], los[0], 0.0]))
    phase = 2 * jnp.pi * mem.timer / ctx.cfg.weave_period
    lateral = mem.side * jnp.sin(phase) * perp
    v = (
        speed * (0.9 * lateral + 0.4 * unit(los))
        - 0.3 * _horizontal(view.pos)
        + cruise_velocity(ctx, view)
    )
    return fly_velocity(ctx, view, mem, v, speed, watch_heading(view, mem, threat, known))


def waypoints(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Fly between random waypoints in the safe box; a new one on arrival or timeout."""
    lo, hi = safe_box(ctx.env)
    threat, _, _, known = nearest_opponent(view)
    arrived = jnp.linalg.norm(mem.waypoint - view.pos) < 0.4
    timeout = jnp.mod(mem.timer, ctx.cfg.waypoint_timeout) < ctx.env.cfg.sim.control_dt
    fresh = jax.random.uniform(key, (3,), minval=lo, maxval=hi)
    wp = jnp.where(arrived | timeout, fresh, mem.waypoint)
    mem = mem.replace(waypoint=wp)
    v = goto_velocity(ctx, view, wp, jnp.zeros(3))
    return fly_velocity(ctx, view, mem, v, speed, watch_heading(view, mem, threat, known))


def fast_spin(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Orbit the arena centre while spinning about the yaw axis as fast as the limits allow."""
    r = ctx.cfg.orbit_radius
    omega = mem.side * jnp.minimum(speed, 2.0) / r
    theta = jnp.arctan2(view.pos[1], view.pos[0]) + omega * 0.25
    ref = jnp.array([r * jnp.cos(theta), r * jnp.sin(theta), ctx.cfg.cruise_height])
    tangent = omega * r * jnp.array([-jnp.sin(theta), jnp.cos(theta), 0.0])
    v = goto_velocity(ctx, view, ref, tangent)
    return fly_velocity(
        ctx,
        view,
        mem,
        v,
        speed,
        Q.yaw(view.quat),
        mem.side * jnp.float32(ctx.cfg.spin_rate),
    )


def press(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Crowd the pursuer: hold `press_distance` off it, between it and the arena's centre,
    moving with it and sliding round it, so a pursuer that backs away from a close evader
    backs toward a wall (the state the league's own evaders never produce)."""
    threat, t_vel, _, known = nearest_opponent(view)
    rel = unit(_horizontal(view.pos - threat))
    inward = unit(_horizontal(-threat))  # from the pursuer toward the arena's centre
    mid = rel + inward
    # Directly on the wall's side of the pursuer the two cancel: go round on the own side.
    spot = jnp.where(jnp.linalg.norm(mid) > 0.2, unit(mid), jnp.array([-rel[1], rel[0], 0.0]))
    target = (threat + ctx.cfg.press_distance * spot).at[2].set(threat[2])
    slide = mem.side * 0.3 * speed * jnp.array([-spot[1], spot[0], 0.0])
    v = goto_velocity(ctx, view, target, _horizontal(t_vel) + slide)
    v = jnp.where(known, v, goto_velocity(ctx, view, mem.home, jnp.zeros(3)))
    return fly_velocity(ctx, view, mem, v, speed, watch_heading(view, mem, threat, known))


def hover(ctx: Ctx, view: View, mem: Memory, key: Array, speed: Array):
    """Hold the spawn point and heading: a static target."""
    v = goto_velocity(ctx, view, mem.home, jnp.zeros(3))
    return fly_velocity(ctx, view, mem, v, speed, mem.home_yaw)


def _pick(cond: Array, a: tuple[Array, Memory], b: tuple[Array, Memory]):
    return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)
