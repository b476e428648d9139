"""Policies: the declared interface (`Policy`) and its kinds, below the RL core, league and eval.

base       Policy: role, label, init, act, reset_done, member_index
scripted   ScriptedPolicy and the `scripted:<name>[:omniscient]` registry
learned    LearnedPolicy: MLP Gaussian actor on normalized observations
networks   the actor and critic MLPs and their NetworkConfig
normalize  running observation statistics
pool       PoolOpponent (one stacked pool member per arena), MixedOpponent (pool or script)
"""

from agilepe.policies.base import Memory, Policy
from agilepe.policies.learned import LearnedPolicy, action_offset, params_from_state, policy_params
from agilepe.policies.pool import MixedOpponent, PoolOpponent, gather
from agilepe.policies.population import PopulationPolicy
from agilepe.policies.scripted import REGISTRY, ScriptedPolicy, names, resolve

__all__ = [
    "REGISTRY",
    "LearnedPolicy",
    "Memory",
    "MixedOpponent",
    "Policy",
    "PoolOpponent",
    "PopulationPolicy",
    "ScriptedPolicy",
    "action_offset",
    "gather",
    "names",
    "params_from_state",
    "policy_params",
    "resolve",
]
