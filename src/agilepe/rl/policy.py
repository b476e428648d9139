"""A learned policy behind the same interface as the scripted ones (`init`, `reset_done`, `act`).

Its weights travel as the `params` argument (actor parameters and observation statistics), so
a frozen opponent, an evaluated checkpoint and a pool member all run through one compiled
function whatever their values.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.rl import normalize as N
from agilepe.rl.config import NetworkConfig, PPOConfig
from agilepe.rl.networks import actor_dist, gaussian_sample
from agilepe.sim.commands import hover_action


def action_offset(env: PursuitEvasion) -> Array:
    """What a zero network output commands: hover (T = g, no rates).

    Networks output a residual around hover, so an untrained policy hovers on average instead
    of climbing into the ceiling at T = 1.25 g (the middle of the thrust range).
    """
    return hover_action(env.cfg.sim)


def policy_params(ts) -> dict:
    """The part of a TrainState a policy needs to act: actor weights and observation stats."""
    return {"actor": ts.actor_params, "obs_stats": ts.obs_stats}


def params_from_state(actor: dict, obs_stats: dict) -> dict:
    """Policy params from a checkpoint's raw state dicts (as `checkpoint.load` returns them)."""
    stats = N.RunningStats(**{k: jnp.asarray(v) for k, v in obs_stats.items()})
    return {"actor": jax.tree.map(jnp.asarray, actor), "obs_stats": stats}


@dataclass(frozen=True)
class LearnedPolicy:
    """An MLP Gaussian policy driving every agent of `role` (parameter sharing in a team)."""

    role: str
    net: NetworkConfig
    ppo: PPOConfig
    deterministic: bool = True
    """Act with the mean (evaluation) or sample (training opponents keep exploring: no)."""
    label: str = "learned"

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> Array:
        """No memory: a feed-forward policy (its history is in the observation)."""
        return jnp.zeros((num_envs,))

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: Array) -> Array:
        """Nothing to reset."""
        return memory

    def act(
        self,
        params: dict,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: Array,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, Array]:
        """Actions (B, team, 4) from raw observations (B, A, D)."""
        team = env.team(self.role)
        a = self.forward(params, obs[:, team.start : team.stop], key)
        return a + action_offset(env), memory

    def forward(self, params: dict, obs: Array, key: Array) -> Array:
        """Network output (mean or sample, before the hover offset) for raw observations."""
        if self.ppo.normalize_observations:
            obs = N.normalize(params["obs_stats"], obs, self.ppo.obs_clip)
        mean, log_std = actor_dist(params["actor"], obs, self.net)
        return mean if self.deterministic else gaussian_sample(key, mean, log_std)
