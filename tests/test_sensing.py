"""Sensing latency: observations read the true state of a moment ago, at each drone's age."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.config import override
from agilepe.env import EnvConfig, PursuitEvasion, sensing

DT = 0.016


def _env(*sets: str) -> PursuitEvasion:
    return PursuitEvasion(override(EnvConfig(), ["obs_frame=world", *sets]))


def _fly(env: PursuitEvasion, steps: int):
    """States after each of `steps` random-action steps (the reset's first)."""
    _, state = env.reset(jax.random.PRNGKey(3))
    states = [state]
    key = jax.random.PRNGKey(4)
    advance = jax.jit(env.advance)
    for _ in range(steps):
        key, k = jax.random.split(key)
        state = advance(state, 0.6 * env.random_actions(k))[0]
        states.append(state)
    return states


def test_observation_reads_the_state_of_the_given_age():
    env = _env(
        "pose_latency=0.016", "velocity_latency=0.024", "latency_jitter=0", "fov_half_angle=180"
    )
    states = _fly(env, 6)
    now, one, two = states[-1].drones, states[-2].drones, states[-3].drones
    obs = np.asarray(env.observe(states[-1]))
    lay = env.obs_layout
    # One step old: exactly the previous step's pose. 1.5 steps: halfway between two velocities.
    np.testing.assert_allclose(obs[:, lay["own_pos"]], one.pos, atol=1e-6)
    np.testing.assert_allclose(obs[:, lay["own_vel"]], 0.5 * (one.vel + two.vel), atol=1e-6)
    q = obs[:, lay["own_quat"]]
    np.testing.assert_allclose(np.abs(np.sum(q * np.asarray(one.quat), -1)), 1.0, atol=1e-6)
    # The drones moved: the present would differ from what was observed.
    assert np.abs(np.asarray(now.pos) - np.asarray(one.pos)).max() > 1e-3
    assert np.abs(np.asarray(now.vel) - np.asarray(one.vel)).max() > 1e-3
    # The opponent's entry is seen from the same moment: relative to the old pose, of the old one.
    entry = obs[0, lay["opp0_history"]][:7]
    assert entry[6] == 1.0  # a 180° cone sees every opponent
    np.testing.assert_allclose(entry[:3], one.pos[1] - one.pos[0], atol=1e-6)


def test_off_leaves_the_present_and_keeps_no_window():
    env = _env()
    states = _fly(env, 2)
    assert states[-1].sensed_window.shape == (env.num_agents, 0)
    d = states[-1].drones
    lay = env.obs_layout
    obs = np.asarray(env.observe(states[-1]))
    np.testing.assert_array_equal(obs[:, lay["own_pos"]], d.pos)
    np.testing.assert_array_equal(obs[:, lay["own_vel"]], d.vel)


def test_a_fresh_episode_observes_its_initial_state():
    env = _env("pose_latency=0.03", "velocity_latency=0.03")
    obs, state = env.reset(jax.random.PRNGKey(0))
    lay = env.obs_layout
    np.testing.assert_allclose(obs[:, lay["own_pos"]], state.drones.pos, atol=1e-6)


@pytest.mark.parametrize("strength", [0.0, 1.0])
def test_ages_spread_with_the_randomization_strength(strength):
    cfg = override(EnvConfig(), ["pose_latency=0.008", "velocity_latency=0.025"])
    env = PursuitEvasion(cfg)
    params = env.default_params().replace(randomization=jnp.float32(strength))
    keys = jax.random.split(jax.random.PRNGKey(1), 256)
    ages = np.asarray(jax.vmap(lambda k: env.reset(k, params)[1].sensing_age)(keys))
    ages = ages.reshape(-1, 2)
    nominal = np.array([0.008, 0.025])
    if strength == 0.0:
        np.testing.assert_allclose(ages, np.broadcast_to(nominal, ages.shape), rtol=1e-6)
    else:
        j = cfg.latency_jitter
        assert np.all(ages >= nominal * (1 - j) - 1e-7) and np.all(ages <= nominal * (1 + j) + 1e-7)
        assert ages[:, 0].std() > 0.15 * nominal[0]  # uniform over ±50 %: std ≈ 0.29 × nominal
        assert np.corrcoef(ages[:, 0], ages[:, 1])[0, 1] > 0.99  # one draw per drone, both ages


def test_ages_are_nominal_without_randomization():
    cfg = override(
        EnvConfig(),
        ["pose_latency=0.008", "velocity_latency=0.025", "sim.randomization.enabled=false"],
    )
    ages = np.asarray(PursuitEvasion(cfg).reset(jax.random.PRNGKey(2))[1].sensing_age)
    np.testing.assert_allclose(ages, np.broadcast_to([0.008, 0.025], ages.shape), rtol=1e-6)


def test_window_covers_the_oldest_age():
    cfg = override(EnvConfig(), ["pose_latency=0.008", "velocity_latency=0.025"])
    # 0.025 × 1.5 = 37.5 ms: two whole steps back and the next one to interpolate towards.
    assert sensing.window_length(cfg) == 4
    assert sensing.window_length(EnvConfig()) == 0


def test_interpolated_attitude_is_a_unit_quaternion_across_a_sign_flip():
    q = np.array([[0.9, 0.1, -0.2, 0.3]], np.float32)
    q /= np.linalg.norm(q)
    r = -q  # the same attitude, opposite sign: a naive lerp would pass through zero
    window = jnp.asarray(np.r_[np.zeros(6), q[0], np.zeros(6), r[0]][None])
    _, _, quat = sensing.sensed(window, jnp.array([[0.5 * DT, 0.0]]), DT)
    np.testing.assert_allclose(np.linalg.norm(quat), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(quat) * q)), 1.0, atol=1e-6)
