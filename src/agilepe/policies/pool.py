"""A pool of frozen policies as one opponent: each arena plays its own member.

    opp = PoolOpponent(LearnedPolicy("evader", net, ppo, deterministic=False))
    params = {"pool": pool.params, "probs": probs}          # (capacity, ...) and (capacity,)
    trainer = Trainer(env, "pursuer", opp, ...)             # any Policy serves as an opponent

Every arena carries the index of the member it faces (in the opponent memory). When its episode
ends the arena draws a new member from `probs` (inside the jitted rollout), so FSP and PFSP
resample per arena at episode boundaries; the probabilities are an argument, so changing them
never recompiles. With `params["index"]` (B,) the members are fixed instead (cross-evaluation).
The forward pass gathers each arena's member parameters and runs one vmapped MLP.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.env.roles import Role
from agilepe.policies.base import Policy
from agilepe.policies.learned import LearnedPolicy, action_offset


def gather(pool_params: Any, index) -> Any:
    """Member params at `index`: a scalar gives one policy, an (n,) array a stacked (n, …) batch.

    JAX clamps out-of-range indices instead of failing, so pass indices < the pool's size.
    """
    return jax.tree.map(lambda p: p[index], pool_params)


EXPLOITER_PREFIX = "exploit"
"""Names of pool members a league's main exploiter archived (`league.exploiter`): exploit1, …"""


def newest_main(names: list[str]) -> str:
    """The newest of `names` (slot order) that a main learner archived, not an exploiter."""
    mains = [n for n in names if not n.startswith(EXPLOITER_PREFIX)]
    return (mains or names)[-1]


@dataclass(frozen=True)
class PoolOpponent(Policy):
    """Members of a stacked pool, one per arena, as one policy."""

    policy: LearnedPolicy
    """Architecture, role and sampling mode shared by every member."""

    @property
    def role(self) -> Role:
        """The pool's role."""
        return self.policy.role

    @property
    def label(self) -> str:
        """Name for tables."""
        return f"pool:{self.policy.role}"

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> dict:
        """Every arena draws its member on its first step."""
        return {
            "index": jnp.zeros((num_envs,), jnp.int32),
            "fresh": jnp.ones((num_envs,), bool),
        }

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: dict) -> dict:
        """Arenas whose episode ended draw a new member on their next step."""
        return {**memory, "fresh": memory["fresh"] | done}

    def member_index(self, memory: dict) -> Array:
        """The member each arena plays."""
        return memory["index"]

    def act(
        self,
        params: dict,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: dict,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, dict]:
        """Actions (B, team, 4): each arena's member on its own observations."""
        b = obs.shape[0]
        k_draw, k_act = jax.random.split(key)
        if "index" in params:
            index = jnp.broadcast_to(jnp.asarray(params["index"], jnp.int32), (b,))
        else:
            logits = jnp.log(jnp.maximum(params["probs"], 0.0))
            drawn = jax.random.categorical(k_draw, logits, shape=(b,)).astype(jnp.int32)
            index = jnp.where(memory["fresh"], drawn, memory["index"])
        member = gather(params["pool"], index)
        team = env.team(self.role)
        o = obs[:, team.start : team.stop]
        a = jax.vmap(self.policy.forward)(member, o, jax.random.split(k_act, b))
        return a + action_offset(env), {"index": index, "fresh": jnp.zeros((b,), bool)}


@dataclass(frozen=True)
class MixedOpponent(Policy):
    """A pool member in most arenas, the scripted opponent in a share of them (`league.
    scripted_share`): each arena draws which at every episode start, so the learners keep
    meeting the simple patterns the warm-up taught them alongside the archived policies.

    Memory is the pool's plus `script` (B,) bool and the scripted policy's memory under
    `smem`; `index` is −1 in scripted arenas, so their episodes stay out of the win rates.
    `params["share"]` is data: changing it never recompiles.
    """

    pool: PoolOpponent
    scripted: Policy
    """A policy of the pool's role (a scripted one in the league) that plays the share."""

    @property
    def role(self) -> Role:
        """The opponents' role."""
        return self.pool.role

    @property
    def label(self) -> str:
        """Name for tables."""
        return f"{self.pool.label}+{self.scripted.label}"

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> dict:
        """Every arena draws pool-or-script and its member on its first step."""
        k_p, k_s = jax.random.split(key)
        return {
            **self.pool.init(k_p, env, num_envs),
            "script": jnp.zeros((num_envs,), bool),
            "smem": self.scripted.init(k_s, env, num_envs),
        }

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: dict) -> dict:
        """Finished arenas redraw on their next step; the scripted memory resets as usual."""
        pool_mem = self.pool.reset_done(key, env, done, memory)
        smem = self.scripted.reset_done(key, env, done, memory["smem"])
        return {**pool_mem, "smem": smem}

    def act(
        self,
        params: dict,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: dict,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, dict]:
        """Each arena's action from its pool member or from the script."""
        k_pool, k_s, k_draw = jax.random.split(key, 3)
        b = obs.shape[0]
        fresh = memory["fresh"]
        drawn = jax.random.uniform(k_draw, (b,)) < params["share"]
        script = jnp.where(fresh, drawn, memory["script"])
        pool_mem = {"index": jnp.maximum(memory["index"], 0), "fresh": fresh}
        a_pool, pool_mem = self.pool.act(params, env, k_pool, obs, state, pool_mem, speed_scale)
        a_s, smem = self.scripted.act(None, env, k_s, obs, state, memory["smem"], speed_scale)
        action = jnp.where(script[:, None, None], a_s, a_pool)
        index = jnp.where(script, -1, pool_mem["index"])
        return action, {**pool_mem, "index": index, "script": script, "smem": smem}

    def member_index(self, memory: dict) -> Array:
        """The member each arena plays; −1 where it plays the script."""
        return memory["index"]
