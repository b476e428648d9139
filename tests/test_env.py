"""The pursuit-evasion environment: observation mask, layout, reward terms, termination."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.env import EnvConfig, PursuitEvasion, batch_reset, batch_step
from agilepe.env import observation as O
from agilepe.env.visibility import in_cone, segment_blocked
from agilepe.sim import hover_action
from agilepe.sim import quaternion as Q


def place(env, state, pos, yaw=None, vel=None):
    """A state with the drones moved to `pos` (A, 3), facing `yaw` (A,), at `vel`."""
    d = state.drones
    pos = jnp.asarray(pos, jnp.float32)
    quat = (
        d.quat
        if yaw is None
        else Q.from_euler(jnp.zeros(len(yaw)), jnp.zeros(len(yaw)), jnp.asarray(yaw))
    )
    vel = jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32)
    return state.replace(drones=d.replace(pos=pos, quat=quat, vel=vel))


def axes_of(quat):
    """The expected attitude entry, by rotating the unit vectors: body x, then body z."""
    ex, ez = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0])
    return np.concatenate([np.asarray(Q.rotate(quat, ex)), np.asarray(Q.rotate(quat, ez))])


def hover(env):
    return jnp.broadcast_to(hover_action(env.cfg.sim), (env.num_agents, 4))


@pytest.fixture(scope="module")
def env():
    """World axes, so observed entries compare with the state as they are (the heading frame,
    the default, has its own test)."""
    return PursuitEvasion(EnvConfig(num_obstacles=3, obs_frame="world"))


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


def test_layout_is_contiguous_and_names_own_state(env):
    obs, state = env.reset(jax.random.PRNGKey(0))
    sl = list(env.obs_layout.values())
    assert sl[0].start == 0 and all(a.stop == b.start for a, b in zip(sl, sl[1:]))
    assert sl[-1].stop == env.obs_dim == obs.shape[1]
    np.testing.assert_array_equal(obs[:, env.obs_layout["own_pos"]], state.drones.pos)
    np.testing.assert_array_equal(obs[:, env.obs_layout["own_quat"]], state.drones.quat)
    assert env.describe_observation()[0] == ("own_pos", 0, 3)


@pytest.mark.parametrize("form", ["quaternion", "positive", "axes"])
def test_the_own_attitude_is_observed_in_the_configured_form(env, form):
    """A drone turned past 180° has an integrated quaternion with w < 0: `quaternion` shows it
    as it is, `positive` shows −q (the same attitude, w ≥ 0), `axes` its body x and z axes."""
    e = PursuitEvasion(dataclasses.replace(env.cfg, own_attitude=form))
    _, state = e.reset(jax.random.PRNGKey(0))
    half = jnp.radians(jnp.array([200.0, 30.0])) / 2  # pursuer past 180°, evader not
    q = jnp.stack([jnp.cos(half), 0 * half, 0 * half, jnp.sin(half)], -1)
    state = state.replace(drones=state.drones.replace(quat=q))
    assert float(q[0, 0]) < 0
    if form == "axes":
        seen = e.observe(state)[:, e.obs_layout["own_attitude"]]
        assert e.obs_dim == env.obs_dim + 2
        np.testing.assert_allclose(seen, np.stack([axes_of(x) for x in q]), atol=1e-6)
        # A limited script reads its own attitude back from the axes (w ≥ 0).
        from agilepe.control.perception import view_from_observation

        view = view_from_observation(e, e.observe(state)[0])
        np.testing.assert_allclose(view.quat, -q[0], atol=1e-6)
        return
    seen = e.observe(state)[:, e.obs_layout["own_quat"]]
    want = q.at[0].set(-q[0]) if form == "positive" else q
    np.testing.assert_allclose(seen, want, atol=1e-7)


def test_the_heading_frame_turns_every_vector_by_the_own_yaw():
    """A pursuer at (1, 0) facing world +y, moving forward, sees the evader 2 m ahead of it
    (facing back) as straight ahead; its walls are 3 m ahead and behind, 4 m left, 2 m right."""
    cfg = EnvConfig(num_obstacles=0, obs_frame="heading")
    e, world = PursuitEvasion(cfg), PursuitEvasion(EnvConfig(num_obstacles=0, obs_frame="world"))
    _, state = e.reset(jax.random.PRNGKey(0))
    pos = [[1.0, 0.0, 1.5], [1.0, 2.0, 1.5]]
    state = place(e, state, pos, yaw=[math.pi / 2, -math.pi / 2], vel=[[0, 1, 0], [0, 0, 0]])
    state = e.advance(state, hover(e))[0]
    obs, lay = e.observe(state), e.obs_layout
    mine = lambda name: np.asarray(obs[0, lay[name]])
    np.testing.assert_allclose(mine("own_pos"), [0.0, -1.0, 1.5], atol=0.03)
    np.testing.assert_allclose(mine("own_heading"), [0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(mine("own_vel"), [1.0, 0.0, 0.0], atol=0.05)
    np.testing.assert_allclose(mine("own_quat"), [1.0, 0.0, 0.0, 0.0], atol=1e-3)
    newest = mine("opp0_history")[:7]
    np.testing.assert_allclose(newest, [2.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0], atol=0.05)
    np.testing.assert_allclose(mine("opp0_attitude")[:3], [-1.0, 0.0, 0.0], atol=1e-3)
    diagonal = 3 * math.sqrt(2)  # 45° left: the +y wall comes before the −x one
    rays = [3.0, diagonal, 4.0, diagonal, 3.0, 2 * math.sqrt(2), 2.0, 2 * math.sqrt(2)]
    np.testing.assert_allclose(mine("walls"), rays, atol=0.05)
    assert e.obs_dim == world.obs_dim + 2 + O.RAYS
    # A limited script reads the world back out of it: the same view as from world axes.
    from agilepe.control.perception import view_from_observation

    framed = view_from_observation(e, obs[0])
    plain = view_from_observation(world, world.observe(state)[0])
    for field in ("pos", "vel", "opp_pos", "opp_vel", "opp_heading"):
        np.testing.assert_allclose(getattr(framed, field), getattr(plain, field), atol=1e-5)
    np.testing.assert_allclose(framed.quat, plain.quat * np.sign(plain.quat[0]), atol=1e-5)


def test_wall_nearness_observes_the_same_rays_as_exp_of_minus_distance():
    """With `wall_nearness` s the wall part holds exp(−d / s) of the hand-made case's rays
    (3 m ahead, 2 m right), the rest of the observation is unchanged, and the option is
    refused where there are no wall rays."""
    from agilepe.config import ConfigError

    base, near = EnvConfig(num_obstacles=0), EnvConfig(num_obstacles=0, wall_nearness=0.75)
    e, n = PursuitEvasion(base), PursuitEvasion(near)
    _, state = e.reset(jax.random.PRNGKey(0))
    pos = [[1.0, 0.0, 1.5], [1.0, 2.0, 1.5]]
    state = place(e, state, pos, yaw=[math.pi / 2, -math.pi / 2], vel=[[0, 1, 0], [0, 0, 0]])
    state = e.advance(state, hover(e))[0]
    plain, coded = np.asarray(e.observe(state)), np.asarray(n.observe(state))
    walls = e.obs_layout["walls"]
    assert n.obs_layout == e.obs_layout
    np.testing.assert_allclose(
        coded[0, walls][[0, 6]], np.exp(-np.array([3.0, 2.0]) / 0.75), atol=3e-3
    )
    np.testing.assert_allclose(coded[:, walls], np.exp(-plain[:, walls] / 0.75), rtol=1e-5)
    rest = np.ones(plain.shape[1], bool)
    rest[walls] = False
    np.testing.assert_array_equal(coded[:, rest], plain[:, rest])
    with pytest.raises(ConfigError, match="wall_nearness = 0.5 needs obs_frame = heading"):
        EnvConfig(obs_frame="world", wall_nearness=0.5)


def test_without_the_heading_the_observation_drops_it_and_scripts_fly_the_same():
    """`observe_heading: false` leaves out (cos ψ, sin ψ) and nothing else; limited scripts
    given their own sensed heading fly exactly the episodes they fly from the full observation,
    and the option is refused outside the heading frame."""
    from agilepe.config import ConfigError
    from agilepe.eval.match import play
    from agilepe.policies import resolve

    short = dict(num_obstacles=2, episode_steps=120)
    full = PursuitEvasion(EnvConfig(**short))
    blind = PursuitEvasion(EnvConfig(**short, observe_heading=False))
    assert "own_heading" not in blind.obs_layout
    assert blind.obs_dim == full.obs_dim - 2
    keep = np.ones(full.obs_dim, bool)
    keep[full.obs_layout["own_heading"]] = False
    _, state = jax.vmap(full.reset)(jax.random.split(jax.random.PRNGKey(3), 4))
    np.testing.assert_array_equal(
        np.asarray(jax.vmap(full.observe)(state))[..., keep], jax.vmap(blind.observe)(state)
    )
    pn, flee = resolve("scripted:pn"), resolve("scripted:flee")
    runs = [play(env, pn, flee, jax.random.PRNGKey(5), 6, record=6) for env in (full, blind)]
    assert np.ptp(runs[0]["in_fov_rate"]) > 0.0  # the episodes differ from each other
    for name in ("in_fov_rate", "mean_distance"):
        np.testing.assert_allclose(runs[1][name], runs[0][name], atol=1e-5, err_msg=name)
    np.testing.assert_allclose(
        runs[1]["trajectory"]["pos"], runs[0]["trajectory"]["pos"], atol=1e-4
    )
    with pytest.raises(ConfigError, match="observe_heading = false needs obs_frame = heading"):
        EnvConfig(obs_frame="world", observe_heading=False)


def test_layout_names_the_opponent_attitude_window(env):
    cfg = env.cfg
    lay = env.obs_layout
    assert lay["opp0_attitude"].start == lay["opp0_history"].stop
    assert lay["opp0_attitude"].stop - lay["opp0_attitude"].start == O.ATTITUDE * cfg.history
    # 10 own state + 4·3 commands + (7 + 6)·5 window + 2 + 5·2 obstacles.
    assert env.obs_dim == 99


def test_opponent_attitude_is_seen_or_masked_exactly():
    """Hand-made scenes: seen, outside the cone, occluded; the slice holds the opponent's true
    body axes (world frame, like the relative position) or exactly the mask value."""
    cfg = EnvConfig(num_obstacles=1, mask_value=-3.0, obs_frame="world")
    env = PursuitEvasion(cfg)
    _, state = env.reset(jax.random.PRNGKey(21))
    far = jnp.array([[10.0, 10.0, 0.01, 0.1]])  # a cylinder outside the arena, blocks nothing
    tilted = Q.from_euler(jnp.float32(0.3), jnp.float32(-0.2), jnp.float32(1.0))
    level_fwd = Q.from_euler(jnp.float32(0.0), jnp.float32(0.0), jnp.float32(0.0))

    def scene(pos, quats, obstacles):
        d = state.drones
        s = state.replace(
            obstacles=obstacles,
            drones=d.replace(
                pos=jnp.asarray(pos, jnp.float32), quat=jnp.stack(quats), vel=jnp.zeros((2, 3))
            ),
        )
        # The window is filled by a real step (perception after integration), so read the
        # attitude the drones end the step with.
        stepped, _, done, _ = jax.jit(env.advance)(s, hover(env))
        assert not bool(done)
        obs = env.observe(stepped)
        return obs, stepped

    lay = env.obs_layout
    # The pursuer at the origin looks along +x at the evader 2 m ahead; the evader, tilted and
    # yawed 1 rad, has the pursuer behind its camera.
    obs, s = scene([[0.0, 0.0, 1.5], [2.0, 0.0, 1.5]], [level_fwd, tilted], far)
    att_p = np.asarray(obs[0, lay["opp0_attitude"]])[: O.ATTITUDE]
    np.testing.assert_allclose(att_p, axes_of(s.drones.quat[1]), atol=1e-6)
    assert float(obs[0, lay["opp0_history"]][6]) == 1.0
    # Consistent with the relative position: −rel·x_B/|rel| is the evader's view cosine on the
    # pursuer, here negative (the pursuer is outside the evader's cone).
    rel = np.asarray(obs[0, lay["opp0_history"]])[:3]
    cos_view = -rel @ att_p[:3] / np.linalg.norm(rel)
    assert cos_view < np.cos(np.radians(cfg.fov_half_angle))
    att_e = np.asarray(obs[1, lay["opp0_attitude"]])[: O.ATTITUDE]
    assert float(obs[1, lay["opp0_history"]][6]) == 0.0
    np.testing.assert_array_equal(att_e, np.full(O.ATTITUDE, -3.0, np.float32))
    # Both face each other, a cylinder between them: occluded, both masked.
    facing = Q.from_euler(jnp.float32(0.0), jnp.float32(0.0), jnp.float32(np.pi))
    wall = jnp.array([[1.0, 0.0, 0.3, 3.0]])
    obs, s = scene([[0.0, 0.0, 1.5], [2.0, 0.0, 1.5]], [level_fwd, facing], wall)
    for i in (0, 1):
        assert float(obs[i, lay["opp0_history"]][6]) == 0.0
        assert np.all(np.asarray(obs[i, lay["opp0_attitude"]])[: O.ATTITUDE] == -3.0)
    # The same scene without the cylinder: both seen, each holds the other's axes.
    obs, s = scene([[0.0, 0.0, 1.5], [2.0, 0.0, 1.5]], [level_fwd, facing], far)
    for i, j in ((0, 1), (1, 0)):
        got = np.asarray(obs[i, lay["opp0_attitude"]])[: O.ATTITUDE]
        np.testing.assert_allclose(got, axes_of(s.drones.quat[j]), atol=1e-6)
        assert float(obs[i, lay["opp0_history"]][6]) == 1.0


def test_mask_follows_visibility_step_by_step(env, step):
    cfg = env.cfg
    obs, state = env.reset(jax.random.PRNGKey(1))
    # Widen the observation cone a little so both visible and hidden steps occur.
    state = env.with_params(state, obs_half_angle=jnp.float32(math.radians(70)))
    # Both yaw slowly so each cone sweeps across the other drone.
    state = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.3, 1.5]], yaw=[0.0, 0.0])
    sweep = hover(env).at[:, 3].set(0.4)
    key = jax.random.PRNGKey(2)
    seen_counts = {True: 0, False: 0}
    prev_hist = np.asarray(obs[:, env.obs_layout["opp0_history"]])
    prev_att = np.asarray(obs[:, env.obs_layout["opp0_attitude"]])
    for _ in range(150):
        key, ka, ks = jax.random.split(key, 3)
        actions = sweep + 0.02 * jax.random.normal(ka, (2, 4))
        obs, state, _, done, _ = step(ks, state, actions)
        if bool(done):
            prev_hist = np.asarray(obs[:, env.obs_layout["opp0_history"]])
            prev_att = np.asarray(obs[:, env.obs_layout["opp0_attitude"]])
            continue
        d = state.drones
        for i, j in ((0, 1), (1, 0)):
            vis = bool(
                in_cone(d.pos[i], d.quat[i], d.pos[j], math.radians(70), cfg.detection_range)
            ) and not bool(segment_blocked(d.pos[i], d.pos[j], state.obstacles))
            h = np.asarray(obs[i, env.obs_layout["opp0_history"]])
            att = np.asarray(obs[i, env.obs_layout["opp0_attitude"]])
            newest = h[: O.ENTRY]
            assert newest[6] == float(vis)
            if vis:
                np.testing.assert_allclose(newest[:3], np.asarray(d.pos[j] - d.pos[i]), atol=1e-5)
                np.testing.assert_allclose(newest[3:6], np.asarray(d.vel[j] - d.vel[i]), atol=1e-5)
                np.testing.assert_allclose(att[: O.ATTITUDE], axes_of(d.quat[j]), atol=1e-5)
                assert float(obs[i, env.obs_layout["opp0_since_seen"]][0]) == 0.0
            else:
                assert np.all(newest[:6] == cfg.mask_value)
                assert np.all(att[: O.ATTITUDE] == cfg.mask_value)
            seen_counts[vis] += 1
            # Older entries are the previous observation's, shifted by one.
            np.testing.assert_array_equal(h[O.ENTRY :], prev_hist[i, : -O.ENTRY])
            np.testing.assert_array_equal(att[O.ATTITUDE :], prev_att[i, : -O.ATTITUDE])
        prev_hist = np.asarray(obs[:, env.obs_layout["opp0_history"]])
        prev_att = np.asarray(obs[:, env.obs_layout["opp0_attitude"]])
    assert seen_counts[True] > 0 and seen_counts[False] > 0


def test_observation_fov_is_a_runtime_value(env):
    obs, state = env.reset(jax.random.PRNGKey(3))
    # Pursuer at the origin facing +x, evader right behind it: hidden nominally, seen at π.
    state = place(env, state, [[0.0, 0.0, 1.5], [-2.0, 0.0, 1.5]], yaw=[0.0, 0.0])
    f = jax.jit(env.step)
    f(jax.random.PRNGKey(0), state, hover(env))
    before = f._cache_size()
    _, s1, _, _, info1 = f(jax.random.PRNGKey(0), state, hover(env))
    o2, s2, _, _, info2 = f(
        jax.random.PRNGKey(0),
        env.with_params(state, obs_half_angle=jnp.float32(math.pi)),
        hover(env),
    )
    assert f._cache_size() == before  # no recompilation
    newest = lambda o: o[0, env.obs_layout["opp0_history"]][6]
    assert float(newest(env.observe(s1))) == 0.0 and float(newest(o2)) == 1.0
    # The reward and the in-FOV metric keep the nominal cone.
    assert not bool(info1["in_fov"][0]) and not bool(info2["in_fov"][0])
    assert float(info2["reward_terms"]["fov_dist"][0]) == 0.0


@pytest.mark.parametrize("teams", [(1, 1), (2, 1), (3, 2)])
def test_fov_core_is_zero_sum_and_penalties_nonpositive(teams):
    env = PursuitEvasion(EnvConfig(num_pursuers=teams[0], num_evaders=teams[1], num_obstacles=2))
    obs, state = batch_reset(env, jax.random.PRNGKey(4), 64)
    state = jax.vmap(lambda s: env.with_params(s, obs_half_angle=jnp.float32(math.pi)))(state)
    stepf = jax.jit(jax.vmap(env.step))
    key = jax.random.PRNGKey(5)
    nonzero_core = 0
    for _ in range(40):
        key, ka, ks = jax.random.split(key, 3)
        acts = jax.random.uniform(ka, (64, env.num_agents, 4), minval=-1, maxval=1) * 0.5
        obs, state, rew, done, info = stepf(jax.random.split(ks, 64), state, acts)
        core = info["reward_terms"]["fov_dist"]
        np.testing.assert_allclose(np.asarray(jnp.sum(core, axis=-1)), 0.0, atol=1e-5)
        nonzero_core += int(jnp.sum(jnp.abs(core) > 0))
        for name in ("speed", "edge", "close", "smooth", "out_of_bounds", "collision"):
            assert bool(jnp.all(info["reward_terms"][name] <= 0.0)), name
        np.testing.assert_allclose(
            np.asarray(rew), np.asarray(sum(info["reward_terms"].values())), rtol=1e-5, atol=1e-5
        )
        assert obs.shape == (64, env.num_agents, env.obs_dim)
    assert nonzero_core > 0


_JITTED = {}


def one_step(env, state, actions=None):
    """One jitted step (compiled once per env)."""
    f = _JITTED.setdefault(id(env), jax.jit(env.step))
    return f(jax.random.PRNGKey(9), state, hover(env) if actions is None else actions)


@pytest.fixture(scope="module")
def open_env():
    return PursuitEvasion(EnvConfig(num_obstacles=0, sim=EnvConfig().sim))


def test_penalties_fire_only_in_their_regions(open_env):
    env = open_env
    _, state = env.reset(jax.random.PRNGKey(6))
    calm = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.5, 1.5]], yaw=[0.0, 0.0])
    _, _, _, done, info = one_step(env, calm)
    t = info["reward_terms"]
    assert not bool(done)
    for name in ("speed", "edge", "close", "out_of_bounds", "collision"):
        assert bool(jnp.all(t[name] == 0.0)), name
    assert float(t["fov_dist"][0]) > 0.0 and float(t["fov_dist"][1]) < 0.0  # evader ahead, seen
    # Near a wall: only the edge cost of that agent.
    edge = place(env, state, [[2.8, 0.0, 1.5], [0.0, 0.0, 1.5]])
    t = one_step(env, edge)[4]["reward_terms"]
    assert float(t["edge"][0]) < 0.0 and float(t["edge"][1]) == 0.0
    # Too fast: only the speed cost of that agent.
    fast = place(
        env, state, [[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]], vel=[[0.0, 0.0, 0.0], [0.0, 7.0, 0.0]]
    )
    t = one_step(env, fast)[4]["reward_terms"]
    assert float(t["speed"][1]) < 0.0 and float(t["speed"][0]) == 0.0
    # Inside the safety distance but not colliding: both get the proximity cost.
    close = place(env, state, [[0.0, 0.0, 1.5], [0.4, 0.0, 1.5]])
    _, _, _, done, info = one_step(env, close)
    assert bool(jnp.all(info["reward_terms"]["close"] < 0.0)) and not bool(done)
    # Steady command: no smoothness cost; a jump: a cost.
    assert float(one_step(env, calm)[4]["reward_terms"]["smooth"][0]) == 0.0
    jump = hover(env).at[0, 1].set(1.0)
    assert float(one_step(env, calm, jump)[4]["reward_terms"]["smooth"][0]) < 0.0


def test_exit_bonus_pays_the_evader_when_the_pursuer_leaves(open_env):
    """reward.exit_bonus > 0 adds its weight to the evader's reward at the step the pursuer
    leaves (and nothing when the evader leaves or the pursuer stays); at 0 no term exists and
    the totals are the game's."""
    from dataclasses import replace

    cfg = open_env.cfg
    bonus = PursuitEvasion(replace(cfg, reward=replace(cfg.reward, exit_bonus=7.0)))
    _, state = open_env.reset(jax.random.PRNGKey(7))
    cases = {
        "pursuer out": ([[3.2, 0.0, 1.5], [0.0, 0.0, 1.5]], [0.0, 7.0]),
        "evader out": ([[0.0, 0.0, 1.5], [3.2, 0.0, 1.5]], [0.0, 0.0]),
        "inside": ([[0.0, 0.0, 1.5], [1.0, 0.0, 1.5]], [0.0, 0.0]),
    }
    for name, (pos, want) in cases.items():
        s = place(open_env, state, pos)
        _, _, r_game, _, info_game = one_step(open_env, s)
        _, _, r_bonus, _, info = one_step(bonus, s)
        assert "exit_bonus" not in info_game["reward_terms"], name
        np.testing.assert_allclose(info["reward_terms"]["exit_bonus"], want, err_msg=name)
        np.testing.assert_allclose(r_bonus - r_game, want, atol=1e-4, err_msg=name)


def test_terminations(open_env):
    env = open_env
    _, state = env.reset(jax.random.PRNGKey(7))
    out = place(env, state, [[3.2, 0.0, 1.5], [0.0, 0.0, 1.5]])
    _, new, _, done, info = one_step(env, out)
    assert bool(done) and bool(info["terminated"]) and not bool(info["truncated"])
    assert (
        float(info["reward_terms"]["out_of_bounds"][0]) < 0
        and float(info["reward_terms"]["out_of_bounds"][1]) == 0
    )
    assert bool(info["episode"]["out_of_bounds"]) and int(new.t) == 0  # auto-reset
    floor = place(env, state, [[0.0, 0.0, 0.001], [1.0, 0.0, 1.5]], vel=[[0, 0, -1.0], [0, 0, 0]])
    assert bool(one_step(env, floor)[4]["terminated"])
    hit = place(env, state, [[0.0, 0.0, 1.5], [0.15, 0.0, 1.5]])
    _, _, _, done, info = one_step(env, hit)
    assert bool(info["terminated"]) and bool(jnp.all(info["reward_terms"]["collision"] < 0))
    assert bool(info["episode"]["capture"])
    late = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]]).replace(
        t=jnp.int32(env.cfg.episode_steps - 1)
    )
    _, new, _, done, info = one_step(env, late)
    assert bool(done) and bool(info["truncated"]) and not bool(info["terminated"])
    assert int(info["episode"]["length"]) == 1 and int(new.t) == 0
    calm = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]])
    _, _, _, done, info = one_step(env, calm)
    assert not bool(done) and not bool(info["terminated"]) and not bool(info["truncated"])


def test_obstacle_contact_terminates():
    env = PursuitEvasion(EnvConfig(num_obstacles=1))
    _, state = env.reset(jax.random.PRNGKey(8))
    c = state.obstacles[0]
    into = place(env, state, [[float(c[0]), float(c[1]), 0.5 * float(c[3])], [2.5, 2.5, 2.0]])
    assert bool(one_step(env, into)[4]["terminated"])


def test_spawns_respect_separation_and_obstacles():
    env = PursuitEvasion(EnvConfig(num_obstacles=4))
    _, state = batch_reset(env, jax.random.PRNGKey(10), 500)
    d = jnp.linalg.norm(state.drones.pos[:, 0] - state.drones.pos[:, 1], axis=-1)
    lo, hi = env.cfg.spawn_separation
    assert float(jnp.mean((d >= lo - 1e-3) & (d <= hi + 1e-3))) > 0.98
    gaps = jnp.linalg.norm(
        state.obstacles[:, :, None, :2] - state.obstacles[:, None, :, :2], axis=-1
    )
    radii = state.obstacles[:, :, 2][:, :, None] + state.obstacles[:, :, 2][:, None, :]
    off = ~jnp.eye(4, dtype=bool)
    assert float(jnp.mean(jnp.all((gaps >= radii) | ~off, axis=(1, 2)))) > 0.98
    assert bool(jnp.all(jnp.linalg.norm(state.drones.vel, axis=-1) == 0))


def test_no_nan_over_1e5_random_steps_and_determinism():
    env = PursuitEvasion(EnvConfig(num_obstacles=2))

    @jax.jit
    def run(key):
        _, state = batch_reset(env, key, 500)

        def body(state, k):
            ka, ks = jax.random.split(k)
            acts = jax.random.uniform(ka, (500, env.num_agents, 4), minval=-3, maxval=3)
            obs, state, rew, done, info = jax.vmap(env.step)(jax.random.split(ks, 500), state, acts)
            bad = ~jnp.all(jnp.isfinite(obs)) | ~jnp.all(jnp.isfinite(rew))
            return state, (bad, jnp.sum(done), state.drones.pos[0])

        return jax.lax.scan(body, state, jax.random.split(key, 200))[1]

    bad, dones, traj = run(jax.random.PRNGKey(11))
    assert not bool(jnp.any(bad)) and int(jnp.sum(dones)) > 0
    _, _, traj2 = run(jax.random.PRNGKey(11))
    np.testing.assert_array_equal(np.asarray(traj), np.asarray(traj2))


def test_global_state_is_documented_size(env):
    _, state = env.reset(jax.random.PRNGKey(12))
    g = env.global_state(state)
    assert g.shape == (env.num_agents, env.global_state_dim)
    np.testing.assert_array_equal(g[:, -env.num_agents :], np.eye(env.num_agents))
    np.testing.assert_array_equal(g[0, :3], state.drones.pos[0])
    # Every agent's attitude is in the critic's state, unmasked: rows of 14 per agent.
    for i in range(env.num_agents):
        np.testing.assert_array_equal(g[0, 14 * i + 3 : 14 * i + 7], state.drones.quat[i])


def test_episode_metrics_on_a_scripted_episode():
    """A hovering pair facing each other: the evader is in the pursuer's cone every step."""
    env = PursuitEvasion(EnvConfig(episode_steps=30))
    _, state = env.reset(
        jax.random.PRNGKey(13), env.default_params().replace(randomization=jnp.float32(0.0))
    )
    state = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]], yaw=[0.0, math.pi])
    f = jax.jit(env.step)
    for _ in range(30):
        _, state, _, done, info = f(jax.random.PRNGKey(0), state, hover(env))
    assert bool(done) and bool(info["truncated"])
    ep = info["episode"]
    assert float(ep["in_fov_rate"]) == 1.0 and int(ep["length"]) == 30
    assert abs(float(ep["mean_distance"]) - 2.0) < 1e-3
    assert (
        not bool(ep["capture"]) and not bool(ep["out_of_bounds"]) and float(ep["smoothness"]) == 0.0
    )


@pytest.mark.parametrize("max_resets", [None, 1])
def test_batch_step_resets_exactly_the_finished_arenas(max_resets):
    """Both paths of batch_step (gather-reset-scatter, and reset-all-and-select when more
    arenas finish than there are reset slots) keep running arenas and restart finished ones."""
    env = PursuitEvasion(EnvConfig())
    b = 64
    _, state = batch_reset(env, jax.random.PRNGKey(14), b)
    # Push a few arenas out of the arena so that they terminate on this step.
    out = jnp.zeros(b, bool).at[jnp.array([3, 17, 40])].set(True)
    pos = jnp.where(
        out[:, None, None], jnp.array([[3.5, 0.0, 1.5], [0.0, 0.0, 1.5]]), state.drones.pos
    )
    state = state.replace(drones=state.drones.replace(pos=pos))
    acts = jnp.broadcast_to(hover(env), (b, 2, 4))
    f = jax.jit(lambda k, s, a: batch_step(env, k, s, a, max_resets=max_resets))
    obs, new, rew, done, info = f(jax.random.PRNGKey(15), state, acts)
    np.testing.assert_array_equal(np.asarray(done), np.asarray(out))
    plain, _, _, _ = jax.vmap(env.advance)(state, acts)
    keep = ~np.asarray(done)
    np.testing.assert_array_equal(
        np.asarray(new.drones.pos)[keep], np.asarray(plain.drones.pos)[keep]
    )
    assert np.all(np.asarray(new.t)[~keep] == 0) and np.all(np.asarray(new.t)[keep] == 1)
    assert not np.any(np.asarray(jax.vmap(lambda p: arena_oob(p, env))(new.drones.pos)))
    # rtol: the two programs fuse the wall rays' divisions differently (a few ulp apart).
    np.testing.assert_allclose(
        np.asarray(obs), np.asarray(jax.vmap(env.observe)(new)), rtol=1e-6, atol=1e-6
    )
    # Fresh episodes differ from one another.
    fresh = np.asarray(new.drones.pos)[~keep]
    assert len({tuple(np.round(p.ravel(), 4)) for p in fresh}) == len(fresh)


def arena_oob(pos, env):
    from agilepe.env import arena

    return jnp.any(arena.out_of_bounds(pos, env.cfg))


def test_spawn_scale_is_a_runtime_value():
    """Halving spawn_scale halves the separation range, without a recompile."""
    env = PursuitEvasion(EnvConfig())
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(3), 256)
    lo, hi = env.cfg.spawn_separation
    means = []
    for scale in (1.0, 0.5):
        params = env.default_params().replace(spawn_scale=jnp.float32(scale))
        _, state = reset(keys, params)
        pos = np.asarray(state.drones.pos)
        d = np.linalg.norm(pos[:, 0] - pos[:, 1], axis=-1)
        s_lo = max(lo * scale, env.cfg.safety_distance)
        assert np.quantile(d, 0.95) <= hi * scale + 1e-3
        assert np.quantile(d, 0.05) >= s_lo - 1e-3
        means.append(d.mean())
    assert means[1] == pytest.approx(0.5 * means[0], rel=0.1)
    assert reset._cache_size() == 1


def test_spawn_speed_is_a_runtime_value_with_uniform_directions():
    """spawn_speed 0 starts at rest; 3 m/s gives speeds uniform in [0, 3] in directions
    spread over the whole sphere, the same positions and headings, and no recompile."""
    env = PursuitEvasion(EnvConfig(obs_frame="world"))  # the observed velocity is the state's
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(5), 2048)
    _, rest = reset(keys, env.default_params())
    _, moving = reset(keys, env.default_params().replace(spawn_speed=jnp.float32(3.0)))
    assert reset._cache_size() == 1
    assert np.all(np.asarray(rest.drones.vel) == 0.0)
    np.testing.assert_array_equal(rest.drones.pos, moving.drones.pos)
    np.testing.assert_array_equal(rest.drones.quat, moving.drones.quat)
    v = np.asarray(moving.drones.vel).reshape(-1, 3)
    speed = np.linalg.norm(v, axis=-1)
    assert speed.max() <= 3.0 + 1e-5
    assert np.mean(speed) == pytest.approx(1.5, abs=0.05)  # uniform magnitude
    unit = v / speed[:, None]
    assert np.abs(unit.mean(axis=0)).max() < 0.05  # no preferred direction
    assert np.mean(unit[:, 2] > 0.5) == pytest.approx(0.25, abs=0.03)  # uniform cos(θ)
    # The drones' own velocities are what the observation shows.
    obs, _ = jax.vmap(env.reset, in_axes=(0, None))(
        keys[:4], env.default_params().replace(spawn_speed=jnp.float32(3.0))
    )
    sl = env.obs_layout["own_vel"]
    np.testing.assert_allclose(obs[:, :, sl], np.asarray(moving.drones.vel)[:4], atol=1e-6)


def test_pinned_starts_put_the_pursuer_at_a_wall_with_the_evader_close_in_view():
    """pinned_share 1 starts every pursuer 0.25–0.6 m from a side wall, facing in, drifting
    out at up to 0.5 m/s, with the evader 0.5–1.25 m off, in its cone, inside the arena and
    closing at up to 1.5 m/s; 0 gives exactly the default starts; 0.3 pins about 30 % of
    episodes and leaves the others as they were; and the share is a runtime value."""
    env = PursuitEvasion(EnvConfig())
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(7), 2048)
    share = lambda x: env.default_params().replace(pinned_share=jnp.float32(x))
    _, plain = reset(keys, env.default_params())
    _, none = reset(keys, share(0.0))
    _, pinned = reset(keys, share(1.0))
    _, some = reset(keys, share(0.3))
    assert reset._cache_size() == 1
    for leaf_a, leaf_b in zip(jax.tree.leaves(plain.drones), jax.tree.leaves(none.drones)):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    pos, vel = np.asarray(pinned.drones.pos), np.asarray(pinned.drones.vel)
    half = np.array(env.cfg.arena[:2]) / 2
    wall_gap = np.min(half - np.abs(pos[:, 0, :2]), axis=1)
    assert wall_gap.min() >= 0.25 - 1e-5 and wall_gap.max() <= 0.6 + 1e-5
    sep = np.linalg.norm(pos[:, 1] - pos[:, 0], axis=1)
    assert sep.min() >= 0.5 and sep.max() <= 1.25
    assert np.all(np.min(half - np.abs(pos[:, 1, :2]), axis=1) >= 0.25 - 1e-5)
    seen = np.asarray(
        jax.vmap(
            lambda s: env.sight(s.drones.pos, s.drones.quat, s.obstacles, env.nominal_half_angle)[2]
        )(pinned)
    )
    assert seen[:, 0, 0].all()
    nearest = np.argmin(half - np.abs(pos[:, 0, :2]), axis=1)
    out = np.sign(pos[np.arange(len(pos)), 0, nearest])
    toward = vel[np.arange(len(pos)), 0, nearest] * out
    assert toward.min() >= -1e-6 and np.linalg.norm(vel[:, 0], axis=1).max() <= 0.5 + 1e-5
    closing = np.sum(vel[:, 1] * (pos[:, 0] - pos[:, 1]), axis=1) / sep
    assert closing.min() >= -1e-5 and np.linalg.norm(vel[:, 1], axis=1).max() <= 1.5 + 1e-5
    moved = np.any(np.asarray(some.drones.pos) != np.asarray(plain.drones.pos), axis=(1, 2))
    assert moved.mean() == pytest.approx(0.3, abs=0.04)
    kept = ~moved
    np.testing.assert_array_equal(
        np.asarray(some.drones.quat)[kept], np.asarray(plain.drones.quat)[kept]
    )


def test_pinned_bearing_spreads_the_evader_beside_the_pursuer():
    """pinned_bearing 90 puts the pinned evader up to 90° off the pursuer's heading (outside
    its 45° cone in about half the starts), where the default 30 keeps it within 30°."""
    keys = jax.random.split(jax.random.PRNGKey(5), 2048)

    def bearings(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
        env = PursuitEvasion(cfg)
        params = env.default_params().replace(pinned_share=jnp.float32(1.0))
        _, s = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
        pos, yaw = np.asarray(s.drones.pos), np.asarray(Q.yaw(s.drones.quat[:, 0]))
        d = pos[:, 1, :2] - pos[:, 0, :2]
        off = np.degrees(np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - yaw))))
        half = np.array(cfg.arena[:2]) / 2
        inside = np.all(np.abs(pos[:, 1, :2]) < half - 0.25 - 1e-4, axis=1)  # not clipped
        return np.abs(off), inside

    narrow, inside_n = bearings(EnvConfig())
    wide, inside_w = bearings(EnvConfig(pinned_bearing=90.0))
    assert narrow[inside_n].max() <= 30.0 + 0.5
    assert wide[inside_w].max() <= 90.0 + 0.5 and wide[inside_w].max() > 80.0
    assert 0.35 < np.mean(wide[inside_w] > 45.0) < 0.65


def test_pinned_starts_in_a_larger_team_keep_clear_of_the_other_drones():
    """2 vs 1 at pinned_share 1: pursuer 0 and the evader are pinned unless that would bring
    them within the safety distance of pursuer 1, which stays where it spawned."""
    env = PursuitEvasion(EnvConfig(num_pursuers=2))
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(3), 1024)
    _, plain = reset(keys, env.default_params())
    _, pinned = reset(keys, env.default_params().replace(pinned_share=jnp.float32(1.0)))
    pos, before = np.asarray(pinned.drones.pos), np.asarray(plain.drones.pos)
    np.testing.assert_array_equal(pos[:, 1], before[:, 1])
    moved = np.any(pos[:, [0, 2]] != before[:, [0, 2]], axis=(1, 2))
    assert moved.mean() > 0.8
    gaps = np.linalg.norm(pos[moved][:, [0, 2]] - pos[moved][:, 1:2], axis=-1)
    assert gaps.min() >= env.cfg.safety_distance


def test_speed_cost_is_capped_and_crashing_never_pays():
    """A diverging drone pays w·cap per step; one horizon of the worst core costs no more
    than the terminal penalty, so a watched evader gains nothing by leaving the arena."""
    from agilepe.env.reward import speed_cost

    cfg = EnvConfig()
    r = cfg.reward
    fast = jnp.array([[100.0, 0.0, 0.0], [r.speed_limit + 0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])
    cost = np.asarray(speed_cost(cfg, jnp.float32(r.speed), fast))
    assert cost[0] == pytest.approx(-r.speed * r.speed_cap)
    assert cost[1] == pytest.approx(-r.speed * (math.exp(r.speed_sharpness * 0.5) - 1), rel=1e-5)
    assert cost[2] == 0.0
    gamma = 0.99
    assert r.out_of_bounds >= r.fov_dist / (1 - gamma)
    assert r.collision >= r.fov_dist / (1 - gamma)


def test_early_endings_forfeit_the_rest_of_the_episode(open_env):
    """In-FOV rate is over the full horizon: a crashed or captured evader counts as seen for
    the steps it did not play, a crashed pursuer leaves it unseen."""
    env = open_env
    horizon = env.cfg.episode_steps
    _, state = env.reset(jax.random.PRNGKey(7))
    # Pursuer at the origin facing +x; the evader 1 m ahead (seen), one step from the wall.
    ahead = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5]]
    evader_out = place(env, state, [[2.0, 0.0, 1.5], [3.2, 0.0, 1.5]])
    info = one_step(env, evader_out)[4]
    assert (
        bool(info["terminated"])
        and float(info["episode"]["in_fov_rate"]) >= (horizon - 1) / horizon - 1e-6
    )
    pursuer_out = place(env, state, [[-3.2, 0.0, 1.5], [0.0, 0.0, 1.5]])
    info = one_step(env, pursuer_out)[4]
    assert bool(info["terminated"]) and float(info["episode"]["in_fov_rate"]) <= 1 / horizon
    hit = place(env, state, [[0.0, 0.0, 1.5], [0.15, 0.0, 1.5]])
    info = one_step(env, hit)[4]
    assert (
        bool(info["episode"]["capture"])
        and float(info["episode"]["in_fov_rate"]) >= (horizon - 1) / horizon - 1e-6
    )
    calm = place(env, state, ahead)
    info = one_step(env, calm)[4]
    assert not bool(info["terminated"])


@pytest.fixture(scope="module")
def forfeit_env():
    from agilepe.env.config import RewardConfig

    return PursuitEvasion(EnvConfig(num_obstacles=0, reward=RewardConfig(alive=1.0, forfeit=1.0)))


def test_the_reward_scores_an_early_end_like_the_in_fov_rate(forfeit_env):
    """Alive and forfeit terms: the side that fails loses the rest of the episode, the other
    keeps it; with them a watched evader's crash is worth less than its worst continuation."""
    from agilepe.env.reward import unplayed_weight

    env = forfeit_env
    cfg = env.cfg
    _, state = env.reset(jax.random.PRNGKey(7))
    rest = float(unplayed_weight(cfg, jnp.float32(cfg.episode_steps - 1)))
    g = 1 - 1 / cfg.reward.forfeit_horizon
    assert rest == pytest.approx(sum(g**k for k in range(1, cfg.episode_steps)), rel=1e-4)
    evader_out = place(env, state, [[2.0, 0.0, 1.5], [3.2, 0.0, 1.5]])
    t = {k: np.asarray(v) for k, v in one_step(env, evader_out)[4]["reward_terms"].items()}
    np.testing.assert_allclose(t["alive"], [1.0 + rest, 1.0], rtol=1e-5)
    np.testing.assert_allclose(t["forfeit"], [rest, -rest], rtol=1e-5)
    # Staying is worth at least this step's core and alive bonus: its worst continuation,
    # watched at distance 0, earns alive − w_fov = 0 per step. Crashing is worth far less.
    crash = sum(float(v[1]) for v in t.values())
    stay = float(t["fov_dist"][1]) + 1.0
    assert crash < stay - rest - cfg.reward.out_of_bounds + 1e-3
    pursuer_out = place(env, state, [[-3.2, 0.0, 1.5], [0.0, 0.0, 1.5]])
    t = {k: np.asarray(v) for k, v in one_step(env, pursuer_out)[4]["reward_terms"].items()}
    np.testing.assert_allclose(t["alive"], [1.0, 1.0 + rest], rtol=1e-5)
    np.testing.assert_allclose(t["forfeit"], [0.0, 0.0], atol=1e-6)
    calm = place(env, state, [[-1.0, 0.0, 1.5], [1.0, 0.0, 1.5]])
    t = one_step(env, calm)[4]["reward_terms"]
    np.testing.assert_allclose(np.asarray(t["alive"]), [1.0, 1.0])
    np.testing.assert_allclose(np.asarray(t["forfeit"]), [0.0, 0.0])
    late = calm.replace(t=jnp.int32(cfg.episode_steps - 1))
    info = one_step(env, late)[4]
    assert bool(info["truncated"])
    np.testing.assert_allclose(np.asarray(info["reward_terms"]["alive"]), [1.0, 1.0])


def test_the_boundary_cost_looks_ahead_to_where_the_drone_could_stop():
    """At rest only the position counts; a dash at a wall is charged at its stopping point,
    p + v·(lag + |v|/(2·brake)), a flight away from it or along it is not."""
    from agilepe.env.reward import edge_cost

    cfg = EnvConfig()
    r = cfg.reward
    w = jnp.float32(1.0)
    centre = jnp.array([[0.0, 0.0, 1.5]])
    assert float(edge_cost(cfg, w, centre, jnp.zeros((1, 3)))[0]) == 0.0
    v = 4.0
    reach = v * (r.edge_lag + v / (2 * r.edge_brake))  # 2.2 m at the defaults
    at = 3.0 - reach - 0.5 * r.edge_margin  # predicted to stop half a margin from the +x wall
    toward = edge_cost(cfg, w, jnp.array([[at, 0.0, 1.5]]), jnp.array([[v, 0.0, 0.0]]))
    assert float(toward[0]) == pytest.approx(-0.25, rel=1e-4)
    away = edge_cost(cfg, w, jnp.array([[at, 0.0, 1.5]]), jnp.array([[-v, 0.0, 0.0]]))
    along = edge_cost(cfg, w, jnp.array([[at, 0.0, 1.5]]), jnp.array([[0.0, 1.0, 0.0]]))
    assert float(away[0]) == 0.0 and float(along[0]) == 0.0
    # Past the wall the depth keeps growing, up to one margin beyond it.
    fast = edge_cost(cfg, w, jnp.array([[0.0, 0.0, 1.5]]), jnp.array([[8.0, 0.0, 0.0]]))
    assert float(fast[0]) == pytest.approx(-4.0)
    plain = EnvConfig(reward=dataclasses.replace(r, edge_brake=0.0))
    assert float(edge_cost(plain, w, centre, jnp.array([[8.0, 0.0, 0.0]]))[0]) == 0.0
