"""The pursuit-evasion environment: arena, visibility, observation, reward, termination."""

from agilepe.env.config import EnvConfig, RewardConfig
from agilepe.env.pursuit_evasion import (
    EnvParams,
    EnvState,
    PursuitEvasion,
    batch_reset,
    batch_step,
)
from agilepe.env.reward import TERMS, RewardWeights
from agilepe.env.roles import ROLES, Role, other

__all__ = [
    "ROLES",
    "TERMS",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "PursuitEvasion",
    "RewardConfig",
    "RewardWeights",
    "Role",
    "batch_reset",
    "batch_step",
    "other",
]
