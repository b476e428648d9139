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


@pytest.fixture(scope="module")
def world_env():
    return PursuitEvasion(EnvConfig(obs_frame="world"))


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


def _both_iterations(env):
    """(joint carry, joint metrics, single carry, single metrics) after one iteration each from
    the same weights, arenas and keys, the single learner against a sampling evader."""
    trains = fresh(env, 0)
    jt = JointTrainer(env, NET, PPO, 10)
    jc = jt.init(jax.random.PRNGKey(3), trains)
    opponent = LearnedPolicy("evader", NET, PPO, deterministic=False)
    tr = Trainer(env, "pursuer", opponent, NET, PPO, 10)
    memory = opponent.init(None, env, PPO.num_envs)
    tc = Carry(trains["pursuer"], jc.env_state, jc.obs, memory, jc.key)
    jc2, jm = jt.iteration(jc, CUR)
    tc2, tm = tr.iteration(tc, CUR, policy_params(trains["evader"]))
    return jc2, jm, tc2, tm


def test_pursuer_half_is_the_single_learner_iteration(world_env):
    """Against a sampling evader with the same weights and keys, the pursuer's update and the
    arenas are bit-identical to `Trainer`'s: the joint rollout adds no coupling of its own."""
    jc2, jm, tc2, tm = _both_iterations(world_env)
    assert leaves_equal(jc2.trains["pursuer"], tc2.train)
    assert leaves_equal(jc2.env_state, tc2.env_state)
    assert float(jm["pursuer"]["policy_loss"]) == float(tm["policy_loss"])


def test_in_the_heading_frame_the_halves_agree_to_rounding(env):
    """The default heading frame: the arenas are still bit-identical, and the update agrees
    to float rounding. Unoptimized (the suite's XLA flags), the two programs round the wall
    rays' arithmetic differently (measured: 2e-5 relative in the parameters)."""
    jc2, _, tc2, _ = _both_iterations(env)
    assert leaves_equal(jc2.env_state, tc2.env_state)
    for a, b in zip(
        jax.tree.leaves(jc2.trains["pursuer"]), jax.tree.leaves(tc2.train), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-6)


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
