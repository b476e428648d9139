"""Scripted pursuers and evaders: they pursue, flee, stay inside, and respect their perception."""

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.config import ConfigError
from agilepe.control.scripted import ScriptConfig
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.eval.commands import cmd_list_opponents
from agilepe.eval.match import play
from agilepe.policies.scripted import ScriptedPolicy, names, resolve
from agilepe.sim import quaternion as Q

ENV = PursuitEvasion(EnvConfig())


def test_registry_names_roles_and_errors():
    assert set(names("pursuer")) == {"scripted:pursuit", "scripted:pn", "scripted:tracker"}
    assert len(names("evader")) == 6
    p = resolve("scripted:flee:omniscient")
    assert (p.name, p.role, p.perception, p.label) == (
        "flee",
        "evader",
        "omniscient",
        "scripted:flee:omniscient",
    )
    assert resolve("scripted:pn").perception == "limited"
    for bad, text in [
        ("pn", "scripted:<name>"),
        ("scripted:nope", "unknown scripted policy 'nope'"),
        ("scripted:pn:psychic", "perception 'psychic'"),
    ]:
        with pytest.raises(ConfigError, match=text):
            resolve(bad)


def test_pn_closes_on_a_hovering_evader_and_keeps_it_in_view():
    r = play(
        ENV, resolve("scripted:pn"), resolve("scripted:hover"), jax.random.PRNGKey(3), 32, record=32
    )
    pos = r["trajectory"]["pos"]
    start = np.linalg.norm(pos[:, 0, 0] - pos[:, 0, 1], axis=-1)
    late = np.linalg.norm(pos[:, 300, 0] - pos[:, 300, 1], axis=-1)
    assert np.mean(start) > 2.0  # spawns are 1.5–4 m apart
    # PN stops at its 1 m standoff; the hovering evader never moves away.
    assert np.all(late < 1.5), late
    assert np.mean(r["in_fov_rate"]) > 0.8
    assert not np.any(r["evader_oob"] | r["pursuer_oob"])


def test_flee_opens_the_distance_from_a_slow_pursuer():
    slow = dataclasses.replace(resolve("scripted:pursuit"), cfg=ScriptConfig(pursuer_speed=0.5))
    r = play(ENV, slow, resolve("scripted:flee"), jax.random.PRNGKey(4), 32, record=32)
    pos = r["trajectory"]["pos"]
    dist = np.linalg.norm(pos[:, :, 0] - pos[:, :, 1], axis=-1)  # (E, T)
    t3 = int(3.0 / ENV.cfg.sim.control_dt)
    assert np.mean(dist[:, t3]) > np.mean(dist[:, 0]) + 0.5, (dist[:, 0].mean(), dist[:, t3].mean())
    # And against the same pursuer a hovering evader does not (the test can fail).
    r_h = play(ENV, slow, resolve("scripted:hover"), jax.random.PRNGKey(4), 32, record=32)
    d_h = np.linalg.norm(
        r_h["trajectory"]["pos"][:, :, 0] - r_h["trajectory"]["pos"][:, :, 1], axis=-1
    )
    assert np.mean(d_h[:, t3]) < np.mean(d_h[:, 0])


def test_press_crowds_a_still_pursuer_from_the_centre_side_and_stays_inside():
    """Against a pursuer that holds its spawn point (hover, flown as a pursuer), the pressing
    evader settles about `press_distance` off it, nearer the arena's centre than it is."""
    still = ScriptedPolicy("hover", "pursuer", "omniscient")
    r = play(ENV, still, resolve("scripted:press:omniscient"), jax.random.PRNGKey(5), 32, record=32)
    pos = r["trajectory"]["pos"]
    t = int(4.0 / ENV.cfg.sim.control_dt)
    p, e = pos[:, t, 0], pos[:, t, 1]
    dist = np.linalg.norm(p - e, axis=-1)
    assert abs(np.median(dist) - ScriptConfig().press_distance) < 0.2, dist
    off = np.linalg.norm(p[:, :2], axis=-1) > 1.0  # pursuers clearly off the centre
    inner = np.linalg.norm(e[:, :2], axis=-1) < np.linalg.norm(p[:, :2], axis=-1)
    assert off.sum() >= 8 and inner[off].mean() > 0.8, (off.sum(), inner[off].mean())
    assert not np.any(r["evader_oob"]) and np.mean(r["length"]) > 0.9 * ENV.cfg.episode_steps
    # A fleeing evader does not crowd it (the test can fail).
    r_f = play(
        ENV, still, resolve("scripted:flee:omniscient"), jax.random.PRNGKey(5), 32, record=32
    )
    far = np.linalg.norm(
        r_f["trajectory"]["pos"][:, t, 0] - r_f["trajectory"]["pos"][:, t, 1], axis=-1
    )
    assert np.median(far) > 2.0, far


def test_training_scripts_resolve_join_populations_and_stay_out_of_the_registry(capsys):
    assert "scripted:press" not in names() and len(names("evader")) == 6
    assert resolve("scripted:press").role == "evader"
    both = resolve("scripted:evaders+scripted:press+scripted:press:omniscient")
    labels = [m.label for m in both.members]
    assert len(labels) == 12 and labels[-2:] == ["scripted:press", "scripted:press:omniscient"]
    assert labels[:10] == [m.label for m in resolve("scripted:evaders").members]
    with pytest.raises(ConfigError, match="mixes pursuers and evaders"):
        resolve("scripted:evaders+scripted:pn")
    cmd_list_opponents(argparse.Namespace(json=True))
    listed = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert listed["scripted:press"]["description"].endswith("(training only)")
    assert not listed["scripted:flee"]["description"].endswith("(training only)")


@pytest.mark.slow  # 1 800 full episodes over 18 compiled pairs: a soak, about 2 minutes
@pytest.mark.parametrize("pursuer", names("pursuer"))
def test_no_scripted_evader_leaves_the_arena(pursuer):
    """100 full 20 s episodes per pair, full domain randomization (the env default)."""
    for evader in names("evader"):
        r = play(ENV, resolve(pursuer), resolve(evader), jax.random.PRNGKey(11), 100)
        assert r["length"].min() >= 1
        assert not np.any(r["evader_oob"]), (pursuer, evader, np.flatnonzero(r["evader_oob"]))


def _hidden_rear_scene(evader_offset):
    """Pursuer at the centre facing +x; the evader 2 m behind it (outside the 45° cone)."""
    obs, state = ENV.reset(jax.random.PRNGKey(0))
    d = state.drones
    pos = jnp.array([[0.0, 0.0, 1.5], [-2.0, 0.0, 1.5]]) + jnp.array([[0, 0, 0], evader_offset])
    d = d.replace(pos=pos, vel=jnp.zeros((2, 3)), quat=Q.identity((2,)))
    state = state.replace(
        drones=d,
        history=jnp.zeros_like(state.history),
        opp_attitude=jnp.zeros_like(state.opp_attitude),
    )
    return ENV.observe(state), state


def _pursuer_actions(policy, evader_drift, steps=30):
    """Pursuer actions over `steps` while the hidden evader drifts with `evader_drift` (m/s)."""
    obs, state = _hidden_rear_scene(jnp.zeros(3))
    obs, state = obs[None], jax.tree.map(lambda x: x[None], state)
    mem = policy.init(jax.random.PRNGKey(1), ENV, 1)
    act = jax.jit(lambda k, o, s, m: policy.act(None, ENV, k, o, s, m))
    advance, observe = jax.jit(jax.vmap(ENV.advance)), jax.jit(jax.vmap(ENV.observe))
    out = []
    for t in range(steps):
        a, mem = act(jax.random.PRNGKey(t), obs, state, mem)
        out.append(np.asarray(a))
        # The evader's true state moves (a teleport along the drift, at rest), never into view.
        d = state.drones
        pos = d.pos.at[0, 1].add(evader_drift * ENV.cfg.sim.control_dt)
        vel = d.vel.at[0, 1].set(evader_drift)
        actions = jnp.concatenate([a, jnp.zeros((1, 1, 4))], axis=1)
        state = state.replace(drones=d.replace(pos=pos, vel=vel))
        stepped, _, _, info = advance(state, actions)
        assert not bool(info["in_fov"][0, 0])
        # Keep the evader where it was placed (no physics for the hidden drone).
        state = stepped.replace(
            drones=stepped.drones.replace(
                pos=stepped.drones.pos.at[0, 1].set(pos[0, 1]),
                vel=stepped.drones.vel.at[0, 1].set(vel[0, 1]),
            )
        )
        obs = observe(state)
        assert float(obs[0, 0, ENV.obs_layout["opp0_history"]][6]) == 0.0  # not visible
    return np.stack(out)


@pytest.mark.parametrize("name", names("pursuer"))
def test_limited_perception_ignores_hidden_opponents(name):
    limited = resolve(name)
    a = _pursuer_actions(limited, jnp.array([0.0, 0.0, 0.0]))
    b = _pursuer_actions(limited, jnp.array([0.0, 1.0, 0.3]))
    np.testing.assert_array_equal(a, b)
    # The omniscient variant does read the hidden state: the same perturbation changes it.
    omni = resolve(name + ":omniscient")
    c = _pursuer_actions(omni, jnp.array([0.0, 0.0, 0.0]))
    d = _pursuer_actions(omni, jnp.array([0.0, 1.0, 0.3]))
    assert np.max(np.abs(c - d)) > 1e-3


def test_limited_evader_ignores_hidden_pursuer():
    """The same check from the evader's side: a pursuer behind the evader moves unseen."""
    obs, state = ENV.reset(jax.random.PRNGKey(2))
    d = state.drones.replace(
        pos=jnp.array([[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]]),
        vel=jnp.zeros((2, 3)),
        quat=Q.identity((2,)),  # the evader faces +x: the pursuer is behind it
    )
    state = state.replace(
        drones=d,
        history=jnp.zeros_like(state.history),
        opp_attitude=jnp.zeros_like(state.opp_attitude),
    )
    moved = state.replace(drones=d.replace(pos=d.pos.at[0].set(jnp.array([-1.5, 0.8, 1.2]))))
    outs = []
    for name in ("scripted:flee", "scripted:flee:omniscient"):
        pol = resolve(name)
        acts = []
        for s in (state, moved):
            o, sb = (
                jax.vmap(ENV.observe)(jax.tree.map(lambda x: x[None], s)),
                jax.tree.map(lambda x: x[None], s),
            )
            mem = pol.init(jax.random.PRNGKey(0), ENV, 1)
            acts.append(np.asarray(pol.act(None, ENV, jax.random.PRNGKey(0), o, sb, mem)[0]))
        outs.append(acts)
    np.testing.assert_array_equal(outs[0][0], outs[0][1])
    assert np.max(np.abs(outs[1][0] - outs[1][1])) > 1e-3


def test_limited_view_reads_a_seen_opponents_camera_axis():
    """While the pursuer is seen, the limited view holds its true camera axis (from the
    attitude window); once it is hidden, the cautious guess: it looks at the evader."""
    from agilepe.control.perception import unit, view_from_observation

    _, state = ENV.reset(jax.random.PRNGKey(3))
    # The evader at +x faces the pursuer (yaw π); the pursuer looks 0.5 rad off to the side.
    quat = jnp.stack([Q.from_euler(0.0, 0.2, 0.5), Q.from_euler(0.0, 0.0, jnp.pi)]).astype(
        jnp.float32
    )
    d = state.drones.replace(
        pos=jnp.array([[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]]), vel=jnp.zeros((2, 3)), quat=quat
    )
    stepped, _, _, _ = ENV.advance(state.replace(drones=d), jnp.zeros((2, 4)))
    obs = ENV.observe(stepped)
    view = view_from_observation(ENV, obs[1])
    assert bool(view.opp_visible[0])
    true_axis = Q.rotate(stepped.drones.quat[0], jnp.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(view.opp_heading[0]), np.asarray(true_axis), atol=1e-5)
    assert float(jnp.dot(true_axis, unit(view.pos - view.opp_pos[0]))) < 0.95  # not the guess
    # The evader turned away: the pursuer is hidden and the guess takes over.
    away = stepped.replace(
        drones=stepped.drones.replace(quat=stepped.drones.quat.at[1].set(Q.identity()))
    )
    hidden, _, _, _ = ENV.advance(away, jnp.zeros((2, 4)))
    view = view_from_observation(ENV, ENV.observe(hidden)[1])
    assert not bool(view.opp_visible[0])
    np.testing.assert_allclose(
        np.asarray(view.opp_heading[0]), np.asarray(unit(view.pos - view.opp_pos[0])), atol=1e-6
    )
