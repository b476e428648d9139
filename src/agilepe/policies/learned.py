"""A learned policy: an MLP Gaussian actor on normalized observations, behind `Policy`.

Its weights travel as the `params` argument (actor parameters and observation statistics), so
a frozen opponent, an evaluated checkpoint and a pool member all run through one compiled
function whatever their values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.config import ConfigError
from agilepe.env.config import EnvConfig
from agilepe.env.observation import obs_dim
from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.env.roles import Role
from agilepe.policies import normalize as N
from agilepe.policies.base import Policy
from agilepe.policies.networks import NetworkConfig, actor_dist, gaussian_sample
from agilepe.sim.commands import hover_action


class ObsNormalization(Protocol):
    """How observations are normalized before the actor (`rl.config.PPOConfig` is one)."""

    normalize_observations: bool
    obs_clip: float


def action_offset(env: PursuitEvasion) -> Array:
    """What a zero network output commands: hover (T = g, no rates).

    Networks output a residual around hover, so an untrained policy hovers on average instead
    of climbing into the ceiling at T = 1.25 g (the middle of the thrust range).
    """
    return hover_action(env.cfg.sim)


def policy_params(ts) -> dict:
    """The part of a TrainState a policy needs to act: actor weights and observation stats."""
    return {"actor": ts.actor_params, "obs_stats": ts.obs_stats}


def policy_dist(
    params: dict, obs: Array, net: NetworkConfig, obs_norm: ObsNormalization
) -> tuple[Array, Array]:
    """(mean, log_std) of a policy's params (`policy_params`) at raw observations."""
    if obs_norm.normalize_observations:
        obs = N.normalize(params["obs_stats"], obs, obs_norm.obs_clip)
    return actor_dist(params["actor"], obs, net)


def params_from_state(
    actor: dict, obs_stats: dict, env_cfg: EnvConfig | None = None, source: str = "checkpoint"
) -> dict:
    """Policy params from a checkpoint's raw state dicts (as `checkpoint.load` returns them),
    checked against the observation length of `env_cfg` when given."""
    stats = N.RunningStats(**{k: jnp.asarray(v) for k, v in obs_stats.items()})
    trained = stats.mean.shape[-1]
    if env_cfg is not None and trained != (built := obs_dim(env_cfg)):
        raise ConfigError(
            f"{source} was trained on observations of {trained} numbers; this "
            f"version builds {built} for its environment (the observation layout "
            "changed, see env/observation.py): train it again with this version"
        )
    return {"actor": jax.tree.map(jnp.asarray, actor), "obs_stats": stats}


@dataclass(frozen=True)
class LearnedPolicy(Policy):
    """An MLP Gaussian policy driving every agent of `role` (parameter sharing in a team)."""

    role: Role
    net: NetworkConfig
    obs_norm: ObsNormalization
    """Whether and how observations are normalized (the training config's PPO section)."""
    deterministic: bool = True
    """Act with the mean (evaluation) or sample (training opponents keep exploring: no)."""
    label: str = "learned"

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> Array:
        """No memory: a feed-forward policy (its history is in the observation)."""
        return jnp.zeros((num_envs,))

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
        mean, log_std = policy_dist(params, obs, self.net, self.obs_norm)
        return mean if self.deterministic else gaussian_sample(key, mean, log_std)
