"""Named scripted policies: ``scripted:<name>[:omniscient]`` in configs and on the command line.

    policy = resolve("scripted:pn")                 # cone-limited perception (the default)
    policy = resolve("scripted:flee:omniscient")    # reads the true opponent state
    memory = policy.init(key, env, num_envs)
    actions, memory = policy.act(None, env, key, obs, state, memory)   # (B, team, 4)

The behaviours themselves are pure functions in :mod:`agilepe.control.scripted`; this module
names them and wraps each as a :class:`~agilepe.policies.base.Policy` (`params` unused).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
from jax import Array

from agilepe.config import ConfigError
from agilepe.control import scripted as S
from agilepe.control.perception import (
    Memory,
    init_memory,
    remember,
    view_from_observation,
    view_from_state,
)
from agilepe.env.observation import heading as heading_of
from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, select_arenas
from agilepe.env.roles import Role
from agilepe.policies.base import Policy
from agilepe.policies.population import PopulationPolicy

PERCEPTIONS = ("limited", "omniscient")


@dataclass(frozen=True)
class Spec:
    """A behaviour and what it is."""

    role: Role
    fn: Callable
    description: str


REGISTRY: dict[str, Spec] = {
    "pursuit": Spec("pursuer", S.pure_pursuit, "pure pursuit: fly at the target, camera on it"),
    "pn": Spec(
        "pursuer", S.proportional_navigation, "true proportional navigation with closing-speed term"
    ),
    "tracker": Spec(
        "pursuer", S.direct_tracker, "rigid direct tracker: fixed offset, target on boresight"
    ),
    "flee": Spec("evader", S.flee, "flee along the line of sight, wall and obstacle repulsion"),
    "break": Spec(
        "evader", S.break_turn, "break-turn: dodge sideways out of a close pursuer's cone"
    ),
    "weave": Spec("evader", S.weave, "move away while weaving across the line of sight"),
    "waypoints": Spec("evader", S.waypoints, "random waypoints in the arena"),
    "spin": Spec("evader", S.fast_spin, "fast yaw spin while orbiting the arena centre"),
    "hover": Spec("evader", S.hover, "hover at the spawn point: a static target"),
}

TRAINING: dict[str, Spec] = {
    "press": Spec(
        "evader", S.press, "crowd the pursuer 0.9 m off on the centre's side: backs it to a wall"
    ),
}
"""Scripts resolvable by name for training but kept out of `names()`, so every benchmark of
the registered scripts keeps measuring against the same opponents: they shape what a learner
meets, they are not the yardstick."""

SCRIPTS: dict[str, Spec] = REGISTRY | TRAINING
"""Every script a name resolves to: the registered ones, then the training-only ones."""


@dataclass(frozen=True)
class ScriptedPolicy(Policy):
    """One scripted behaviour driving all agents of its role (hashable: a static jit argument)."""

    name: str
    role: Role
    perception: str = "limited"
    cfg: S.ScriptConfig = field(default_factory=S.ScriptConfig)

    @property
    def behaviour(self) -> Callable:
        """The pure behaviour function (view, memory, key, speed) it flies."""
        return SCRIPTS[self.name].fn

    @property
    def label(self) -> str:
        """The name it is resolved from."""
        suffix = ":omniscient" if self.perception == "omniscient" else ""
        return f"scripted:{self.name}{suffix}"

    def init(self, key: Array, env: PursuitEvasion, num_envs: int) -> Memory:
        """Fresh memories (num_envs, team, …)."""
        k = len(env.team(self.role))
        keys = jax.random.split(key, num_envs * k).reshape(num_envs, k, -1)
        return jax.vmap(jax.vmap(lambda kk: init_memory(kk, env)))(keys)

    def reset_done(self, key: Array, env: PursuitEvasion, done: Array, memory: Memory) -> Memory:
        """Fresh memories for the arenas whose episode just ended."""
        return select_arenas(done, self.init(key, env, done.shape[0]), memory)

    def act(
        self,
        params,
        env: PursuitEvasion,
        key: Array,
        obs: Array,
        state: EnvState,
        memory: Memory,
        speed_scale: Array | float = 1.0,
    ) -> tuple[Array, Memory]:
        """Actions (B, team, 4) for observations (B, A, D) of a batch of arenas."""
        fn = self.behaviour
        ctx = S.Ctx(env, self.cfg)
        base = self.cfg.pursuer_speed if self.role == "pursuer" else self.cfg.evader_speed
        speed = jnp.asarray(base * speed_scale, jnp.float32)
        dt = env.cfg.sim.control_dt
        team = list(env.team(self.role))
        b = obs.shape[0]
        keys = jax.random.split(key, b * len(team)).reshape(b, len(team), -1)
        actions, mems = [], []
        # Where the observation leaves the heading out, a limited script reads its own sensed
        # heading (B, A, 2), once per arena for the whole team.
        blind = self.perception == "limited" and not env.cfg.observe_heading
        heads = heading_of(jax.vmap(env.sensed)(state)[2]) if blind else jnp.zeros((b, 0))
        for j, i in enumerate(team):

            def one(o, s, m, k, h, i=i):
                if self.perception == "omniscient":
                    view = view_from_state(env, o[i], s, i)
                else:
                    view = view_from_observation(env, o[i], h[i] if blind else None)
                view, m = remember(view, m, dt)
                a, m = fn(ctx, view, m, k, speed)
                return a, m.replace(timer=m.timer + dt)

            mem_j = jax.tree.map(lambda x, j=j: x[:, j], memory)
            a, m = jax.vmap(one)(obs, state, mem_j, keys[:, j], heads)
            actions.append(a)
            mems.append(m)
        stack = lambda *xs: jnp.stack(xs, axis=1)
        return jnp.stack(actions, axis=1), jax.tree.map(stack, *mems)


POPULATIONS = {
    "scripted:evaders": "+".join(
        [f"scripted:{k}" for k in ("flee", "break", "weave", "waypoints", "spin", "hover")]
        + [f"scripted:{k}:omniscient" for k in ("flee", "break", "weave", "waypoints")]
    ),
    "scripted:pursuers": "+".join(
        [f"scripted:{k}{p}" for p in ("", ":omniscient") for k in ("pursuit", "pn", "tracker")]
    ),
}
"""Named populations: every registered script of a role, in both perceptions where the
behaviour reads the opponent (hover and spin ignore it, so their omniscient twins are left out)."""


def resolve(name: str, cfg: S.ScriptConfig | None = None) -> Policy:
    """`scripted:<name>[:limited|:omniscient]` → the policy, several joined by '+' → their
    population (one member per arena and episode), `scripted:evaders` / `scripted:pursuers` →
    the named population (`POPULATIONS`); a clear error for anything else."""
    if name in POPULATIONS:
        return PopulationPolicy(resolve(POPULATIONS[name], cfg).members, name=name)
    if "+" in name:
        parts = [resolve(part.strip(), cfg) for part in name.split("+")]
        # A named population among the parts joins with its members (scripted:evaders+…).
        members = tuple(
            m for p in parts for m in (p.members if isinstance(p, PopulationPolicy) else (p,))
        )
        if len({m.role for m in members}) != 1:
            raise ConfigError(f"opponent {name!r} mixes pursuers and evaders: use one role")
        return PopulationPolicy(members)
    parts = name.split(":")
    if parts[0] != "scripted" or len(parts) not in (2, 3):
        raise ConfigError(
            f"opponent {name!r} is not a scripted policy name: use scripted:<name>[:omniscient], "
            f"<name> one of {', '.join(REGISTRY)}"
        )
    key = parts[1]
    if key not in SCRIPTS:
        raise ConfigError(
            f"unknown scripted policy {key!r}: choose one of {', '.join(SCRIPTS)},"
            f" or a population: {', '.join(POPULATIONS)}"
        )
    perception = parts[2] if len(parts) == 3 else "limited"
    if perception not in PERCEPTIONS:
        raise ConfigError(
            f"perception {perception!r} of {name!r} is not one of {', '.join(PERCEPTIONS)}"
        )
    return ScriptedPolicy(key, SCRIPTS[key].role, perception, cfg or S.ScriptConfig())


def names(role: str | None = None) -> list[str]:
    """Registered `scripted:<name>` labels, optionally of one role."""
    return [f"scripted:{k}" for k, s in REGISTRY.items() if role in (None, s.role)]
