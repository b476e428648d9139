"""Several policies of one role as one: each arena plays one member, drawn at episode start.

    policy = resolve("scripted:flee+scripted:waypoints+scripted:spin:omniscient")
    # == PopulationPolicy((flee, waypoints, spin:omniscient))

A learner trained against a population meets every pattern in it, arena by arena, instead of
one script: the warm-up against the whole scripted population of the other role is a lever
against policies that beat one script and fail against the next. Every member acts every
step (a vmapped switch would compute every branch anyway) and each arena keeps the action of
its own member; members' memories advance in every arena, so each stays consistent.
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
    """Members of one role; arena b plays member `which[b]`, redrawn uniformly per episode,
    or fixed by `params = {"index": (B,)}` (one match against every member at once)."""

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
        """Every arena draws its member on its first step."""
        keys = jax.random.split(key, len(self.members))
        return {
            "which": jnp.zeros((num_envs,), jnp.int32),
            "fresh": jnp.ones((num_envs,), bool),
            "members": tuple(m.init(k, env, num_envs) for m, k in zip(self.members, keys)),
        }

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: dict) -> dict:
        """Finished arenas redraw on their next step; every member resets its memory there."""
        keys = jax.random.split(key, len(self.members))
        mems = tuple(
            m.reset_done(k, env, done, mm)
            for m, k, mm in zip(self.members, keys, memory["members"], strict=True)
        )
        return {**memory, "fresh": memory["fresh"] | done, "members": mems}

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
        k_draw, *keys = jax.random.split(key, len(self.members) + 1)
        b = obs.shape[0]
        drawn = jax.random.randint(k_draw, (b,), 0, len(self.members), jnp.int32)
        which = jnp.where(memory["fresh"], drawn, memory["which"])
        if params is not None:  # {"index": (B,)}: fixed members (evaluation against each)
            which = jnp.broadcast_to(jnp.asarray(params["index"], jnp.int32), (b,))
        actions, mems = [], []
        for m, k, mm in zip(self.members, keys, memory["members"], strict=True):
            a, mm = m.act(None, env, k, obs, state, mm, speed_scale)
            actions.append(a)
            mems.append(mm)
        stacked = jnp.stack(actions)  # (K, B, team, 4)
        action = stacked[which, jnp.arange(b)]
        return action, {"which": which, "fresh": jnp.zeros((b,), bool), "members": tuple(mems)}
