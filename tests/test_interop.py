"""PettingZoo and Gymnasium adapters: API conformance, episode ends, roles, shapes and dtypes."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from pettingzoo.test import parallel_api_test

from agilepe.env import EnvConfig
from agilepe.env.interop import (
    EPISODE_METRICS,
    PursuitEvasionParallelEnv,
    PursuitEvasionVectorEnv,
)
from agilepe.sim import hover_action

CFG = EnvConfig(episode_steps=50)
N = 8


@pytest.fixture(scope="module")
def par():
    return PursuitEvasionParallelEnv(CFG, seed=0)


@pytest.fixture(scope="module")
def vec():
    return PursuitEvasionVectorEnv(N, cfg=CFG)


@pytest.fixture(scope="module")
def vec_evader():
    return PursuitEvasionVectorEnv(N, role="evader", cfg=CFG)


# ----- PettingZoo -----------------------------------------------------------------------


def test_pettingzoo_parallel_api_test(par):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(par, num_cycles=120)
    # The checker reports API slips (missing keys, revived agents) as warnings, not errors.
    slips = [str(w.message) for w in caught if "pettingzoo" in w.filename]
    assert slips == []


def test_agent_names_and_spaces():
    env = PursuitEvasionParallelEnv(EnvConfig(num_pursuers=2, num_evaders=1))
    assert env.possible_agents == ["pursuer_0", "pursuer_1", "evader_0"]
    assert env.agents == []
    assert env.metadata["name"] == "agilepe_pursuit_evasion_v0"
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.observation_space(a).shape == (env.env.obs_dim,)
        assert env.observation_space(a).dtype == np.float32
        space = env.action_space(a)
        assert space.shape == (4,) and space.dtype == np.float32
        assert np.all(space.low == -1.0) and np.all(space.high == 1.0)


def test_random_episode_ends_with_no_agents(par):
    obs, infos = par.reset(seed=1)
    assert set(obs) == set(infos) == set(par.possible_agents)
    for i, a in enumerate(par.possible_agents):
        par.action_space(a).seed(10 + i)
    steps, done = 0, False
    while not done:
        prev = obs
        actions = {a: par.action_space(a).sample() for a in par.agents}
        obs, rew, term, trunc, infos = par.step(actions)
        steps += 1
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(actions)
        for a in actions:
            assert obs[a].shape == (par.env.obs_dim,) and obs[a].dtype == np.float32
            assert par.observation_space(a).contains(obs[a])
            assert isinstance(rew[a], float) and np.isfinite(rew[a])
            assert set(infos[a]["reward_terms"]) >= {"fov_dist", "smooth"}
        done = any(term.values()) or any(trunc.values())
        assert steps <= CFG.episode_steps
    # All agents end together, and then none is left.
    assert all(t or u for t, u in zip(term.values(), trunc.values()))
    assert par.agents == []
    for a in actions:
        assert set(infos[a]["episode"]) == set(EPISODE_METRICS)
        assert infos[a]["episode"]["length"] == steps
        # The arena has already been reset: the final obs must not be the next episode's.
        np.testing.assert_array_equal(obs[a], prev[a])
    if any(trunc.values()):
        assert steps == CFG.episode_steps
    with pytest.raises(RuntimeError, match="reset"):
        par.step(actions)
    par.reset()
    assert par.agents == par.possible_agents


def test_missing_action_names_the_agent(par):
    par.reset(seed=2)
    with pytest.raises(ValueError, match="evader_0"):
        par.step({"pursuer_0": np.zeros(4, np.float32)})
    with pytest.raises(ValueError, match="ghost"):
        par.step({a: np.zeros(4, np.float32) for a in [*par.agents, "ghost"]})


def test_parallel_reset_seed_is_deterministic(par):
    def rollout(seed):
        out = [par.reset(seed=seed)[0]]
        for k in range(5):
            a = np.full(4, 0.1 * k, np.float32)
            out.append(par.step({ag: a for ag in par.agents})[:2])
        return out

    assert data_equivalence(rollout(7), rollout(7))
    assert not data_equivalence(rollout(7)[0], rollout(8)[0])


# ----- Gymnasium vector env -------------------------------------------------------------


def test_vector_spaces_and_reset(vec):
    d = vec.env.obs_dim
    assert vec.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert vec.num_envs == N
    assert vec.single_observation_space.shape == (d,)
    assert vec.observation_space.shape == (N, d)
    assert vec.single_action_space.shape == (4,)
    assert vec.action_space.shape == (N, 4) and vec.action_space.dtype == np.float32
    obs, infos = vec.reset(seed=0)
    assert obs.shape == (N, d) and obs.dtype == np.float32 and infos == {}
    assert vec.observation_space.contains(obs)
    again, _ = vec.reset(seed=0)
    np.testing.assert_array_equal(obs, again)


def test_vector_random_learner_vs_hover(vec):
    env = RecordEpisodeStatistics(vec)
    obs, _ = env.reset(seed=3)
    env.action_space.seed(3)
    length = np.zeros(N, int)
    finished = truncated = 0
    for _ in range(200):
        obs, rew, term, trunc, infos = env.step(env.action_space.sample())
        length += 1
        assert obs.shape == (N, vec.env.obs_dim) and obs.dtype == np.float32
        assert rew.shape == (N,) and rew.dtype == np.float64 and np.all(np.isfinite(rew))
        assert term.shape == trunc.shape == (N,) and term.dtype == trunc.dtype == bool
        assert not np.any(term & trunc)
        done = term | trunc
        if not done.any():
            assert not any(k.startswith("episode_") for k in infos)
            continue
        for name in EPISODE_METRICS:
            np.testing.assert_array_equal(infos[f"_episode_{name}"], done)
        # Same-step autoreset: the episode that ended is as long as our own count says.
        np.testing.assert_array_equal(infos["episode_length"][done], length[done])
        np.testing.assert_array_equal(infos["episode"]["l"][done], length[done])
        assert np.all(length[trunc] == CFG.episode_steps)
        assert np.all(infos["episode_in_fov_rate"][done] <= 1.0)
        finished += done.sum()
        truncated += trunc.sum()
        length[done] = 0
    assert finished > N and truncated > 0


def test_evader_role_gets_the_evader_reward(vec, vec_evader):
    # With everyone hovering, both envs replay the same arenas; only the core reward and the
    # alive bonus are non-zero early on, the core zero-sum, so the two learners' rewards sum
    # to both alive bonuses.
    hover = np.broadcast_to(np.asarray(hover_action(CFG.sim)), (N, 4))
    seen = 0.0
    # Random yaws: try seeds until some pursuer sees its evader, so the check is not vacuous.
    for seed in range(10, 20):
        vec.reset(seed=seed)
        obs_e, _ = vec_evader.reset(seed=seed)
        assert obs_e.shape == (N, vec_evader.env.obs_dim)
        for _ in range(3):
            _, r_p, *_ = vec.step(hover)
            _, r_e, *_ = vec_evader.step(hover)
            alive = CFG.reward.alive
            np.testing.assert_allclose(r_p + r_e, 2 * alive, atol=1e-5)
            assert np.all(r_e <= alive + 1e-6)
            seen += np.abs(r_e - alive).sum()
        if seen > 0.0:
            break
    assert seen > 0.0


def test_evader_role_random_loop(vec_evader):
    vec_evader.reset(seed=4)
    vec_evader.action_space.seed(4)
    finished = 0
    for _ in range(60):
        obs, rew, term, trunc, _ = vec_evader.step(vec_evader.action_space.sample())
        assert obs.shape == (N, vec_evader.env.obs_dim) and np.all(np.isfinite(rew))
        finished += (term | trunc).sum()
    assert finished >= N


def test_vector_validation():
    with pytest.raises(ValueError, match="role must be 'pursuer' or 'evader', got 'chaser'"):
        PursuitEvasionVectorEnv(2, role="chaser", cfg=CFG)
    with pytest.raises(ValueError, match="exactly 1 agent"):
        PursuitEvasionVectorEnv(2, role="pursuer", cfg=EnvConfig(num_pursuers=2))
    # The opponent side may be a team.
    two = PursuitEvasionVectorEnv(2, role="evader", cfg=EnvConfig(num_pursuers=2))
    assert two.observation_space.shape == (2, two.env.obs_dim)
    with pytest.raises(ValueError, match="opponent must return"):
        PursuitEvasionVectorEnv(2, cfg=CFG, opponent=lambda obs, key: jnp.zeros((2, 4)))


def test_vector_step_checks(vec):
    fresh = PursuitEvasionVectorEnv(2, cfg=CFG)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros((2, 4), np.float32))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((N - 1, 4), np.float32))
