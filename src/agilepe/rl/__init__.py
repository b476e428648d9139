"""RL core: GAE and the PPO / MAPPO update, the trainers and runs built on them.

Pure functions on pytrees, jit / vmap friendly and free of anything environment-specific. The
networks and the observation normalizer they train belong to the policy (`agilepe.policies`).
"""

from agilepe.rl.config import PPOConfig
from agilepe.rl.gae import gae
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
    restart_schedule,
    standardize,
    truncated_is_loss,
    update,
    update_obs_stats,
    value_loss,
)

__all__ = [
    "Batch",
    "PPOConfig",
    "TrainState",
    "act",
    "entropy_bonus",
    "explained_variance",
    "gae",
    "init_train_state",
    "make_optimizer",
    "make_schedule",
    "masked_mean",
    "policy_loss",
    "predict_values",
    "restart_schedule",
    "standardize",
    "truncated_is_loss",
    "update",
    "update_obs_stats",
    "value_loss",
]
