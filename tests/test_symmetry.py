"""The arena's symmetries: transformed observations are the observations of the transformed
world, and transformed actions fly the mirrored / turned trajectory."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.env import PursuitEvasion
from agilepe.env import symmetry as S
from agilepe.env.config import EnvConfig
from agilepe.policies.networks import NetworkConfig
from agilepe.rl.config import PPOConfig
from agilepe.rl.learner import RoleLearner


def _world(state, g: int):
    """The arena state as it is in the world transformed by g, built field by field (the
    history and attitude windows reshaped into their entries, not by the module's columns)."""
    d = state.drones
    vec = lambda v: S.transform_state_vectors(v, jnp.int32(g))
    hist = state.history.reshape(*state.history.shape[:2], -1, 7)
    att = state.opp_attitude.reshape(*state.opp_attitude.shape[:2], -1, 6)
    seen = hist[..., 6:7] > 0.0  # 0.5: a remembered sighting
    hist = jnp.concatenate(
        [
            jnp.where(seen, vec(hist[..., 0:3]), hist[..., 0:3]),
            jnp.where(seen, vec(hist[..., 3:6]), hist[..., 3:6]),
            hist[..., 6:],
        ],
        -1,
    )
    att = jnp.concatenate(
        [
            jnp.where(seen, vec(att[..., 0:3]), att[..., 0:3]),
            jnp.where(seen, vec(att[..., 3:6]), att[..., 3:6]),
        ],
        -1,
    )
    obst = state.obstacles
    if obst.shape[0]:
        xy = vec(jnp.concatenate([obst[:, :2], jnp.zeros_like(obst[:, :1])], -1))[:, :2]
        obst = obst.at[:, :2].set(xy)
    cmd = state.commands
    flat = S.transform_action(cmd.reshape(-1, 4), jnp.full(cmd.size // 4, g))
    return state.replace(
        drones=d.replace(pos=vec(d.pos), vel=vec(d.vel), quat=S.transform_quaternion(d.quat, g)),
        obstacles=obst,
        commands=flat.reshape(cmd.shape),
        history=hist.reshape(state.history.shape),
        opp_attitude=att.reshape(state.opp_attitude.shape),
    )


@pytest.mark.parametrize(
    "teams, obstacles, attitude, frame, history, heading",
    [
        ((1, 1), 2, "quaternion", "world", "steps", True),
        ((2, 1), 0, "quaternion", "world", "steps", True),
        ((1, 1), 2, "axes", "world", "steps", True),
        ((1, 1), 2, "quaternion", "heading", "steps", True),
        ((2, 1), 0, "axes", "heading", "steps", True),
        ((2, 1), 0, "quaternion", "heading", "sightings", True),
        ((1, 1), 2, "quaternion", "heading", "steps", False),
    ],
    ids=[
        "1v1-obstacles",
        "2v1",
        "1v1-own-axes",
        "1v1-heading-frame",
        "2v1-heading-axes",
        "2v1-heading-sightings",
        "1v1-heading-frame-no-heading",
    ],
)
def test_every_element_maps_observations_of_a_flown_episode(
    teams, obstacles, attitude, frame, history, heading
):
    cfg = EnvConfig(
        num_pursuers=teams[0],
        num_evaders=teams[1],
        num_obstacles=obstacles,
        own_attitude=attitude,
        obs_frame=frame,
        history_mode=history,
        observe_heading=heading,
    )
    env = PursuitEvasion(cfg)
    params = env.default_params().replace(randomization=jnp.float32(0.0))
    _, state = env.reset(jax.random.PRNGKey(4), params)
    rng = np.random.default_rng(0)
    actions = jnp.asarray(rng.uniform(-0.3, 0.3, (25, env.num_agents, 4)), jnp.float32)
    advance, observe = jax.jit(env.advance), jax.jit(env.observe)
    # Fly the episode once, then each transformed world with the transformed actions.
    original = [observe(state)]
    s = state
    for a in actions:
        s = advance(s, a)[0]
        original.append(observe(s))
    seen = [np.asarray(o[:, env.obs_layout["opp0_history"]][:, 6]) for o in original]
    assert np.concatenate(seen).max() > 0.5 and np.concatenate(seen).min() < 0.5
    transform = jax.jit(lambda o, g: S.transform_observation(o, g, cfg))
    for g in S.elements(cfg):
        s = _world(state, int(g))
        gs = jnp.full(env.num_agents, g)
        for t, a in enumerate(actions):
            want = transform(original[t], gs)
            np.testing.assert_allclose(observe(s), want, atol=2e-4, err_msg=f"g={g}, step {t}")
            if not heading and g % 2 == 0:  # a turned world looks exactly the same
                np.testing.assert_allclose(observe(s), original[t], atol=2e-4)
            s = advance(s, S.transform_action(a, gs))[0]


def test_a_reflection_is_an_involution_and_turns_compose():
    cfg = EnvConfig()
    env = PursuitEvasion(cfg)
    obs = jax.random.normal(jax.random.PRNGKey(0), (16, env.obs_dim))
    obs = obs.at[:, env.obs_layout["opp0_history"]].set(1.0)  # every entry visible
    one = lambda x, g: S.transform_observation(x, jnp.full(16, g), cfg)
    q = env.obs_layout["own_quat"]

    def same(a, b):  # q and −q are one attitude: four quarter turns give −q
        sign = lambda x: jnp.where(x[:, q.start : q.start + 1] < 0, -1.0, 1.0)
        a, b = a.at[:, q].multiply(sign(a)), b.at[:, q].multiply(sign(b))
        np.testing.assert_allclose(a, b, atol=1e-6)

    np.testing.assert_array_equal(one(one(obs, 1), 1), obs)
    same(one(one(obs, 2), 2), one(obs, 4))
    same(one(one(one(one(obs, 2), 2), 2), 2), obs)
    assert not np.allclose(one(obs, 3), obs)


def test_a_rectangle_keeps_only_its_four_symmetries():
    assert list(S.elements(EnvConfig(arena=(8.0, 6.0, 3.0)))) == [0, 1, 4, 5]
    assert len(S.elements(EnvConfig())) == 8


@pytest.mark.parametrize("group, turns", [("all", True), ("mirror", False)])
def test_the_learner_draws_from_the_configured_group(group, turns):
    env = PursuitEvasion(EnvConfig())
    ppo = PPOConfig(symmetry_coef=1.0, symmetry_group=group)
    learner = RoleLearner(env, "pursuer", NetworkConfig(), ppo)
    obs = jax.random.normal(jax.random.PRNGKey(0), (512, env.obs_dim))
    out, _ = learner._symmetry(obs, jnp.zeros((512, 4)), jax.random.PRNGKey(1))
    x = env.obs_layout["own_heading"].start
    moved_x = ~np.isclose(np.asarray(out[:, x]), np.asarray(obs[:, x]))
    assert moved_x.any() == turns  # only a turn moves cos ψ (the mirror flips sin ψ)
