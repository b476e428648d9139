"""`env.history_mode: sightings`: the history keeps the last sightings, seen from where the
drone is now, and a limited script still knows the opponent is out of view."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.control.perception import view_from_observation
from agilepe.env import PursuitEvasion
from agilepe.env.config import EnvConfig
from agilepe.env.observation import ENTRY
from agilepe.sim.commands import hover_action

SEEN, BLIND = 10, 20


def fly(mode: str):
    """Both drones hover (nominal dynamics), the pursuer drifting at 1 m/s along +x: SEEN steps with the
    observation cone wide open, then BLIND steps with it shut. (state after each phase, env)."""
    env = PursuitEvasion(EnvConfig(history_mode=mode, obs_frame="world"))
    nominal = env.default_params().replace(randomization=jnp.float32(0.0))
    _, state = env.reset(jax.random.PRNGKey(0), nominal)
    vel = state.drones.vel.at[0].set(jnp.array([1.0, 0.0, 0.0]))
    state = state.replace(drones=state.drones.replace(vel=vel))
    act = jnp.broadcast_to(hover_action(env.cfg.sim), (env.num_agents, 4))
    advance = jax.jit(env.advance)
    out = []
    for half_angle, steps in ((np.pi, SEEN), (1e-4, BLIND)):
        state = env.with_params(state, obs_half_angle=jnp.float32(half_angle))
        for _ in range(steps):
            state, *_ = advance(state, act)
        out.append(state)
    return env, out


def entries(state, agent=0):
    return np.asarray(state.history[agent, 0]).reshape(-1, ENTRY)


def test_sightings_are_kept_and_seen_from_the_drone_now():
    env, (seen, blind) = fly("sightings")
    d = blind.drones
    # The newest entry: where the evader was last seen, from where the pursuer is now.
    last_seen_evader = np.asarray(seen.drones.pos[1])
    np.testing.assert_allclose(
        entries(blind)[0, :3], last_seen_evader - np.asarray(d.pos[0]), atol=2e-3
    )
    assert (entries(blind)[:, 6] == 0.5).all()  # remembered, none seen now
    assert entries(seen)[0, 6] == 1.0 and (entries(seen)[1:, 6] == 0.5).all()
    assert float(blind.since_seen[0, 0]) == pytest.approx(BLIND * env.cfg.sim.control_dt)
    # The older sightings moved with the drone as the newest did (each by the same shift).
    shift = entries(seen)[1:, :3] - entries(blind)[1:, :3]
    np.testing.assert_allclose(
        shift, np.asarray(d.pos[0] - seen.drones.pos[0])[None].repeat(4, 0), atol=2e-3
    )
    # A limited script is not fooled: the opponent is known from memory, not visible.
    view = view_from_observation(env, env.observe(blind)[0])
    assert not bool(view.opp_visible[0])
    view = view_from_observation(env, env.observe(seen)[0])
    assert bool(view.opp_visible[0])


def test_steps_mode_masks_what_it_did_not_see():
    _, (seen, blind) = fly("steps")
    assert (entries(seen)[:, 6] == 1.0).all()
    assert (entries(blind)[:, 6] == 0.0).all() and (entries(blind)[:, :6] == 0.0).all()
