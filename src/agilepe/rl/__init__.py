"""RL core: actor-critic networks, running normalization, GAE and the PPO / MAPPO update.

Pure functions on pytrees, jit / vmap friendly and free of anything environment-specific.
"""

from agilepe.rl.config import NetworkConfig, PPOConfig
from agilepe.rl.gae import gae
from agilepe.rl.networks import (
    MLP,
    Actor,
    Critic,
    actor_dist,
    critic_value,
    gaussian_entropy,
    gaussian_log_prob,
    gaussian_sample,
    init_actor,
    init_critic,
)
from agilepe.rl.normalize import RunningStats
from agilepe.rl.ppo import (
    Batch,
    TrainState,
    act,
    entropy_bonus,
    explained_variance,
    init_train_state,
    make_optimizer,
    make_schedule,
    masked_mean,
    policy_loss,
    predict_values,
    standardize,
    update,
    update_obs_stats,
    value_loss,
)

__all__ = [
    "MLP",
    "Actor",
    "Batch",
    "Critic",
    "NetworkConfig",
    "PPOConfig",
    "RunningStats",
    "TrainState",
    "act",
    "actor_dist",
    "critic_value",
    "entropy_bonus",
    "explained_variance",
    "gae",
    "gaussian_entropy",
    "gaussian_log_prob",
    "gaussian_sample",
    "init_actor",
    "init_critic",
    "init_train_state",
    "make_optimizer",
    "make_schedule",
    "masked_mean",
    "policy_loss",
    "predict_values",
    "standardize",
    "update",
    "update_obs_stats",
    "value_loss",
]
