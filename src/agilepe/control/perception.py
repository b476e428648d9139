"""What a scripted agent knows: its own state, its opponents' estimates, nearby obstacles.

Two perception settings:

- ``limited``: built from the agent's own observation vector only, i.e. what its cone shows.
  A lost opponent keeps its last-seen estimate (position and velocity held, age counting up);
  its camera axis is read from the observation while it is seen, and assumed to point at this
  agent once it is lost (the cautious guess).
- ``omniscient``: the true opponent states, read from the environment state.

Both give the same :class:`View`, so every behaviour runs under either setting, and a
limited script cannot read hidden state because it never receives the environment state.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.env.observation import ENTRY, REMEMBERED, half_turn, turn_xy
from agilepe.env.observation import heading as heading_of
from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, take
from agilepe.sim import quaternion as Q


@struct.dataclass
class View:
    """One agent's picture of the world at this step (shapes for O opponent slots, K obstacles)."""

    pos: Array
    """Own position (3,)."""
    quat: Array
    """Own attitude (4,)."""
    vel: Array
    """Own velocity (3,)."""
    opp_pos: Array
    """Opponents' positions (O, 3): measured when visible, else the held estimate."""
    opp_vel: Array
    """Opponents' velocities (O, 3), as opp_pos."""
    opp_heading: Array
    """Opponents' camera axes (O, 3); limited perception reads them while the opponent is
    seen and assumes a lost opponent looks at this agent."""
    opp_visible: Array
    """Seen this step (O,)."""
    opp_known: Array
    """Present and seen at least once this episode (O,)."""
    opp_age: Array
    """Seconds since each opponent was last seen (O,)."""
    obstacles: Array
    """Nearest cylinders (K, 5): rel x, rel y, radius, height, present."""


@struct.dataclass
class Memory:
    """A scripted agent's own state across steps (one agent; batch with leading axes)."""

    est_pos: Array
    """Last-seen opponent positions (O, 3)."""
    est_vel: Array
    """Last-seen opponent velocities (O, 3)."""
    known: Array
    """Opponent seen at least once this episode (O,)."""
    age: Array
    """Seconds since last seen (O,)."""
    home: Array
    """Where the agent was at its first step (3,)."""
    home_yaw: Array
    """Heading at its first step."""
    waypoint: Array
    """Current waypoint (3,) for waypoint-style behaviours."""
    timer: Array
    """Seconds since the episode began (phase of periodic behaviours)."""
    side: Array
    """±1, drawn per episode: which way to turn or weave first."""
    integral: Array
    """Integral of the vertical velocity error (m): removes the altitude bias of a thrust error."""
    started: Array
    """False until the first step has set `home`."""


def init_memory(key: Array, env: PursuitEvasion) -> Memory:
    """A fresh memory for one agent at the start of an episode."""
    o = env.cfg.max_opponents
    k1, k2 = jax.random.split(key)
    lo, hi = safe_box(env)
    return Memory(
        est_pos=jnp.zeros((o, 3)),
        est_vel=jnp.zeros((o, 3)),
        known=jnp.zeros(o, bool),
        age=jnp.full(o, 1e3),
        home=jnp.zeros(3),
        home_yaw=jnp.float32(0.0),
        waypoint=jax.random.uniform(k1, (3,), minval=lo, maxval=hi),
        timer=jnp.float32(0.0),
        side=jnp.where(jax.random.bernoulli(k2), 1.0, -1.0),
        integral=jnp.float32(0.0),
        started=jnp.bool_(False),
    )


def safe_box(env: PursuitEvasion, margin: float = 0.8) -> tuple[Array, Array]:
    """The part of the arena scripted agents aim into, `margin` inside every wall."""
    sx, sy, sz = env.cfg.arena
    m = min(margin, 0.45 * min(sx, sy, sz))
    return jnp.array([-sx / 2 + m, -sy / 2 + m, m]), jnp.array([sx / 2 - m, sy / 2 - m, sz - m])


def own_heading(env: PursuitEvasion, obs: Array, heading: Array | None = None) -> Array | None:
    """The agent's (cos ψ, sin ψ) (2,): from its observation, else `heading` (the compass a
    script flies with when `observe_heading` is off); None in the world frame."""
    if env.cfg.heading_observed:
        return obs[env.obs_layout["own_heading"]]
    if env.cfg.obs_frame != "heading":
        return None
    if heading is None:
        raise ValueError("this observation leaves out the heading: pass the agent's own")
    return heading


def view_from_observation(env: PursuitEvasion, obs: Array, heading: Array | None = None) -> View:
    """The limited view: one agent's observation row (obs_dim,) parsed by the layout, with
    its own `heading` (2,) where the observation leaves it out (`own_heading`)."""
    lay = env.obs_layout
    cfg = env.cfg
    head = own_heading(env, obs, heading)
    world = _to_world(head)
    pos, vel = world(obs[lay["own_pos"]]), world(obs[lay["own_vel"]])
    if "own_quat" in lay:
        quat = obs[lay["own_quat"]]
        if head is not None:  # the tilt quaternion, turned back by the heading
            quat = Q.multiply(half_turn(head), quat)
    else:  # `own_attitude: axes`
        axes = obs[lay["own_attitude"]]
        quat = Q.from_axes(world(axes[:3]), world(axes[3:]))
    rows = []
    for o in range(cfg.max_opponents):
        newest = obs[lay[f"opp{o}_history"]][:ENTRY]
        newest = jnp.concatenate([world(newest[:3]), world(newest[3:6]), newest[6:]])
        axes = world(obs[lay[f"opp{o}_attitude"]][:3])
        present = obs[lay[f"opp{o}_present"]][0] > 0.5
        now = newest[6] > 0.5 * (1.0 + REMEMBERED)  # 1: seen this step; a memory is below
        rows.append((newest[:3], newest[3:6], now & present, axes))
    rel_p = jnp.stack([r[0] for r in rows])
    rel_v = jnp.stack([r[1] for r in rows])
    visible = jnp.stack([r[2] for r in rows])
    opp_pos = pos + rel_p
    seen_axis = jnp.stack([r[3] for r in rows])
    return View(
        pos=pos,
        quat=quat,
        vel=vel,
        opp_pos=opp_pos,
        opp_vel=vel + rel_v,
        opp_heading=jnp.where(visible[:, None], seen_axis, unit(pos - opp_pos)),
        opp_visible=visible,
        opp_known=visible,
        opp_age=jnp.zeros(cfg.max_opponents),
        obstacles=_obstacles(env, obs, world),
    )


def view_from_state(env: PursuitEvasion, obs: Array, state: EnvState, agent: int) -> View:
    """The omniscient view of agent `agent` (static index): true opponent states."""
    d = state.drones
    idx = env._tables["opp"][agent]
    present = jnp.asarray(env._tables["opp_ok"][agent])
    opp_quat = take(d.quat, idx[None])[0]
    return View(
        pos=d.pos[agent],
        quat=d.quat[agent],
        vel=d.vel[agent],
        opp_pos=take(d.pos, idx[None])[0],
        opp_vel=take(d.vel, idx[None])[0],
        opp_heading=Q.rotate(opp_quat, jnp.array([1.0, 0.0, 0.0])),
        opp_visible=present,
        opp_known=present,
        opp_age=jnp.zeros(idx.shape[0]),
        obstacles=_obstacles(env, obs, _to_world(own_heading(env, obs, heading_of(d.quat[agent])))),
    )


def _obstacles(env: PursuitEvasion, obs: Array, world: Callable[[Array], Array]) -> Array:
    k = env.cfg.observed_obstacles
    if k == 0:
        return jnp.zeros((0, 5))
    return jnp.stack([world(obs[env.obs_layout[f"obstacle{j}"]]) for j in range(k)])


def _to_world(head: Array | None) -> Callable[[Array], Array]:
    """The map of one observation row's vectors back to world axes: the identity in the world
    frame (`head` None), else their (x, y) part turned by +ψ."""
    if head is None:
        return lambda v: v
    return lambda v: turn_xy(v, head[0], head[1])


def remember(view: View, mem: Memory, dt: float) -> tuple[View, Memory]:
    """Merge this step's view into memory; the returned view holds estimates for lost opponents."""
    vis = view.opp_visible
    est_pos = jnp.where(vis[:, None], view.opp_pos, mem.est_pos)
    est_vel = jnp.where(vis[:, None], view.opp_vel, mem.est_vel)
    known = mem.known | vis
    age = jnp.where(vis, 0.0, jnp.minimum(mem.age + dt, 1e3))
    first = ~mem.started
    mem = mem.replace(
        est_pos=est_pos,
        est_vel=est_vel,
        known=known,
        age=age,
        home=jnp.where(first, view.pos, mem.home),
        home_yaw=jnp.where(first, Q.yaw(view.quat), mem.home_yaw),
        started=jnp.bool_(True),
    )
    heading = jnp.where(vis[:, None], view.opp_heading, unit(view.pos - est_pos))
    view = view.replace(
        opp_pos=est_pos, opp_vel=est_vel, opp_known=known, opp_age=age, opp_heading=heading
    )
    return view, mem


def nearest_opponent(view: View) -> tuple[Array, Array, Array, Array]:
    """(position, velocity, heading, known) of the nearest known opponent."""
    dist = jnp.linalg.norm(view.opp_pos - view.pos, axis=-1)
    dist = jnp.where(view.opp_known, dist, jnp.inf)
    i = jnp.argmin(dist)
    return view.opp_pos[i], view.opp_vel[i], view.opp_heading[i], view.opp_known[i]


def unit(v: Array) -> Array:
    """v / |v| along the last axis (zero vectors stay near zero)."""
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-6)
