"""Detection dropouts: their rate and lengths, what they mask, and what they leave alone."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.config import ConfigError
from agilepe.env import PursuitEvasion
from agilepe.env.config import EnvConfig
from agilepe.sim.commands import hover_action

ARENAS, STEPS = 64, 1500


@functools.cache
def flown(rate: float, strength: float) -> dict[str, np.ndarray]:
    """Per step (T, arenas, A, O): the dropout clock, the newest visible flag, the core reward,
    for drones on the hover command with the observation cone at π, never reset."""
    env = PursuitEvasion(EnvConfig(dropout_rate=rate, dropout_duration=(0.2, 1.0)))
    params = env.default_params().replace(
        obs_half_angle=jnp.float32(np.pi), randomization=jnp.float32(strength)
    )
    keys = jax.random.split(jax.random.PRNGKey(3), ARENAS)
    _, state = jax.vmap(lambda k: env.reset(k, params))(keys)
    act = jnp.broadcast_to(hover_action(env.cfg.sim), (ARENAS, env.num_agents, 4))

    def body(state, _):
        state, _, _, info = jax.vmap(env.advance)(state, act)
        return state, (state.dropout, state.history[..., 6], info["reward_terms"]["fov_dist"])

    _, (drop, seen, core) = jax.jit(lambda s: jax.lax.scan(body, s, None, STEPS))(state)
    return {"drop": np.asarray(drop), "seen": np.asarray(seen), "core": np.asarray(core)}


def test_dropouts_mask_the_observation_at_their_rate_and_lengths():
    run, base = flown(0.5, 1.0), flown(0.0, 1.0)
    dropped = run["drop"] > 0.0
    in_view = base["seen"] > 0.5
    assert (in_view & dropped).mean() > 0.05  # drift takes many out of range, not all
    np.testing.assert_array_equal(run["seen"] > 0.5, in_view & ~dropped)
    # Renewal process: idle for Exp(rate), then dropped for U(0.2, 1.0) s.
    expected = 0.5 * 0.6 / (1.0 + 0.5 * 0.6)
    share = dropped[STEPS // 3 :].mean()
    assert abs(share - expected) < 0.03, (share, expected)
    lengths = []
    for series in dropped.reshape(STEPS, -1).T:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], series.astype(int), [0]])))
        lengths += [b - a for a, b in zip(edges[::2], edges[1::2]) if b < STEPS]
    seconds = np.array(lengths) * 0.016
    assert len(lengths) > 200
    assert seconds.min() >= 0.2 - 1e-6 and seconds.max() <= 1.0 + 0.016 + 1e-6
    assert abs(seconds.mean() - 0.6) < 0.05


@pytest.mark.parametrize("rate, strength", [(0.0, 1.0), (0.5, 0.0)])
def test_no_dropout_when_off_or_at_nominal_strength(rate, strength):
    run = flown(rate, strength)
    assert not (run["drop"] > 0).any()
    np.testing.assert_array_equal(run["seen"], flown(0.0, strength)["seen"])


def test_the_reward_keeps_the_true_cone():
    np.testing.assert_array_equal(flown(0.5, 1.0)["core"], flown(0.0, 1.0)["core"])


def test_a_reversed_duration_range_is_refused_by_name():
    with pytest.raises(ConfigError, match="dropout_duration"):
        EnvConfig(dropout_duration=(2.0, 1.0))
