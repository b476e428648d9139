"""The paper's reward R = r_fov_dist + P_speed + P_edge + P_close + r_smooth, plus terminal costs.

Every term is returned separately, per agent (pursuers first). Weights come from the runtime
`RewardWeights`, so a curriculum or the second training stage can change them without a
recompile; shapes and limits come from the static config.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.env import arena
from agilepe.env.config import EnvConfig

TERMS = (
    "fov_dist",
    "speed",
    "edge",
    "close",
    "smooth",
    "out_of_bounds",
    "collision",
    "alive",
    "forfeit",
)
"""Names of the reward terms, in `info["reward_terms"]`."""


@struct.dataclass
class RewardWeights:
    """Runtime reward weights (scalars)."""

    fov_dist: Array
    speed: Array
    edge: Array
    close: Array
    smooth: Array
    out_of_bounds: Array
    collision: Array
    alive: Array
    forfeit: Array

    @classmethod
    def from_config(cls, cfg: EnvConfig) -> RewardWeights:
        """The configured default weights."""
        return cls(**{t: jnp.float32(getattr(cfg.reward, t)) for t in TERMS})


def fov_dist_core(cfg: EnvConfig, w: Array, dist: Array, seen: Array) -> tuple[Array, Array]:
    """Zero-sum core from pursuer→evader distances and nominal visibility, both (N, M).

    Rule for N-vs-M: each evader j is scored by its nearest pursuer among those that see it,
    d̃_j = min{d_pj : p sees j}, or D_max if none does. Evader j gets −w·(1 − d̃_j / D_max);
    that nearest seeing pursuer gets +w·(1 − d̃_j / D_max) (summed over the evaders it scores).
    Returns (pursuer core (N,), evader core (M,)); the two sum to zero.
    """
    d_max = cfg.reward.d_max
    masked = jnp.where(seen, jnp.minimum(dist, d_max), d_max)
    d_tilde = jnp.min(masked, axis=0)
    seen_by_any = jnp.any(seen, axis=0)
    score = jnp.where(seen_by_any, w * (1.0 - d_tilde / d_max), 0.0)
    nearest = jnp.argmin(masked, axis=0)
    scorer = (jnp.arange(dist.shape[0])[:, None] == nearest[None, :]) & seen_by_any
    pursuer = jnp.sum(jnp.where(scorer, score[None, :], 0.0), axis=1)
    return pursuer, -score


def speed_cost(cfg: EnvConfig, w: Array, vel: Array) -> Array:
    """−w·min(exp(k·(|v| − v_max)) − 1, cap) above the structural speed limit, else 0."""
    excess = jnp.maximum(jnp.linalg.norm(vel, axis=-1) - cfg.reward.speed_limit, 0.0)
    # Capped: per-step costs that outgrow the terminal penalty teach a fast drone to crash.
    raw = jnp.exp(jnp.minimum(cfg.reward.speed_sharpness * excess, 30.0)) - 1.0
    return -w * jnp.minimum(raw, cfg.reward.speed_cap)


def edge_cost(cfg: EnvConfig, w: Array, pos: Array, vel: Array | None = None) -> Array:
    """−w·Σ_faces depth² inside the margin of walls, floor and ceiling.

    depth = (margin − distance)/margin of the position, or, with `vel` and `edge_brake` > 0,
    the larger of that and the depth of the predicted stopping point (which may lie beyond a
    face: its depth counts up to 2, one margin past it).
    """
    m = cfg.reward.edge_margin
    if m <= 0.0:
        return jnp.zeros(pos.shape[:-1])
    depth = jnp.clip((m - arena.boundary_distances(pos, cfg)) / m, 0.0, 1.0)
    r = cfg.reward
    if vel is not None and r.edge_brake > 0.0:
        speed = jnp.linalg.norm(vel, axis=-1, keepdims=True)
        stop = pos + vel * (r.edge_lag + speed / (2.0 * r.edge_brake))
        ahead = jnp.clip((m - arena.boundary_distances(stop, cfg)) / m, 0.0, 2.0)
        depth = jnp.maximum(depth, ahead)
    return -w * jnp.sum(depth * depth, axis=-1)


def close_cost(cfg: EnvConfig, w: Array, pair_dist: Array) -> Array:
    """−w·Σ_{j≠i} ((d_safe − d_ij)/d_safe)² for every other agent inside the safety distance."""
    ds = cfg.safety_distance
    depth = jnp.clip((ds - pair_dist) / ds, 0.0, 1.0)
    depth = depth * (1.0 - jnp.eye(pair_dist.shape[0]))
    return -w * jnp.sum(depth * depth, axis=-1)


def smooth_cost(w: Array, action: Array, previous: Array) -> tuple[Array, Array]:
    """(−w·‖a_t − a_{t−1}‖², the unweighted ‖Δa‖²) on normalized CTBR commands."""
    delta = jnp.sum(jnp.square(action - previous), axis=-1)
    return -w * delta, delta


def unplayed_weight(cfg: EnvConfig, remaining: Array) -> Array:
    """Σ_{k=1..R} γ^k for R unplayed steps at γ = 1 − 1/H: the rest's worth at one reward per step."""
    g = 1.0 - 1.0 / cfg.reward.forfeit_horizon
    return g * (1.0 - jnp.power(g, remaining)) / (1.0 - g)


def forfeit_terms(
    cfg: EnvConfig, w: RewardWeights, ended: Array, remaining: Array, failed: Array, lost: Array
) -> tuple[Array, Array]:
    """(alive, forfeit) per agent (pursuers first) for one step.

    `failed` (A,) marks agents that left, crashed or collided, `lost` (M,) evaders that left or
    were captured, `ended` whether the episode terminated early with `remaining` steps unplayed.
    Alive: w_alive now, plus w_alive for the rest to every agent that did not fail. Forfeit: the
    lost evaders' rest at the worst core −w_forfeit·w_fov each, the pursuers sharing the
    opposite (zero-sum); a crashed pursuer forfeits nothing, since blind scores 0 for both.
    """
    n = cfg.num_pursuers
    rest = jnp.where(ended, unplayed_weight(cfg, remaining), 0.0)
    alive = w.alive * (1.0 + rest * ~failed)
    stake = w.forfeit * w.fov_dist * rest
    evader = -stake * lost
    pursuer = jnp.full((n,), -jnp.sum(evader) / n)
    return alive, jnp.concatenate([pursuer, evader])
