"""Matches: a pursuer policy against an evader policy, one full episode per arena, batched.

Both sides are :class:`~agilepe.policies.base.Policy` objects (scripted, learned, pool
members, or any new kind), their weights passed as `pursuer_params` / `evader_params`. Every
arena plays exactly one episode from its own reset: no auto-reset, so no episode is cut short
or counted twice, and the per-episode numbers are independent samples for confidence
intervals.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh

from agilepe.env.pursuit_evasion import EnvParams, PursuitEvasion, select_arenas
from agilepe.policies.base import Policy
from agilepe.rl import devices as D

METRICS = ("in_fov_rate", "capture", "out_of_bounds", "mean_distance", "smoothness", "length")
"""Per-episode results `play` returns (plus pursuer_oob, evader_oob, collision, and each
role's command change: pursuer_du, evader_du)."""


def play(
    env: PursuitEvasion,
    pursuer: Policy,
    evader: Policy,
    key: Array,
    episodes: int,
    *,
    pursuer_params=None,
    evader_params=None,
    env_params: EnvParams | None = None,
    record: int = 0,
    ic_period: int | None = None,
    mesh: Mesh | None = None,
) -> dict[str, np.ndarray]:
    """Per-episode results (episodes,) of `episodes` arenas, each playing one episode.

    With a `mesh` of k devices (`rl.devices.arena_mesh`) whose size divides `episodes`, the
    arenas are split over its devices (the results equal one device's up to float rounding).

    `ic_period` = k makes arena a start like arena a mod k (blocks of pairs that share initial
    conditions with a k-episode match of the same key). `record` > 0 also returns the trajectories of the first `record` arenas under "trajectory"
    (pos, vel, quat (record, T, A, ·), obstacles (record, K, 4), lengths (record,)).
    """
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be ≥ 1")
    params = env.default_params() if env_params is None else env_params
    period = episodes if ic_period is None else ic_period
    if period < 1 or episodes % period:
        raise ValueError(f"ic_period = {ic_period} must divide episodes = {episodes}")
    if mesh is not None and (mesh.size == 1 or episodes % mesh.size):
        mesh = None  # nothing to split, or arenas that do not split evenly: one device
    out = _play(
        env,
        pursuer,
        evader,
        key,
        episodes,
        pursuer_params,
        evader_params,
        params,
        record,
        period,
        mesh,
    )
    out = D.to_host(out)
    result = {k: np.asarray(v) for k, v in out.items() if k != "trajectory"}
    if record:
        result["trajectory"] = {k: np.asarray(v) for k, v in out["trajectory"].items()}
    return result


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 4, 8, 9, 10))
def _play(env, pursuer, evader, key, episodes, p_params, e_params, params, record, period, mesh):
    k_reset, k_p, k_e, k_run = jax.random.split(key, 4)
    reset_keys = jnp.tile(jax.random.split(k_reset, period), (episodes // period, 1))
    obs, state = jax.vmap(lambda k: env.reset(k, params))(reset_keys)
    mem_p = pursuer.init(k_p, env, episodes)
    mem_e = evader.init(k_e, env, episodes)
    n = env.num_pursuers
    zeros_b = jnp.zeros(episodes, bool)
    result0 = {
        "in_fov_rate": jnp.zeros(episodes),
        "capture": zeros_b,
        "out_of_bounds": zeros_b,
        "mean_distance": jnp.zeros(episodes),
        "smoothness": jnp.zeros(episodes),
        "length": jnp.zeros(episodes, jnp.int32),
        "pursuer_oob": zeros_b,
        "evader_oob": zeros_b,
        "collision": zeros_b,
    }
    du0 = {
        "sum": jnp.zeros((episodes, env.num_agents)),
        "n": jnp.zeros(episodes),
        "prev": jnp.zeros((episodes, env.num_agents, 4)),
    }

    def step(carry, xs):
        key, t = xs
        obs, state, mem_p, mem_e, finished, result, du = carry
        kp, ke = jax.random.split(key)
        a_p, mem_p = pursuer.act(p_params, env, kp, obs, state, mem_p)
        a_e, mem_e = evader.act(e_params, env, ke, obs, state, mem_e)
        actions = jnp.concatenate([a_p, a_e], axis=1)
        # ‖Δa‖ of the commands the env applies (clipped), from each episode's second step on.
        applied = jnp.clip(actions, -1.0, 1.0)
        live = (~finished & (t > 0)).astype(jnp.float32)
        delta = jnp.linalg.norm(applied - du["prev"], axis=-1) * live[:, None]
        du = {"sum": du["sum"] + delta, "n": du["n"] + live, "prev": applied}
        stepped, _, done, info = jax.vmap(env.advance)(state, actions)
        ends = done & ~finished
        left = info["left"]
        now = {
            **{k: info["episode"][k] for k in METRICS},
            "pursuer_oob": jnp.any(left[:, :n], axis=1),
            "evader_oob": jnp.any(left[:, n:], axis=1),
            "collision": info["terminated"] & ~jnp.any(left, axis=1),
        }
        result = jax.tree.map(lambda r, x: jnp.where(ends, x, r), result, now)
        # Finished arenas stay frozen at their last state (their later steps are discarded).
        state = select_arenas(finished, state, stepped)
        obs = jax.vmap(env.observe)(state)
        finished = finished | done
        rec = {}
        if record:
            d = state.drones
            rec = {"pos": d.pos[:record], "vel": d.vel[:record], "quat": d.quat[:record]}
        return (obs, state, mem_p, mem_e, finished, result, du), rec

    steps = env.cfg.episode_steps
    keys = jax.random.split(k_run, steps)
    carry = (obs, state, mem_p, mem_e, zeros_b, result0, du0)
    if mesh is not None:  # every per-arena value split along the arenas; the scan keeps it
        carry = D.constrain(carry, D.rollout_layout(mesh, carry))
    (_, state, _, _, _, result, du), rec = jax.lax.scan(step, carry, (keys, jnp.arange(steps)))
    per_step = du["sum"] / jnp.maximum(du["n"], 1.0)[:, None]
    result["pursuer_du"] = per_step[:, :n].mean(axis=1)
    result["evader_du"] = per_step[:, n:].mean(axis=1)
    if record:
        result["trajectory"] = {
            **{k: jnp.swapaxes(v, 0, 1) for k, v in rec.items()},
            "obstacles": state.obstacles[:record],
            "lengths": result["length"][:record],
        }
    return result
