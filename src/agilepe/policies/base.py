"""The one policy interface every kind implements: scripted, learned, pool, mixed, and yours.

    memory = policy.init(key, env, num_envs)                      # per-arena memory (pytree)
    actions, memory = policy.act(params, env, key, obs, state, memory, speed_scale)
    memory = policy.reset_done(key, env, done, memory)            # after an episode ends
    index = policy.member_index(memory)                           # pool member per arena, or None

A policy drives every agent of its `role` (`env.team(role)`) in a batch of B arenas:

    obs      (B, A, D)    every agent's observation (A = env.num_agents, D = env.obs_dim)
    state    EnvState     the batch's true state (omniscient policies may read it)
    actions  (B, team, 4) normalized actions in [−1, 1] (the env clips) → CTBR, see sim.commands
    done     (B,) bool    arenas whose episode just ended

`params` is data: the weights of a learned policy, a stacked pool and its draw probabilities,
or None; changing it never recompiles. The policy object itself is static (hashable), so it is
a jit static argument. `speed_scale` is the curriculum's opponent speed; policies that have no
notion of a top speed ignore it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.env.roles import Role

Memory = Any
"""A policy's per-arena memory: any pytree with a leading (B,) axis (or none at all)."""


class Policy(ABC):
    """A policy of one role over a batch of arenas (subclasses are frozen dataclasses)."""

    role: Role
    """The role whose agents it drives."""

    @property
    @abstractmethod
    def label(self) -> str:
        """Its name in tables and logs."""

    @abstractmethod
    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> Memory:
        """Fresh memory for `num_envs` arenas."""

    @abstractmethod
    def act(
        self,
        params: Any,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: Memory,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, Memory]:
        """Actions (B, team, 4) and the next memory, for observations (B, A, D)."""

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: Memory) -> Memory:
        """The memory after the arenas flagged in `done` (B,) ended their episode."""
        return memory

    def member_index(self, memory: Memory) -> Array | None:
        """Which member of a pool each arena plays, (B,) int32 with −1 for none, or None for a
        policy that has no members. Trainers report it per episode (the league's win rates)."""
        return None
