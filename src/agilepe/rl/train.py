"""MAPPO against a fixed opponent: the jitted iteration (rollout scan + GAE + update).

    trainer = Trainer(env, "pursuer", opponent, net, ppo, total_iterations)   # compiles once
    carry = trainer.init(key)
    carry, metrics = trainer.iteration(carry, values, opp_params)   # values: IterationValues

The learner drives every agent of its role with one shared policy; the opponent (any
:class:`~agilepe.policies.base.Policy`: scripted, a frozen learned policy, a pool) drives the
others, its weights passed as data. Only the learner's agents enter the batch: the opponent's
actions reach the learner through the environment alone. The iteration's runtime values
(observation FOV, randomization strength, opponent speed, reward weights) are array
arguments, so changing them never recompiles.

With a `mesh` (`rl.devices.arena_mesh`) the arenas are split over its devices: `init` places
the carry in `layout`, and the jitted iteration keeps it there (GSPMD does the rest; see
`rl.devices`). Without one it runs on the default device, as a 1-device mesh does.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array
from jax.sharding import Mesh

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, batch_reset, reset_finished
from agilepe.env.roles import Role
from agilepe.policies.base import Memory, Policy
from agilepe.policies.learned import action_offset
from agilepe.policies.networks import NetworkConfig
from agilepe.rl import devices as D
from agilepe.rl import ppo
from agilepe.rl.config import PPOConfig
from agilepe.rl.learner import IterationValues, RoleLearner, apply_values


@struct.dataclass
class Carry:
    """Everything that continues from one iteration to the next."""

    train: ppo.TrainState
    env_state: EnvState
    obs: Array
    opp_memory: Memory
    key: Array


@dataclass(frozen=True)
class Trainer:
    """One learner role against one opponent policy, with static shapes and configs."""

    env: PursuitEvasion
    role: Role
    opponent: Policy
    net: NetworkConfig
    ppo: PPOConfig
    total_iterations: int
    mesh: Mesh | None = None
    """Devices the arenas are split over (`rl.devices.arena_mesh`); None: the default device."""

    def __post_init__(self) -> None:
        if self.mesh is not None:
            D.check_arenas(self.ppo.num_envs, self.mesh)

    @property
    def learner(self) -> RoleLearner:
        """The learning role's rollout and update pieces."""
        return RoleLearner(self.env, self.role, self.net, self.ppo, self.mesh)

    def layout(self, carry: Carry) -> Carry | None:
        """The carry's shardings: arenas split over the mesh, learning state replicated."""
        if self.mesh is None:
            return None
        m = self.mesh
        return Carry(
            train=D.replicated_layout(m, carry.train),
            env_state=D.rollout_layout(m, carry.env_state),
            obs=D.arenas(m, carry.obs.size),
            opp_memory=D.rollout_layout(m, carry.opp_memory),
            key=D.replicated(m),
        )

    def place(self, carry: Carry) -> Carry:
        """`carry` (fresh, or restored from a checkpoint) moved onto the mesh in `layout`."""
        return carry if self.mesh is None else D.place(carry, self.layout(carry))

    def init(self, key: Array) -> Carry:
        """Fresh networks, optimizer, arenas and opponent memory (placed on the mesh)."""
        k_net, k_env, k_opp, key = jax.random.split(key, 4)
        ts = self.learner.init(k_net, self.total_iterations)
        obs, state = batch_reset(self.env, k_env, self.ppo.num_envs)
        memory = self.opponent.init(k_opp, self.env, self.ppo.num_envs)
        return self.place(Carry(ts, state, obs, memory, key))

    @functools.partial(jax.jit, static_argnums=0)
    def iteration(
        self, carry: Carry, values: IterationValues, opp_params=None, magnet: dict | None = None
    ) -> tuple[Carry, dict]:
        """Collect num_steps × num_envs steps, then one PPO update (with `ppo.update`'s
        `magnet`, if given)."""
        env, lr = self.env, self.learner
        carry = D.constrain(carry, self.layout(carry))
        ts = carry.train
        state = apply_values(carry.env_state, values, self.ppo.num_envs)

        def step(c, key):
            obs_t, state, memory = c
            k_a, k_o, k_r, k_m = jax.random.split(key, 4)
            gs = jax.vmap(env.global_state)(state)
            action, sample = lr.act(ts, k_a, obs_t, gs)
            a_opp, memory = self.opponent.act(
                opp_params, env, k_o, obs_t, state, memory, values.opponent_speed
            )
            mine = action + action_offset(env)
            if self.role == "pursuer":
                actions = jnp.concatenate([mine, a_opp], axis=1)
            else:
                actions = jnp.concatenate([a_opp, mine], axis=1)
            stepped, reward, done, info = jax.vmap(env.advance)(state, actions)
            gs_next = jax.vmap(env.global_state)(stepped)
            sample = lr.finish(ts, sample, gs_next, reward, done, info)
            state = reset_finished(env, k_r, stepped, done)
            member = self.opponent.member_index(memory)  # before the redraw: what it played
            memory = self.opponent.reset_done(k_m, env, done, memory)
            obs = jax.vmap(env.observe)(state)
            stats = lr.stats(done, info)
            if member is not None:
                stats["opponent"] = member
            return (obs, state, memory), (sample, stats)

        key, k_roll, k_upd = jax.random.split(carry.key, 3)
        keys = jax.random.split(k_roll, self.ppo.num_steps)
        (obs, state, memory), (traj, stats) = jax.lax.scan(
            step, (carry.obs, state, carry.opp_memory), keys
        )
        ts, metrics = lr.learn(ts, traj, stats, k_upd, magnet)
        if "opponent" in stats:  # per-episode results (T, B) for the league's win rates
            metrics["episodes_detail"] = {
                "done": stats["done"],
                "in_fov_rate": stats["in_fov_rate"],
                "opponent": stats["opponent"],
            }
        out = Carry(ts, state, obs, memory, key)
        return D.constrain(out, self.layout(out)), metrics
