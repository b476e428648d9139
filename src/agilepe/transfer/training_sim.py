"""The same matches in the training simulator: the environment's own step, batched.

`initial_states` draws the episodes' starts from the environment's reset (spawn poses,
headings, obstacles, and the randomized dynamics of the training simulator); MuJoCo flies
from the same poses. `fly` plays every episode once with the environment's `advance`
(actuator model and randomization as the policy's config has them), the policies acting on the
environment's own observations, as `agilepe eval` plays them, and records what
`transfer.score` needs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from agilepe.env.pursuit_evasion import (
    EnvParams,
    EnvState,
    PursuitEvasion,
    batch_reset,
    select_arenas,
)
from agilepe.policies.base import Policy
from agilepe.sim import quaternion as Q
from agilepe.transfer.score import Batch


def initial_states(
    env: PursuitEvasion, key: Array, episodes: int, params: EnvParams | None = None
) -> EnvState:
    """`episodes` fresh episode states (batched), one reset key each."""
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be ≥ 1")
    return batch_reset(env, key, episodes, params)[1]


def start_poses(states: EnvState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (E, A, 3), headings (E, A), obstacles (E, K, 4)) of batched episode starts."""
    d = states.drones
    return np.asarray(d.pos), np.asarray(Q.yaw(d.quat)), np.asarray(states.obstacles)


def fly(
    env: PursuitEvasion,
    pursuer: Policy,
    evader: Policy,
    states: EnvState,
    key: Array,
    pursuer_params=None,
    evader_params=None,
) -> tuple[Batch, dict[str, np.ndarray]]:
    """(flown episodes, the environment's own episode info at each end) from batched starts."""
    out = _fly(env, pursuer, evader, states, key, pursuer_params, evader_params)
    out = jax.device_get(out)
    e = len(out["length"])
    batch = Batch(
        pos=np.asarray(out["pos"]),
        quat=np.asarray(out["quat"]),
        action=np.asarray(out["action"]),
        length=np.asarray(out["length"]),
        obstacles=np.asarray(states.obstacles),
        stopped=np.zeros((e, env.num_agents), bool),
    )
    return batch, {k: np.asarray(v) for k, v in out["episode"].items()}


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _fly(env, pursuer, evader, states, key, p_params, e_params):
    e = states.t.shape[0]
    k_p, k_e, k_run = jax.random.split(key, 3)
    mem_p, mem_e = pursuer.init(k_p, env, e), evader.init(k_e, env, e)
    zeros = jnp.zeros(e, bool)
    info0 = {
        "in_fov_rate": jnp.zeros(e),
        "out_of_bounds": zeros,
        "length": jnp.zeros(e, jnp.int32),
    }

    def step(carry, key):
        state, mem_p, mem_e, finished, info = carry
        obs = jax.vmap(env.observe)(state)
        kp, ke = jax.random.split(key)
        a_p, mem_p = pursuer.act(p_params, env, kp, obs, state, mem_p)
        a_e, mem_e = evader.act(e_params, env, ke, obs, state, mem_e)
        actions = jnp.clip(jnp.concatenate([a_p, a_e], axis=1), -1.0, 1.0)
        stepped, _, done, step_info = jax.vmap(env.advance)(state, actions)
        ends = done & ~finished
        now = {k: step_info["episode"][k] for k in info0}
        info = jax.tree.map(lambda r, x: jnp.where(ends, x, r), info, now)
        state = select_arenas(finished, state, stepped)
        rec = {
            "pos": state.drones.pos,
            "quat": state.drones.quat,
            "action": jnp.where(finished[:, None, None], 0.0, actions),
        }
        return (state, mem_p, mem_e, finished | done, info), rec

    keys = jax.random.split(k_run, env.cfg.episode_steps)
    carry = (states, mem_p, mem_e, zeros, info0)
    (_, _, _, _, info), rec = jax.lax.scan(step, carry, keys)
    first = {"pos": states.drones.pos[None], "quat": states.drones.quat[None]}
    swap = lambda x: jnp.swapaxes(x, 0, 1)
    return {
        "pos": swap(jnp.concatenate([first["pos"], rec["pos"]])),
        "quat": swap(jnp.concatenate([first["quat"], rec["quat"]])),
        "action": swap(rec["action"]),
        "length": info["length"],
        "episode": info,
    }
