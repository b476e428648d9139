"""Several policies of one role as one: each arena plays one member.

    policy = resolve("scripted:flee+scripted:waypoints+scripted:spin:omniscient")
    # == PopulationPolicy((flee, waypoints, spin:omniscient))

A learner trained against a population meets every pattern in it, arena by arena, instead of
one script: the warm-up against the whole scripted population of the other role is a lever
against policies that beat one script and fail against the next.

Arena b plays member b mod K, so every member flies only its own arenas: a population of K
costs about one member over the batch. (A per-arena draw would need every member on every
arena, a vmapped switch computing every branch: K times the work, which was 30 % of a warm-up
iteration against the ten scripted evaders.) The batch holds the members in equal shares,
as a uniform draw does on average. `params = {"index": (B,)}` fixes any member per arena
instead (one match against every member at once); then every member acts on every arena.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.env.roles import Role
from agilepe.policies.base import Policy


@dataclass(frozen=True)
class PopulationPolicy(Policy):
    """Members of one role; arena b plays member b mod K, or the one `params = {"index":
    (B,)}` names (one match against every member at once)."""

    members: tuple[Policy, ...]
    """At least two policies of the same role (their own params are unused: scripted ones)."""
    name: str = ""
    """The population's name, if it has one (`scripted:evaders`); else its label joins the
    members' labels."""

    def __post_init__(self) -> None:
        roles = {m.role for m in self.members}
        if len(self.members) < 2 or len(roles) != 1:
            raise ValueError(
                f"a population needs two or more policies of one role, got "
                f"{[m.label for m in self.members]}"
            )

    @property
    def role(self) -> Role:
        """The members' role."""
        return self.members[0].role

    @property
    def label(self) -> str:
        """Its name, or the members' labels joined by '+' (what `resolve` reads back)."""
        return self.name or "+".join(m.label for m in self.members)

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> dict:
        """Arena b's member is b mod K; every member keeps a memory for every arena."""
        keys = jax.random.split(key, len(self.members))
        return {
            "which": jnp.arange(num_envs, dtype=jnp.int32) % len(self.members),
            "members": tuple(m.init(k, env, num_envs) for m, k in zip(self.members, keys)),
        }

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: dict) -> dict:
        """Every member resets its memory in the arenas whose episode just ended."""
        keys = jax.random.split(key, len(self.members))
        mems = tuple(
            m.reset_done(k, env, done, mm)
            for m, k, mm in zip(self.members, keys, memory["members"], strict=True)
        )
        return {**memory, "members": mems}

    def act(
        self,
        params,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: dict,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, dict]:
        """Each arena's action from its own member."""
        keys = jax.random.split(key, len(self.members))
        b, k = obs.shape[0], len(self.members)
        if params is not None:  # {"index": (B,)}: any member per arena, so all act everywhere
            which = jnp.broadcast_to(jnp.asarray(params["index"], jnp.int32), (b,))
            actions, mems = [], []
            for m, kk, mm in zip(self.members, keys, memory["members"], strict=True):
                a, mm = m.act(None, env, kk, obs, state, mm, speed_scale)
                actions.append(a)
                mems.append(mm)
            action = jnp.stack(actions)[which, jnp.arange(b)]  # (K, B, team, 4) → (B, …)
            return action, {"which": which, "members": tuple(mems)}
        action, mems = None, []
        for i, (m, kk, mm) in enumerate(zip(self.members, keys, memory["members"], strict=True)):
            rows = slice(i, b, k)  # static: member i flies arenas i, i + K, …
            take = lambda x, rows=rows: x[rows]
            a, mine = m.act(
                None, env, kk, obs[rows], jax.tree.map(take, state), jax.tree.map(take, mm),
                speed_scale,
            )  # fmt: skip
            mems.append(jax.tree.map(lambda full, x, rows=rows: full.at[rows].set(x), mm, mine))
            action = jnp.zeros((b, *a.shape[1:]), a.dtype) if action is None else action
            action = action.at[rows].set(a)
        which = jnp.arange(b, dtype=jnp.int32) % k
        return action, {"which": which, "members": tuple(mems)}
