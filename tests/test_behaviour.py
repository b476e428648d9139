"""Behaviour metrics on hand-made trajectories whose answers are known in closed form."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.eval import behaviour as B
from agilepe.eval.match import play
from agilepe.policies.scripted import resolve

DT = 0.016
FRONT = np.array([1.0, 0.0, 0.0, 0.0])  # identity: the camera looks along world +x


def yaw_quat(yaw):
    """(…, 4) quaternions of a pure yaw (rotation about world z)."""
    yaw = np.asarray(yaw, np.float64)
    return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=-1)


def still(T, at=(0.0, 0.0, 1.5)):
    """(pos, vel, quat) of a drone hovering at `at` facing +x for T steps."""
    return np.tile(at, (T, 1)), np.zeros((T, 3)), np.tile(FRONT, (T, 1))


def integrate(start, vel):
    """Positions at the end of each step of a drone flying `vel` (T, 3) from `start`."""
    return np.asarray(start, np.float64) + np.cumsum(vel * DT, axis=0)


def test_camera_axis_follows_the_quaternion():
    np.testing.assert_allclose(B.body_x(FRONT), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(B.body_x(yaw_quat(math.pi / 2)), [0, 1, 0], atol=1e-12)
    pitch_down = np.array([math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])  # +90° about y
    np.testing.assert_allclose(B.body_x(pitch_down), [0, 0, -1], atol=1e-12)


def test_rear_hemisphere_time_is_k_steps_behind():
    T, k = 200, 47
    p_pos, p_vel, p_quat = still(T)
    e_pos = np.tile([2.0, 0.3, 1.5], (T, 1))
    e_pos[30 : 30 + k, 0] = -2.0  # placed exactly behind the pursuer for k steps
    m = B.episode_metrics(p_pos, p_vel, p_quat, e_pos, np.zeros((T, 3)), np.ones(T), DT)
    assert m["rear_time_s"] == pytest.approx(k * DT)
    assert m["rear_fraction"] == pytest.approx(k / T)
    # The same geometry seen by a pursuer turned around: every other step is behind it.
    turned = B.rear_hemisphere(p_pos, yaw_quat(np.full(T, math.pi)), e_pos)
    assert turned.sum() == T - k


def test_dash_into_the_rear_then_wait():
    """Hover in front for 40 steps, dash at 2 m/s along −x for 40 steps (crossing behind the
    pursuer at step 71), then stop: dash speed 2, ratio 2 / mean speed 0.4 = 5."""
    T = 200
    vel = np.zeros((T, 3))
    vel[40:80, 0] = -2.0
    e_pos = integrate([1.0, 1.0, 1.5], vel)
    p_pos, p_vel, p_quat = still(T)
    rear = B.rear_hemisphere(p_pos, p_quat, e_pos)
    assert not rear[70] and rear[71:].all()  # x_71 = 1 − 0.032·32 < 0 < x_70
    entries = B.rear_entries(rear, vel, DT)
    np.testing.assert_allclose(entries["dash_speed"], [2.0])
    np.testing.assert_allclose(entries["dash_ratio"], [5.0])
    # Wait window [71, 102): 9 steps still at 2 m/s, 22 at rest.
    np.testing.assert_allclose(entries["wait_ratio"], [9 / 31])
    np.testing.assert_allclose(entries["duration"], [(T - 71) * DT])
    # A spell that starts at step 0, or one shorter than min_rear_spell, is no entry.
    assert B.rear_entries(np.ones(T, bool), vel, DT)["dash_ratio"].size == 0
    blip = np.zeros(T, bool)
    blip[50:60] = True  # 0.16 s < 0.25 s
    assert B.rear_entries(blip, vel, DT)["dash_ratio"].size == 0


def test_standoff_distance_mean_and_spread():
    T = 100
    p_pos, p_vel, p_quat = still(T)
    e_pos = p_pos + np.where(np.arange(T) % 2 == 0, 1.0, 3.0)[:, None] * [1.0, 0.0, 0.0]
    m = B.episode_metrics(p_pos, p_vel, p_quat, e_pos, np.zeros((T, 3)), np.ones(T), DT)
    assert m["distance_mean"] == pytest.approx(2.0)
    assert m["distance_std"] == pytest.approx(1.0)
    assert m["distance_cv"] == pytest.approx(0.5)


def orbit(T, radius, rate, centre=(0.0, 0.0, 1.5), phase=0.0):
    """(pos, vel) of a circle about `centre` at angular rate `rate` (rad/s, + is CCW)."""
    a = phase + rate * DT * np.arange(1, T + 1)
    pos = np.asarray(centre) + radius * np.stack([np.cos(a), np.sin(a), 0 * a], -1)
    vel = radius * rate * np.stack([-np.sin(a), np.cos(a), 0 * a], -1)
    return pos, vel


def test_line_of_sight_rate_of_a_circle_is_its_angular_rate():
    T = 300
    p_pos, p_vel, _ = still(T)
    e_pos, e_vel = orbit(T, 2.0, 1.5)
    np.testing.assert_allclose(B.los_rate(p_pos, p_vel, e_pos, e_vel), 1.5, rtol=1e-12)
    # A pursuer flying the same velocity sees a fixed LOS; a purely radial approach too.
    np.testing.assert_allclose(B.los_rate(p_pos, e_vel, e_pos, e_vel), 0.0, atol=1e-12)
    radial = np.tile([1.0, 0.0, 0.0], (T, 1))
    line = integrate([2.0, 0.0, 1.5], radial)
    np.testing.assert_allclose(B.los_rate(p_pos, p_vel, line, radial), 0.0, atol=1e-12)


def test_circling_counts_full_turns_about_the_pursuer():
    rate = 2.0
    turns = lambda n: int(round(n * 2 * math.pi / rate / DT))
    p_pos = still(turns(2.5))[0]
    assert B.circlings(p_pos, orbit(turns(2.5), 1.5, rate)[0]) == 2
    assert B.circlings(still(turns(1.2))[0], orbit(turns(1.2), 1.5, -rate)[0]) == 1  # clockwise
    # Swinging ±135° back and forth for a long time never makes a full turn.
    t = np.arange(2000) * DT
    swing = 0.75 * math.pi * np.sin(t)
    e_pos = np.stack([np.cos(swing), np.sin(swing), np.full_like(t, 1.5)], -1)
    assert B.circlings(still(2000)[0], e_pos) == 0


def test_dodges_are_short_stays_in_the_cone():
    vis = np.concatenate(
        [
            np.ones(5),  # seen from step 0: no entry
            np.zeros(10),
            np.ones(20),  # 0.32 s, entered and left: a dodge
            np.zeros(10),
            np.ones(40),  # 0.64 s: too long for a dodge
            np.zeros(5),
            np.ones(31),  # 0.496 s ≤ 0.5 s: a dodge
            np.zeros(5),
            np.ones(32),  # 0.512 s: not
            np.zeros(5),
            np.ones(10),  # still in view when the episode ends: not a dodge
        ]
    ).astype(bool)
    assert B.dodges(vis, DT) == (2, 5)


def test_reversals_of_a_square_wave():
    half = 60  # 0.96 s per leg, 6 legs: 5 reversals
    vx = np.tile(np.repeat([1.0, -1.0], half), 3)
    vel = np.stack([vx, 0.2 * np.ones_like(vx), np.zeros_like(vx)], -1)
    assert B.reversals(vel, DT) == 5
    assert B.reversals(np.tile([1.0, 0.0, 0.0], (300, 1)), DT) == 0
    # A right-angle turn is below the 120° threshold; one too slow to have a direction too.
    corner = np.concatenate([np.tile([1.0, 0, 0], (100, 1)), np.tile([0, 1.0, 0], (100, 1))])
    assert B.reversals(corner, DT) == 0
    assert B.reversals(0.1 * vel, DT) == 0


def test_lateral_oscillation_frequency_of_a_sinusoid():
    T, f, amp = 1250, 1.5, 0.2  # 20 s: exactly 30 periods, spectral bin 30 of 0.05 Hz
    t = DT * np.arange(1, T + 1)
    e_pos = np.stack([np.full(T, 3.0), amp * np.sin(2 * math.pi * f * t), np.full(T, 1.5)], -1)
    e_vel = np.zeros((T, 3))
    e_vel[:, 1] = amp * 2 * math.pi * f * np.cos(2 * math.pi * f * t)
    p_pos, p_vel, _ = still(T)
    lateral = B.lateral_velocity(p_pos, e_pos, e_vel)
    # The LOS stays within 4° of +x: the lateral velocity is the y velocity, +y to the left.
    np.testing.assert_allclose(lateral, e_vel[:, 1], rtol=0.01, atol=1e-3)
    freq, power = B.oscillation(lateral, DT)
    assert freq == pytest.approx(1.5)
    assert power > 0.95
    noise = np.random.default_rng(0).normal(size=T)
    assert B.oscillation(noise, DT)[1] < 0.1
    assert all(math.isnan(x) for x in B.oscillation(np.zeros(T), DT))


def test_summary_weighs_episodes_by_duration_and_pools_events():
    a = {"duration_s": 10.0, "dodges": 2, "dash_ratio": [1.0, 3.0], "los_rate": 1.0}
    b = {"duration_s": 30.0, "dodges": 6, "dash_ratio": [2.0], "los_rate": math.nan}
    c = {"duration_s": 30.0, "dodges": 0, "dash_ratio": [], "los_rate": 3.0}
    s = B.summarize([a, b, c])
    assert s["dodges_per_s"] == pytest.approx(8 / 70)
    assert s["dodges"] == pytest.approx((2 * 10 + 6 * 30) / 70)
    assert s["dash_ratio"] == pytest.approx(2.0)  # median of 1, 3, 2
    assert s["los_rate"] == pytest.approx((1 * 10 + 3 * 30) / 40)  # NaN left out
    assert s["duration_s"] == pytest.approx(70 / 3)
    assert math.isnan(B.summarize([{"duration_s": 1.0, "dash_ratio": []}])["dash_ratio"])


def test_median_episode_rule():
    assert B.median_episode([0.3, 0.9, 0.1, 0.5]) == 0  # lower middle of 0.1 0.3 0.5 0.9
    assert B.median_episode([0.2, 0.8, 0.5]) == 2
    assert B.median_episode([0.5, 0.5, 0.5]) == 1
    with pytest.raises(ValueError):
        B.median_episode([])


def test_occlusion_hides_an_evader_in_the_cone():
    p_pos, _, p_quat = still(3)
    e_pos = np.tile([3.0, 0.0, 1.5], (3, 1))
    wall = np.array([[1.5, 0.0, 0.3, 3.0], [0.0, 0.0, 0.0, 0.0]])  # the second is padding
    assert B.visibility(p_pos, p_quat, e_pos, math.radians(45), 10.0).all()
    assert not B.visibility(p_pos, p_quat, e_pos, math.radians(45), 10.0, wall).any()
    low = wall.copy()
    low[0, 3] = 1.0  # the sight line at z = 1.5 passes over it
    assert B.visibility(p_pos, p_quat, e_pos, math.radians(45), 10.0, low).all()


@pytest.fixture(scope="module")
def recorded():
    env = PursuitEvasion(EnvConfig(episode_steps=150))
    r = play(
        env, resolve("scripted:pn"), resolve("scripted:weave"), jax.random.PRNGKey(3), 4, record=4
    )
    return env, r


def test_visibility_from_the_recording_matches_the_env(recorded):
    env, r = recorded
    out = B.match_behaviour(r, env)
    full = r["length"] == env.cfg.episode_steps
    assert full.any()
    for e in np.flatnonzero(full):
        # The env counts the same cone test in float32: allow one step at the cone's edge.
        assert abs(out["visible"][e].mean() - r["in_fov_rate"][e]) <= 1.0 / env.cfg.episode_steps
    s = out["summary"]
    assert s["episodes"] == 4 and s["in_fov_rate"] == pytest.approx(r["in_fov_rate"].mean())
    assert s["out_of_bounds"] == pytest.approx(r["out_of_bounds"].mean())
    assert s["duration_s"] == pytest.approx(r["length"].mean() * env.cfg.sim.control_dt)
    assert 0.2 < s["distance_mean"] < 8.0 and s["los_rate"] >= 0.0
    assert all(len(v) == n for v, n in zip(out["visible"], r["trajectory"]["lengths"]))
