"""Episode scores from flown trajectories, by the environment's rules, for either simulator.

Both simulators hand over the same record — true poses at the start of every step and after
the last, the normalized actions, the episode length — and one function scores it, so the
training simulator and MuJoCo are measured by the same definitions:

- in-FOV rate: the environment's (evader in the pursuer's nominal cone, unoccluded, per step,
  over the full horizon; an episode that ends early gives its remaining steps to the side that
  did not fail), from `PursuitEvasion.sight` on the true poses;
- out of bounds per role, capture, collision: the environment's termination tests;
- smoothness: mean ‖Δa‖ per step of each role's normalized commands (`agilepe eval`'s);
- tracking error: RMS over the steps of ‖ω_flown − ω_cmd‖ (rad/s) per role, ω_flown the mean
  body rate over the step from the attitudes at its ends (2·log(q_k⁻¹ q_k+1) / Δt), ω_cmd the
  commanded rates: how far the vehicle's rotation lags or misses what its policy asked for;
  and its yaw part alone (a quadrotor's yaw is the torque-limited axis).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.env import PursuitEvasion, arena
from agilepe.sim import quaternion as Q
from agilepe.sim.commands import action_to_ctbr

METRICS = (
    "in_fov_rate",
    "pursuer_oob",
    "evader_oob",
    "capture",
    "collision",
    "mean_distance",
    "pursuer_du",
    "evader_du",
    "pursuer_tracking",
    "evader_tracking",
    "pursuer_yaw_tracking",
    "evader_yaw_tracking",
    "length",
)
"""Per-episode scores `score` returns."""


@dataclass
class Batch:
    """Flown episodes, padded to the horizon (the last state repeated)."""

    pos: np.ndarray
    """True positions (E, T + 1, A, 3): row k is the state at the start of step k."""
    quat: np.ndarray
    """True attitudes (E, T + 1, A, 4)."""
    action: np.ndarray
    """Normalized actions (E, T, A, 4) (zeros past the end)."""
    length: np.ndarray
    """Steps flown (E,), ≥ 1."""
    obstacles: np.ndarray
    """Cylinders (E, K, 4)."""
    stopped: np.ndarray
    """Agents (E, A) taken out by a safety layer at the end (counted as leaving)."""


def pad(
    pos: np.ndarray, quat: np.ndarray, action: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode's (L + 1, A, ·) states and (L, A, 4) actions padded to `horizon` steps."""
    steps = len(action)
    if steps < 1 or steps > horizon or len(pos) != steps + 1 or len(quat) != steps + 1:
        raise ValueError(
            f"an episode of {steps} steps needs {steps + 1} states (got {len(pos)}) and at "
            f"most {horizon} steps"
        )
    extra = horizon - steps
    rep = lambda x: np.concatenate([x, np.repeat(x[-1:], extra, axis=0)]) if extra else x
    act = np.concatenate([action, np.zeros((extra, *action.shape[1:]))]) if extra else action
    return rep(np.asarray(pos)), rep(np.asarray(quat)), np.asarray(act)


def score(env: PursuitEvasion, batch: Batch) -> dict[str, np.ndarray]:
    """Per-episode scores (E,) of `METRICS` for a batch of flown episodes."""
    t = env.cfg.episode_steps
    if batch.action.shape[1] != t or batch.pos.shape[1] != t + 1:
        raise ValueError(f"a batch must be padded to the horizon of {t} steps")
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    out = _score(
        env,
        f32(batch.pos),
        f32(batch.quat),
        f32(batch.action),
        jnp.asarray(batch.length, jnp.int32),
        f32(batch.obstacles),
        jnp.asarray(batch.stopped, bool),
    )
    return {k: np.asarray(v) for k, v in out.items()}


@functools.partial(jax.jit, static_argnums=0)
def _score(env, pos, quat, action, length, obstacles, stopped):
    return jax.vmap(lambda *a: _episode(env, *a))(pos, quat, action, length, obstacles, stopped)


def _episode(env: PursuitEvasion, pos, quat, action, length, obstacles, stopped):
    cfg = env.cfg
    n, m = env.num_pursuers, env.num_evaders
    horizon = cfg.episode_steps
    post_p, post_q = pos[1:], quat[1:]  # the state after each step, where the env scores it

    def per_step(p, q):
        tgt, _, vis_nom = env.sight(p, q, obstacles, env.nominal_half_angle)
        dist = jnp.linalg.norm(tgt - p[:, None], axis=-1)
        left = arena.out_of_bounds(p, cfg) | arena.inside_obstacle(p, obstacles, cfg.drone_radius)
        pair = jnp.linalg.norm(p[:, None] - p[None], axis=-1)
        collided = jnp.any((pair < cfg.collision_distance) & ~jnp.eye(len(p), dtype=bool), -1)
        return jnp.any(vis_nom[:n, :m], axis=0), dist[:n, :m], left, collided

    seen, pe_dist, left, collided = jax.vmap(per_step)(post_p, post_q)
    k = jnp.arange(horizon)
    live = k < length
    last = length - 1
    left_end = left[last] | stopped
    terminated = jnp.any(left_end) | jnp.any(collided[last])
    lost = left_end[n:] | jnp.any(pe_dist[last] < cfg.collision_distance, axis=0)
    steps = length.astype(jnp.float32)
    forfeit = jnp.where(terminated & lost, horizon - steps, 0.0)
    in_fov = jnp.sum(seen * live[:, None], axis=0)
    nearest = jnp.min(pe_dist, axis=0)
    # ‖Δa‖ from each episode's second step on, as `agilepe eval` counts it.
    du = jnp.linalg.norm(action[1:] - action[:-1], axis=-1) * live[1:, None]
    du = jnp.sum(du, axis=0) / jnp.maximum(steps - 1.0, 1.0)
    _, cmd = action_to_ctbr(action, cfg.sim)
    diff = _flown_rates(quat[:-1], quat[1:], cfg.sim.control_dt) - cmd
    per_axis = jnp.sum(diff**2 * live[:, None, None], axis=0) / steps  # (A, 3) mean squares
    track, yaw = jnp.sqrt(jnp.sum(per_axis, -1)), jnp.sqrt(per_axis[..., 2])
    return {
        "in_fov_rate": jnp.mean(in_fov + forfeit) / horizon,
        "pursuer_oob": jnp.any(left_end[:n]),
        "evader_oob": jnp.any(left_end[n:]),
        "capture": jnp.any((pe_dist < cfg.collision_distance) & live[:, None, None]),
        "collision": terminated & ~jnp.any(left_end),
        "mean_distance": jnp.mean(jnp.sum(nearest * live[:, None], axis=0)) / steps,
        "pursuer_du": jnp.mean(du[:n]),
        "evader_du": jnp.mean(du[n:]),
        "pursuer_tracking": jnp.mean(track[:n]),
        "evader_tracking": jnp.mean(track[n:]),
        "pursuer_yaw_tracking": jnp.mean(yaw[:n]),
        "evader_yaw_tracking": jnp.mean(yaw[n:]),
        "length": length,
    }


def _flown_rates(q0, q1, dt: float):
    """Mean body rates (…, 3) over a step from its start and end attitudes."""
    dq = Q.multiply(Q.conjugate(q0), q1)
    dq = dq * jnp.where(dq[..., :1] < 0, -1.0, 1.0)  # the short way round
    s = jnp.linalg.norm(dq[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(s, dq[..., :1])
    axis = jnp.where(s > 1e-9, dq[..., 1:] / jnp.maximum(s, 1e-9), 0.0)
    return axis * angle / dt
