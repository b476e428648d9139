"""Observation layout and construction: what each agent's policy sees, in a documented vector.

Per agent, in this order (the layout below names a slice for every part):

  own_pos (3), own_quat (4), own_vel (3)          quaternion (w, x, y, z)
  own_commands (4·C)                               last C normalized CTBR actions, newest first
  for each opponent slot o (max(N, M) slots):
    opp{o}_history (7·H)                           last H steps, newest first, each
                                                   [rel pos (3), rel vel (3), visible flag];
                                                   rel entries = mask_value when not visible
                                                   (`history_mode: sightings`: the last H
                                                   sightings, flag 1 now, 0.5 remembered)
    opp{o}_attitude (6·H)                          the same H steps, newest first, each the
                                                   opponent's body axes [x_B (3), z_B (3)]:
                                                   its camera axis and its thrust axis;
                                                   mask_value when not visible
    opp{o}_since_seen (1)                          seconds since last visible (capped at 10 s)
    opp{o}_present (1)                             1 if the slot holds an opponent (N-vs-M padding)
  for each teammate slot (max(N, M) − 1 slots):
    mate{k} (7)                                    [rel pos (3), rel vel (3), present]
  for each observed obstacle (the nearest first):
    obstacle{k} (5)                                [rel x, rel y, radius, height, present]

The list is the `obs_frame: world` layout. By default (`obs_frame: heading`) every vector in
it is instead expressed in the agent's heading frame (world axes turned by its yaw ψ, z up):
own_pos is the position from the arena's centre, and own_vel, the relative entries, the body
axes and the obstacles' offsets are turned by −ψ. That layout adds two parts, own_heading
after the own attitude and walls at the end:

  own_heading (2)                                  [cos ψ, sin ψ]: the world heading itself
                                                   (left out with `observe_heading: false`)
  walls (8)                                        distances (m) to the arena's side walls
                                                   along 8 horizontal rays at k·45° from ahead,
                                                   counter-clockwise (`wall_nearness`
                                                   > 0: exp(−d / wall_nearness) instead)

The own attitude is then the tilt alone (the heading-frame axes, or the yaw-free quaternion with
w ≥ 0). The commands are body-frame, so in this frame a quarter turn of the world changes only
own_heading: the network need not learn to turn every input by its own yaw (in world axes a
pursuer's exits followed the heading it spawned with; README).

Relative quantities are `other − self`, and the opponent's body axes are in the same frame, so
the policy compares the opponent's camera axis with the line of sight directly (−rel pos · x_B
/ |rel pos| is the cosine of its view angle on the observer). Two columns of the rotation
matrix are a continuous attitude code (a quaternion is not: q and −q are one attitude) and the
third column is their cross product. The attitude entry of step k shares the visible flag of
history entry k. Opponent slot o holds evader o for a pursuer and pursuer o for an evader. A
deployment runtime builds the same vector with the same layout.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from agilepe.env.config import EnvConfig

SINCE_SEEN_CAP = 10.0
"""Seconds at which 'time since last seen' saturates (also its value before the first sighting)."""

ENTRY = 7
"""Numbers per opponent history entry: rel pos (3), rel vel (3), visible flag (1)."""

REMEMBERED = 0.5
"""The visible flag of a `history_mode: sightings` entry seen before this step (1: this step)."""

ATTITUDE = 6
"""Numbers per opponent attitude entry: body x axis (3) and body z axis (3), world frame."""


def body_axes(quat: Array) -> Array:
    """Attitude entry (…, 6) of unit quaternions (…, 4): body x and z axes in world coordinates.

    Columns 0 and 2 of R_B^W, written out: building the full matrix costs a CPU pass more.
    """
    w, x, y, z = (quat[..., i] for i in range(4))
    return jnp.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y + w * z),
            2 * (x * z - w * y),
            2 * (x * z + w * y),
            2 * (y * z - w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )


RAYS = 8
"""Horizontal wall rays in the heading frame's observation, k · 45° from ahead."""


def heading(quat: Array) -> Array:
    """(cos ψ, sin ψ) (…, 2) of unit quaternions (…, 4): the body x axis projected on the
    horizontal plane, normalized ((1, 0) for a nose pointing straight up or down)."""
    forward = body_axes(quat)
    hx, hy = forward[..., 0], forward[..., 1]
    n = jnp.sqrt(hx * hx + hy * hy)
    ok = n > 1e-6
    safe = jnp.where(ok, n, 1.0)
    return jnp.stack([jnp.where(ok, hx / safe, 1.0), jnp.where(ok, hy / safe, 0.0)], -1)


def half_turn(head: Array) -> Array:
    """The yaw quaternion (…, 4) of a heading (cos ψ, sin ψ) (…, 2), by the half-angle square
    roots (w ≥ 0; the sign of its z part flips where ψ crosses 180°)."""
    c, s = head[..., 0], head[..., 1]
    ch = jnp.sqrt(jnp.maximum(0.5 * (1 + c), 0.0))
    sh = jnp.where(s < 0, -1.0, 1.0) * jnp.sqrt(jnp.maximum(0.5 * (1 - c), 0.0))
    zero = jnp.zeros_like(c)
    return jnp.stack([ch, zero, zero, sh], -1)


def turn_xy(v: Array, c: Array, s: Array) -> Array:
    """v (…, ≥2) with its (x, y) part turned by the angle whose cosine and sine are c and s
    (broadcast over v's leading axes); the other components are left as they are."""
    x, y = v[..., :1], v[..., 1:2]
    return jnp.concatenate([c * x - s * y, s * x + c * y, v[..., 2:]], -1)


def wall_rays(pos: Array, head: Array, arena: tuple[float, float, float]) -> Array:
    """(…, RAYS) distances (m) from `pos` (…, 3) to the side walls along horizontal rays at
    k · 360° / RAYS from the heading `head` (…, 2), counter-clockwise; 0 outside the arena."""
    c, s = head[..., :1], head[..., 1:2]
    angles = np.arange(RAYS) * (2 * np.pi / RAYS)
    ca, sa = jnp.asarray(np.cos(angles)), jnp.asarray(np.sin(angles))
    ux, uy = c * ca - s * sa, s * ca + c * sa
    far = float(np.hypot(arena[0], arena[1]))

    def along(u: Array, p: Array, half: float) -> Array:
        reach = half - jnp.sign(u) * p
        return jnp.where(jnp.abs(u) > 1e-6, reach / jnp.maximum(jnp.abs(u), 1e-6), far)

    t = jnp.minimum(along(ux, pos[..., :1], arena[0] / 2), along(uy, pos[..., 1:2], arena[1] / 2))
    return jnp.clip(t, 0.0, far)


def wall_code(rays: Array, nearness: float) -> Array:
    """The wall rays as observed: distances (m) at `nearness` 0, else exp(−d / nearness)."""
    if nearness <= 0:
        return rays
    return jnp.exp(-rays / nearness)


def layout(cfg: EnvConfig) -> dict[str, slice]:
    """Named slices of the observation vector, in order."""
    heading_frame = cfg.obs_frame == "heading"
    parts: list[tuple[str, int]] = [
        ("own_pos", 3),
        ("own_attitude", ATTITUDE) if cfg.own_attitude == "axes" else ("own_quat", 4),
        *([("own_heading", 2)] if cfg.heading_observed else []),
        ("own_vel", 3),
        ("own_commands", 4 * cfg.command_history),
    ]
    for o in range(cfg.max_opponents):
        parts += [
            (f"opp{o}_history", ENTRY * cfg.history),
            (f"opp{o}_attitude", ATTITUDE * cfg.history),
            (f"opp{o}_since_seen", 1),
            (f"opp{o}_present", 1),
        ]
    for k in range(cfg.max_opponents - 1):
        parts.append((f"mate{k}", 7))
    for k in range(cfg.observed_obstacles):
        parts.append((f"obstacle{k}", 5))
    if heading_frame:
        parts.append(("walls", RAYS))
    out, start = {}, 0
    for name, size in parts:
        out[name] = slice(start, start + size)
        start += size
    return out


def obs_dim(cfg: EnvConfig) -> int:
    """Length of one agent's observation vector."""
    return max(s.stop for s in layout(cfg).values())


def team_tables(cfg: EnvConfig) -> dict[str, np.ndarray]:
    """Static index tables: each agent's opponent slots and teammate slots, with validity."""
    n, m = cfg.num_pursuers, cfg.num_evaders
    a, o = cfg.num_agents, cfg.max_opponents
    opp = np.zeros((a, o), np.int32)
    opp_ok = np.zeros((a, o), bool)
    mate = np.zeros((a, max(o - 1, 0)), np.int32)
    mate_ok = np.zeros((a, max(o - 1, 0)), bool)
    for i in range(a):
        team = list(range(n)) if i < n else list(range(n, n + m))
        others = list(range(n, n + m)) if i < n else list(range(n))
        for s, j in enumerate(others):
            opp[i, s], opp_ok[i, s] = j, True
        for s, j in enumerate([j for j in team if j != i]):
            mate[i, s], mate_ok[i, s] = j, True
        # Padding slots point at the agent itself and are flagged absent.
        opp[i, ~opp_ok[i]] = i
        mate[i, ~mate_ok[i]] = i
    return {"opp": opp, "opp_ok": opp_ok, "mate": mate, "mate_ok": mate_ok}
