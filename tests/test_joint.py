"""Naive SP's joint trainer: one shared rollout, both learners update from their own agents."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.learned import LearnedPolicy, policy_params
from agilepe.policies.networks import NetworkConfig
from agilepe.rl import ppo
from agilepe.rl.config import PPOConfig
from agilepe.rl.joint import JointTrainer
from agilepe.rl.learner import IterationValues
from agilepe.rl.train import Carry, Trainer

NET = NetworkConfig(actor_hidden=(16,), critic_hidden=(16,))
PPO = PPOConfig(num_envs=8, num_steps=8, minibatches=2, epochs=2)
CUR = IterationValues(*(np.float32(x) for x in (1.2, 0.5, 1.0, 0.05, 1.0)))


@pytest.fixture(scope="module")
def env():
    return PursuitEvasion(EnvConfig())


def fresh(env, seed):
    return {
        role: ppo.init_train_state(
            jax.random.PRNGKey(seed + i), env.obs_dim, env.global_state_dim, 4, NET, PPO, 10
        )
        for i, role in enumerate(("pursuer", "evader"))
    }


def leaves_equal(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def test_pursuer_half_is_the_single_learner_iteration(env):
    """Against a sampling evader with the same weights and keys, the pursuer's update and the
    arenas are bit-identical to `Trainer`'s: the joint rollout adds no coupling of its own."""
    trains = fresh(env, 0)
    jt = JointTrainer(env, NET, PPO, 10)
    jc = jt.init(jax.random.PRNGKey(3), trains)
    opponent = LearnedPolicy("evader", NET, PPO, deterministic=False)
    tr = Trainer(env, "pursuer", opponent, NET, PPO, 10)
    memory = opponent.init(None, env, PPO.num_envs)
    tc = Carry(trains["pursuer"], jc.env_state, jc.obs, memory, jc.key)
    jc2, jm = jt.iteration(jc, CUR)
    tc2, tm = tr.iteration(tc, CUR, policy_params(trains["evader"]))
    assert leaves_equal(jc2.trains["pursuer"], tc2.train)
    assert leaves_equal(jc2.env_state, tc2.env_state)
    assert float(jm["pursuer"]["policy_loss"]) == float(tm["policy_loss"])


def test_both_learners_update_from_their_own_agents(env):
    trains = fresh(env, 1)
    jt = JointTrainer(env, NET, PPO, 10)
    jc = jt.init(jax.random.PRNGKey(4), trains)
    jc2, m = jt.iteration(jc, CUR)
    for role in ("pursuer", "evader"):
        assert not leaves_equal(jc2.trains[role].actor_params, trains[role].actor_params), role
        assert np.isfinite(float(m[role]["policy_loss"])) and np.isfinite(
            float(m[role]["value_loss"])
        )
    # Zero-sum core: the pursuer's fov_dist reward is the negative of the evader's (1 v 1).
    assert np.isclose(
        float(m["pursuer"]["reward/fov_dist"]), -float(m["evader"]["reward/fov_dist"]), atol=1e-6
    )
    # Each role's batch holds its own observations: the evader's stats moved on evader data.
    assert not leaves_equal(jc2.trains["evader"].obs_stats, jc2.trains["pursuer"].obs_stats)


def test_fresh_init_and_no_recompile_on_curriculum_change(env):
    jt = JointTrainer(env, NET, PPO, 10)
    jc = jt.init(jax.random.PRNGKey(5))
    jc, _ = jt.iteration(jc, CUR)
    before = jt.iteration._cache_size()
    other = CUR.replace(obs_half_angle=np.float32(0.6), randomization=np.float32(1.0))
    jc, _ = jt.iteration(jc, other)
    assert jt.iteration._cache_size() == before
