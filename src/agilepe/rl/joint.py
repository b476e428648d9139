"""Two learners in one rollout: naive self-play, where the pursuer and the evader both update.

    jt = JointTrainer(env, net, ppo, total_iterations)
    carry = jt.init(key)                       # or with warm-started train states
    carry, metrics = jt.iteration(carry, curriculum_values)   # metrics["pursuer"], ["evader"]

Every arena runs the current pursuer against the current evader, both sampling. Each role's
agents form that role's batch (its observations, actions, log-probabilities, values and
rewards), and each role gets its own GAE and PPO update from the same frames: one simulation
step feeds both learners. The pieces are those of `rl.train.Trainer`, so a joint iteration is
the single-learner iteration run for two roles at once.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, reset_finished
from agilepe.rl import ppo
from agilepe.rl.config import NetworkConfig, PPOConfig
from agilepe.rl.policy import action_offset
from agilepe.rl.train import (
    Curriculum,
    apply_curriculum,
    finish_sample,
    learn,
    policy_step,
    step_stats,
)

ROLES = ("pursuer", "evader")


@struct.dataclass
class JointCarry:
    """Both learners' train states and the shared arenas."""

    trains: dict
    """{"pursuer": TrainState, "evader": TrainState}."""
    env_state: EnvState
    obs: Array
    key: Array


@dataclass(frozen=True)
class JointTrainer:
    """The pursuer and the evader learning from one shared rollout (static shapes and configs)."""

    env: PursuitEvasion
    net: NetworkConfig
    ppo: PPOConfig
    total_iterations: int

    def init(self, key: Array, trains: dict | None = None) -> JointCarry:
        """Fresh arenas; fresh networks unless `trains` ({role: TrainState}) warm-starts them."""
        k_p, k_e, k_env, key = jax.random.split(key, 4)
        if trains is None:
            total = self.total_iterations * self.ppo.epochs * self.ppo.minibatches
            env = self.env
            trains = {
                role: ppo.init_train_state(
                    k, env.obs_dim, env.global_state_dim, 4, self.net, self.ppo, total
                )
                for role, k in zip(ROLES, (k_p, k_e), strict=True)
            }
        obs, state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.ppo.num_envs))
        return JointCarry(dict(trains), state, obs, key)

    @functools.partial(jax.jit, static_argnums=0)
    def iteration(self, carry: JointCarry, cur: Curriculum) -> tuple[JointCarry, dict]:
        """num_steps × num_envs shared steps, then one PPO update per role."""
        env, net, cfg = self.env, self.net, self.ppo
        trains = carry.trains
        state = apply_curriculum(carry.env_state, cur, cfg.num_envs)
        offset = action_offset(env)

        def step(c, key):
            obs_t, state = c
            # The keys of Trainer's step (learner, opponent, reset, memory): the pursuer's half of
            # a joint iteration is exactly a single-learner iteration against a sampling evader.
            k_p, k_e, k_r, _ = jax.random.split(key, 4)
            gs = jax.vmap(env.global_state)(state)
            acts, samples = {}, {}
            for role, k in zip(ROLES, (k_p, k_e), strict=True):
                acts[role], samples[role] = policy_step(
                    env, role, trains[role], net, cfg, k, obs_t, gs
                )
            actions = jnp.concatenate([acts["pursuer"] + offset, acts["evader"] + offset], 1)
            stepped, reward, done, info = jax.vmap(env.advance)(state, actions)
            gs_next = jax.vmap(env.global_state)(stepped)
            stats = {}
            for role in ROLES:
                samples[role] = finish_sample(
                    env, role, trains[role], net, cfg, samples[role], gs_next, reward, done, info
                )
                stats[role] = step_stats(env, role, done, info)
            state = reset_finished(env, k_r, stepped, done)
            obs = jax.vmap(env.observe)(state)
            return (obs, state), (samples, stats)

        key, k_roll, k_upd = jax.random.split(carry.key, 3)
        keys = jax.random.split(k_roll, cfg.num_steps)
        (obs, state), (traj, stats) = jax.lax.scan(step, (carry.obs, state), keys)
        new, metrics = {}, {}
        for role, k in zip(ROLES, (k_upd, jax.random.fold_in(k_upd, 1)), strict=True):
            new[role], metrics[role] = learn(trains[role], traj[role], stats[role], k, net, cfg)
        return JointCarry(new, state, obs, key), metrics
