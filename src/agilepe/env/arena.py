"""The arena: bounds, obstacle placement, spawn sampling, distances to the boundary."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from agilepe.env.config import EnvConfig


def spawn_candidates(cfg: EnvConfig) -> int:
    """Proposals per spawn: most fit at once (evaders are proposed at the right distance);
    obstacles take room, so more proposals are made when there are any."""
    return 4 if cfg.num_obstacles == 0 else 8


def lower_upper(cfg: EnvConfig) -> tuple[Array, Array]:
    """Arena corners (3,): x, y centred on the origin, z from the floor."""
    x, y, z = cfg.arena
    return jnp.array([-x / 2, -y / 2, 0.0]), jnp.array([x / 2, y / 2, z])


def out_of_bounds(pos: Array, cfg: EnvConfig) -> Array:
    """Outside the box, or on (or under) the floor (…,)."""
    lo, hi = lower_upper(cfg)
    return jnp.any((pos <= lo) | (pos >= hi), axis=-1)


def boundary_distances(pos: Array, cfg: EnvConfig) -> Array:
    """Distances (…, 6) to the six faces: −x, −y, floor, +x, +y, ceiling."""
    lo, hi = lower_upper(cfg)
    return jnp.concatenate([pos - lo, hi - pos], axis=-1)


def _first_valid(candidates: Array, ok: Array) -> Array:
    """The first candidate whose `ok` is True (the last one if none is).

    A backwards chain of selects: under vmap an indexed read would be a gather, a slow pass
    of its own on a CPU.
    """
    out = candidates[-1]
    for i in range(candidates.shape[0] - 2, -1, -1):
        out = jnp.where(ok[i], candidates[i], out)
    return out


def obstacle_grid(cfg: EnvConfig) -> int:
    """Cells per side of the placement grid: each cell fits the largest cylinder plus the gap."""
    cell = 2.0 * cfg.obstacle_radius[1] + cfg.obstacle_gap
    return max(int(min(cfg.arena[:2]) // cell), 1)


def obstacle_uniforms(cfg: EnvConfig) -> int:
    """How many uniform numbers :func:`place_obstacles` consumes."""
    return 0 if cfg.num_obstacles == 0 else obstacle_grid(cfg) ** 2 + 4 * cfg.num_obstacles


def _distinct_cells(u: Array, cells: int) -> Array:
    """len(u) distinct cell indices drawn uniformly without replacement (no sort: a sort
    under vmap is slow on a CPU, while these few masked reductions fuse)."""
    free = jnp.ones(cells, jnp.float32)
    ids = jnp.arange(cells)
    picked = []
    for i in range(u.shape[0]):
        rank = jnp.minimum(jnp.floor(u[i] * (cells - i)), cells - i - 1)
        # Prefix counts unrolled: batched, cumsum and tiny matmuls are slow passes on a CPU.
        run, prefix = 0.0, []
        for j in range(cells):
            run = run + free[j]
            prefix.append(run)
        c = jnp.argmax((jnp.stack(prefix) > rank) & (free > 0))
        picked.append(c)
        free = free * (ids != c)
    return jnp.stack(picked)


def place_obstacles(u: Array, cfg: EnvConfig) -> Array:
    """Random non-overlapping cylinders (K, 4) as [x, y, radius, height] from uniforms `u`.

    K distinct cells of a grid are drawn uniformly without replacement, and each cylinder is placed
    uniformly inside its cell, kept half a gap from the cell's edges: no two can overlap, and
    unlike rejection sampling the cost is fixed, which matters since the auto-reset runs
    every step.
    """
    k = cfg.num_obstacles
    if k == 0:
        return jnp.zeros((0, 4), jnp.float32)
    g = obstacle_grid(cfg)
    cells = _distinct_cells(u[:k], g * g)
    v = u[g * g :].reshape(k, 4)
    lo, hi = lower_upper(cfg)
    size = (hi[:2] - lo[:2]) / g
    r_lo, r_hi = cfg.obstacle_radius
    h_lo, h_hi = cfg.obstacle_height
    r = r_lo + v[:, 2] * (r_hi - r_lo)
    h = h_lo + v[:, 3] * (h_hi - h_lo)
    corner = lo[:2] + size * jnp.stack([cells % g, cells // g], -1)
    pad = r[:, None] + 0.5 * cfg.obstacle_gap
    xy = corner + pad + v[:, :2] * jnp.maximum(size - 2.0 * pad, 0.0)
    return jnp.concatenate([xy, r[:, None], h[:, None]], axis=-1)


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


def spawn_uniforms(cfg: EnvConfig) -> int:
    """How many uniform numbers :func:`spawn_positions` consumes."""
    return cfg.num_agents * spawn_candidates(cfg) * 4


def spawn_positions(u: Array, cfg: EnvConfig, cylinders: Array, scale: Array = 1.0) -> Array:
    """Pursuer then evader positions (A, 3) inside the spawn box, clear of obstacles.

    `u` holds :func:`spawn_uniforms` uniform numbers in [0, 1). `scale` multiplies the
    `spawn_separation` range (a runtime curriculum value), never below the safety distance.

    Pursuers are uniform in the box. Each evader is proposed at a distance drawn from
    `spawn_separation` from a random pursuer, at a bearing within ±135° of the direction to the
    arena centre, so most proposals already have the right separation. A proposal is kept if
    it is inside the box, clear of obstacles and at least the safety distance from every
    earlier spawn (else the last one, clamped into the box).
    """
    lo, hi = lower_upper(cfg)
    m = cfg.spawn_margin
    box_lo = jnp.array([lo[0] + m, lo[1] + m, cfg.spawn_height[0]])
    box_hi = jnp.array([hi[0] - m, hi[1] - m, cfg.spawn_height[1]])
    clearance = cfg.obstacle_gap + cfg.drone_radius
    n, a = cfg.num_pursuers, cfg.num_agents
    u = u.reshape(a, spawn_candidates(cfg), 4)
    s_lo, s_hi = (jnp.maximum(x * scale, cfg.safety_distance) for x in cfg.spawn_separation)
    placed: list[Array] = []
    for i in range(a):
        ui = u[i]
        if i < n:
            cand = box_lo + ui[:, :3] * (box_hi - box_lo)
        else:
            dist = s_lo + ui[:, 0] * (s_hi - s_lo)
            which = jnp.minimum((ui[:, 3] * n).astype(jnp.int32), n - 1)
            anchor = jnp.broadcast_to(placed[0], (ui.shape[0], 3))
            for j in range(1, n):
                anchor = jnp.where((which == j)[:, None], placed[j], anchor)
            # Bearings within ±135° of the direction to the arena centre: few land outside.
            toward = jnp.arctan2(-anchor[:, 1], -anchor[:, 0])
            bearing = toward + 0.75 * jnp.pi * (2.0 * ui[:, 1] - 1.0)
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
                ok &= (nearest >= s_lo - 1e-4) & (nearest <= s_hi + 1e-4)
        # If no proposal fits, the last one, clamped into the box (never outside the arena).
        placed.append(jnp.clip(_first_valid(cand, ok), box_lo, box_hi))
    return jnp.stack(placed)


PINNED_UNIFORMS = 10
"""Uniform numbers one pinned start takes (:func:`pinned_start`)."""


def pinned_start(u: Array, cfg: EnvConfig, cylinders: Array) -> tuple[Array, Array, Array, Array]:
    """A start with pursuer 0 pinned at a side wall by evader 0: (positions (2, 3), pursuer
    yaw, velocities (2, 3), clear) from `u` (PINNED_UNIFORMS,) uniform numbers in [0, 1).

    The pursuer is 0.25–0.6 m from a random side wall, facing into the arena within ±45°,
    drifting at up to 0.5 m/s toward the wall; the evader is 0.7–1.2 m off it within
    ±`cfg.pinned_bearing` of its heading (30°: in its cone; kept 0.25 m inside the arena), at its
    height ± 0.3 m, closing at up to 1.5 m/s: a state the game itself seldom reaches (an
    evader close to the pursuer while it is at a wall). `clear` is false where it would touch
    an obstacle.
    """
    lo, hi = lower_upper(cfg)
    # Arithmetic rather than indexed updates: the auto-reset builds a start every step, and
    # scatters at a traced index are slow passes of their own on a CPU.
    face = jnp.minimum(jnp.floor(u[0] * 4), 3.0)  # x−, y−, x+, y+
    on_x = jnp.where((face == 0) | (face == 2), 1.0, 0.0)
    sign = jnp.where(face < 2, -1.0, 1.0)
    outward = sign * jnp.stack([on_x, 1.0 - on_x, 0.0])
    along = jnp.stack([1.0 - on_x, on_x, 0.0])
    half_along = on_x * hi[1] + (1.0 - on_x) * hi[0] - cfg.spawn_margin
    half_across = on_x * hi[0] + (1.0 - on_x) * hi[1]
    gap = 0.25 + 0.35 * u[1]
    z = cfg.spawn_height[0] + u[2] * (cfg.spawn_height[1] - cfg.spawn_height[0])
    up = jnp.array([0.0, 0.0, 1.0])
    p = outward * (half_across - gap) + along * (half_along * (2 * u[3] - 1)) + up * z
    inward = jnp.arctan2(-outward[1], -outward[0])
    yaw = inward + jnp.radians(45.0) * (2 * u[4] - 1)
    bearing = yaw + jnp.radians(cfg.pinned_bearing) * (2 * u[5] - 1)
    dist = 0.7 + 0.5 * u[6]
    e = p + dist * jnp.stack([jnp.cos(bearing), jnp.sin(bearing), 0.0])
    e = e + up * 0.3 * (2 * u[7] - 1)
    e = jnp.clip(e, lo + 0.25, hi - 0.25)  # near a corner the bearing can point at a side wall
    v_p = outward * 0.5 * u[8]
    v_e = (p - e) / jnp.maximum(jnp.linalg.norm(p - e), 1e-6) * 1.5 * u[9]
    pos = jnp.stack([p, e])
    clear = jnp.all(clear_of_obstacles(pos, cylinders, cfg.obstacle_gap + cfg.drone_radius))
    return pos, yaw, jnp.stack([v_p, v_e]), clear
