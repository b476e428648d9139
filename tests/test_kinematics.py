"""Flight dynamics against analytic solutions, RK4's order, quaternion norm, determinism."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe import sim
from agilepe.sim import quaternion as Q
from agilepe.sim.config import SimConfig


def fly_const(state, thrust, rates, cfg, steps):
    """Integrate `steps` control steps with constant applied inputs (jitted scan)."""

    @jax.jit
    def run(s):
        def body(s, _):
            s = sim.integrate(s, thrust, rates, cfg)
            return s, s

        return jax.lax.scan(body, s, None, length=steps)

    return run(state)


def at_rest(pos=(0.0, 0.0, 1.5), quat=None):
    return sim.KinematicState(
        pos=jnp.asarray(pos, jnp.float32),
        quat=Q.identity() if quat is None else jnp.asarray(quat, jnp.float32),
        vel=jnp.zeros(3, jnp.float32),
    )


def test_hover_holds_position_for_10s(nominal_cfg):
    steps = int(10.0 / nominal_cfg.control_dt)
    end, traj = fly_const(
        at_rest(), jnp.float32(nominal_cfg.gravity), jnp.zeros(3), nominal_cfg, steps
    )
    drift = np.max(np.linalg.norm(np.asarray(traj.pos) - np.array([0, 0, 1.5]), axis=-1))
    assert drift < 1e-4


def test_hover_through_full_pipeline_nominal():
    """With the actuator on but nominal parameters, a hover command also holds for 10 s."""
    cfg = SimConfig()
    s = sim.reset(
        jax.random.PRNGKey(0), cfg, jnp.array([0.0, 0.0, 1.5]), Q.identity(), strength=0.0
    )
    step = jax.jit(lambda s: sim.step_ctbr(s, jnp.float32(cfg.gravity), jnp.zeros(3), cfg))
    for _ in range(int(10.0 / cfg.control_dt)):
        s = step(s)
    assert float(jnp.linalg.norm(s.pos - jnp.array([0.0, 0.0, 1.5]))) < 1e-4


def test_free_fall_matches_half_g_t_squared(nominal_cfg):
    steps = 100
    _, traj = fly_const(at_rest((0, 0, 50.0)), jnp.float32(0.0), jnp.zeros(3), nominal_cfg, steps)
    t = np.arange(1, steps + 1) * nominal_cfg.control_dt
    expected = 50.0 - 0.5 * nominal_cfg.gravity * t**2
    np.testing.assert_allclose(np.asarray(traj.pos[:, 2]), expected, rtol=0, atol=2e-4)
    # float32 round-off of 1000 sub-step additions: ~1e-5 relative.
    np.testing.assert_allclose(
        np.asarray(traj.vel[:, 2]), -nominal_cfg.gravity * t, rtol=3e-5, atol=1e-4
    )
    np.testing.assert_allclose(np.asarray(traj.pos[:, :2]), 0.0, atol=1e-7)


def test_constant_yaw_rate_turns_heading(nominal_cfg):
    rate = 1.3
    steps = 50
    _, traj = fly_const(
        at_rest(), jnp.float32(nominal_cfg.gravity), jnp.array([0, 0, rate]), nominal_cfg, steps
    )
    yaw = np.unwrap(np.asarray(Q.yaw(traj.quat)))
    t = np.arange(1, steps + 1) * nominal_cfg.control_dt
    np.testing.assert_allclose(yaw, rate * t, atol=1e-5)
    # Yawing does not tilt the thrust: the drone keeps hovering.
    assert float(jnp.max(jnp.abs(traj.pos - jnp.array([0, 0, 1.5])))) < 1e-4


def test_constant_roll_rate_matches_analytic_attitude_and_velocity(nominal_cfg):
    w, g = 2.0, nominal_cfg.gravity
    steps = 60
    _, traj = fly_const(at_rest(), jnp.float32(g), jnp.array([w, 0, 0]), nominal_cfg, steps)
    t = np.arange(1, steps + 1) * nominal_cfg.control_dt
    q_expected = np.stack([np.cos(w * t / 2), np.sin(w * t / 2), 0 * t, 0 * t], -1)
    np.testing.assert_allclose(np.asarray(traj.quat), q_expected, atol=2e-6)
    # Body z = (0, −sin φ, cos φ): v_y = −g(1 − cos ωt)/ω, v_z = g(sin ωt/ω − t).
    vy = -g * (1 - np.cos(w * t)) / w
    vz = g * (np.sin(w * t) / w - t)
    np.testing.assert_allclose(np.asarray(traj.vel[:, 1]), vy, atol=5e-5)
    np.testing.assert_allclose(np.asarray(traj.vel[:, 2]), vz, atol=5e-5)


def _final_state_x64(substeps: int):
    cfg = SimConfig(control_dt=0.2, substeps=substeps)
    s = sim.KinematicState(
        pos=jnp.zeros(3, jnp.float64),
        quat=Q.from_euler(0.3, -0.2, 0.5).astype(jnp.float64),
        vel=jnp.zeros(3, jnp.float64),
    )
    end, _ = fly_const(s, jnp.float64(12.0), jnp.array([3.0, -2.0, 4.0], jnp.float64), cfg, 10)
    return end


def test_rk4_global_error_is_fourth_order():
    """Halving dt cuts the global error ~16×. In float64: the order is the scheme's, and
    float32 round-off (~1e-6) would blur the finest of these errors."""
    with jax.enable_x64(True):
        ref = _final_state_x64(800)
        errors = []
        for n in (2, 4, 8, 16):
            end = _final_state_x64(n)
            errors.append(
                sum(
                    float(jnp.linalg.norm(a - b))
                    for a, b in zip(jax.tree.leaves(end), jax.tree.leaves(ref))
                )
            )
    for coarse, fine in zip(errors, errors[1:]):
        assert 13.0 < coarse / fine < 19.0, errors


def test_closed_form_stages_equal_generic_rk4():
    """The fast sub-step is the same arithmetic method as four generic stage evaluations."""
    from agilepe.sim.kinematics import rk4_substep, rk4_substep_generic, split

    k = jax.random.split(jax.random.PRNGKey(0), 6)
    n = 256
    p = split(jax.random.normal(k[0], (n, 3)))
    q = split(Q.normalize(jax.random.normal(k[1], (n, 4))))
    v = split(3 * jax.random.normal(k[2], (n, 3)))
    thrust = jax.random.uniform(k[3], (n,), maxval=25.0)
    w = split(3 * jax.random.normal(k[4], (n, 3)))
    drag = split(jax.random.uniform(k[5], (n, 3)))
    for h in (0.0016, 0.05):
        fast = rk4_substep(p, q, v, thrust, w, h, 9.81, drag)
        ref = rk4_substep_generic(p, q, v, thrust, w, h, 9.81, drag)
        for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-6, atol=2e-6)


def test_quaternion_stays_unit_under_random_commands():
    cfg = SimConfig()
    n, steps = 64, 10_000
    s = sim.reset(jax.random.PRNGKey(1), cfg, jnp.zeros((n, 3)), Q.identity((n,)))

    @jax.jit
    def run(s, key):
        def body(s, k):
            s = sim.step(s, jax.random.uniform(k, (n, 4), minval=-1, maxval=1), cfg)
            return s, jnp.max(jnp.abs(jnp.linalg.norm(s.quat, axis=-1) - 1.0))

        return jax.lax.scan(body, s, jax.random.split(key, steps))

    s, dev = run(s, jax.random.PRNGKey(2))
    assert float(jnp.max(dev)) < 1e-6
    assert bool(jnp.all(jnp.isfinite(s.pos)))


def _random_flight(key, cfg, n, steps):
    k0, k1 = jax.random.split(key)
    s = sim.reset(k0, cfg, jnp.zeros((n, 3)), Q.identity((n,)))
    actions = jax.random.uniform(k1, (steps, n, 4), minval=-1, maxval=1)
    step = jax.jit(lambda s, a: sim.step(s, a, cfg))
    for a in actions:
        s = step(s, a)
    return s


def test_from_axes_inverts_the_rotation_matrix_near_every_half_turn():
    # Random attitudes, plus rotations within 1e-4 rad of 180° about each axis, where the
    # trace pivot of the textbook formula divides by nearly zero.
    q = Q.normalize(jax.random.normal(jax.random.PRNGKey(3), (4096, 4)))
    half = [Q.from_axis_angle(jnp.asarray(a), jnp.float32(math.pi - 1e-4)) for a in np.eye(3)]
    q = jnp.concatenate([q, jnp.stack(half)])
    rot = Q.to_matrix(q)
    back = np.asarray(Q.from_axes(rot[..., 0], rot[..., 2]))
    same_sign = np.where(np.asarray(q[:, :1]) < 0, -np.asarray(q), np.asarray(q))
    np.testing.assert_allclose(back, same_sign, atol=2e-6)
    assert (back[:, 0] >= 0).all()


def test_same_key_gives_identical_trajectories():
    cfg = SimConfig()
    a = _random_flight(jax.random.PRNGKey(7), cfg, 16, 50)
    b = _random_flight(jax.random.PRNGKey(7), cfg, 16, 50)
    c = _random_flight(jax.random.PRNGKey(8), cfg, 16, 50)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.pos), np.asarray(c.pos))


def test_vmap_over_1024_equals_loop_over_8():
    cfg = SimConfig()
    n, steps = 1024, 40
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (steps, n, 4), minval=-1, maxval=1)
    start = jax.random.uniform(jax.random.PRNGKey(5), (n, 3), minval=0.5, maxval=2.5)

    def one_drone(key, pos, acts):
        s = sim.reset(key, cfg, pos, Q.identity())
        s, _ = jax.lax.scan(lambda s, a: (sim.step(s, a, cfg), None), s, acts)
        return s

    batched = jax.jit(jax.vmap(one_drone, in_axes=(0, 0, 1)))(keys, start, actions)
    single = jax.jit(one_drone)
    for i in np.linspace(0, n - 1, 8).astype(int):
        s = single(keys[i], start[i], actions[:, i])
        for x, y in zip(
            jax.tree.leaves(s), jax.tree.leaves(jax.tree.map(lambda v, i=i: v[i], batched))
        ):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("substeps", [1, 3, 10])
def test_integrate_honours_substeps(substeps, nominal_cfg):
    """Free fall is exact for RK4 at any sub-step count."""
    cfg = SimConfig(
        substeps=substeps, actuator=nominal_cfg.actuator, randomization=nominal_cfg.randomization
    )
    end = sim.integrate(at_rest((0, 0, 10.0)), jnp.float32(0.0), jnp.zeros(3), cfg)
    assert math.isclose(
        float(end.pos[2]), 10.0 - 0.5 * cfg.gravity * cfg.control_dt**2, abs_tol=3e-6
    )  # float32 ulp at 10 m ≈ 1e-6
