"""Actuator response: delay, smoothing, gains; randomization ranges."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe import sim
from agilepe.sim import quaternion as Q
from agilepe.sim import randomization
from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig
from agilepe.sim.maneuvers import response_delay, time_constant


def step_response(cfg, channel, strength=0.0, key=0, n=1, steps=20, onset=5):
    """Hover, then step one command channel at control step `onset`; applied per sub-step."""
    s = sim.reset(
        jax.random.PRNGKey(key), cfg, jnp.zeros((n, 3)), Q.identity((n,)), strength=strength
    )
    hover = cfg.gravity / (s.params.thrust_scale * s.params.thrust_gain)
    f = jax.jit(lambda s, c: sim.applied_response(s, c[:, 0], c[:, 1:], cfg))
    cmds, applied = [], []
    for k in range(steps):
        c = jnp.zeros((n, 4)).at[:, 0].set(hover)
        if k >= onset:
            c = c.at[:, 0].mul(1.2) if channel == 0 else c.at[:, channel].set(1.0)
        s, u = f(s, c)
        cmds.append(np.asarray(c))
        applied.append(np.asarray(u))
    return s, np.stack(cmds), np.concatenate(applied)


@pytest.mark.parametrize("channel,delay", [(0, 0.045), (1, 0.030), (3, 0.030)])
def test_step_shows_configured_delay(channel, delay):
    cfg = SimConfig()
    _, cmds, applied = step_response(cfg, channel)
    measured = response_delay(cmds[:, 0, channel], applied[:, 0, channel], cfg.substeps, cfg.sub_dt)
    assert abs(measured - delay) <= cfg.sub_dt + 1e-9


def test_step_shows_smoothing_time_constant():
    cfg = SimConfig()
    _, cmds, applied = step_response(cfg, 0)
    tau = time_constant(cmds[:, 0, 0], applied[:, 0, 0], cfg.substeps, cfg.sub_dt)
    assert abs(tau - cfg.actuator.smoothing) <= cfg.sub_dt
    # The response after the delay follows the exact first-order step response.
    d = randomization.delay_substeps(cfg.actuator.thrust_delay, cfg)
    start = 5 * cfg.substeps + d
    a0, a1 = applied[start - 1, 0, 0], 1.2 * applied[start - 1, 0, 0]
    t = (np.arange(20) + 1) * cfg.sub_dt
    expected = a1 + (a0 - a1) * np.exp(-t / cfg.actuator.smoothing)
    np.testing.assert_allclose(applied[start : start + 20, 0, 0], expected, rtol=1e-5)


def test_each_drone_sees_its_own_sampled_delay_and_gain():
    cfg = SimConfig()
    s, cmds, applied = step_response(cfg, 0, strength=1.0, key=4, n=16, steps=30)
    for i in range(16):
        measured = response_delay(cmds[:, i, 0], applied[:, i, 0], cfg.substeps, cfg.sub_dt)
        assert measured == pytest.approx(float(s.params.thrust_delay[i]) * cfg.sub_dt, abs=1e-9)
    # At steady state the applied thrust is command × gain × thrust scale.
    expected = cmds[-1, :, 0] * np.asarray(s.params.thrust_gain * s.params.thrust_scale)
    np.testing.assert_allclose(applied[-1, :, 0], expected, rtol=1e-5)


def test_actuator_off_applies_command_at_once():
    cfg = SimConfig(
        actuator=ActuatorConfig(enabled=False), randomization=RandomizationConfig(enabled=False)
    )
    _, cmds, applied = step_response(cfg, 1)
    per_step = applied.reshape(-1, cfg.substeps, 1, 4)
    np.testing.assert_allclose(per_step[:, :, 0, 1], np.repeat(cmds[:, 0, 1:2], cfg.substeps, 1))


def test_randomization_stays_inside_and_covers_ranges():
    cfg = SimConfig()
    r = cfg.randomization
    p = randomization.sample(jax.random.PRNGKey(0), cfg, (20_000,))

    def check(x, lo, hi, slack):
        x = np.asarray(x)
        assert x.min() >= lo - 1e-6 and x.max() <= hi + 1e-6
        assert x.min() <= lo + slack and x.max() >= hi - slack

    check(p.thrust_gain, 1 - r.thrust_gain_error, 1 + r.thrust_gain_error, 0.005)
    check(p.rate_gain, 1 - r.rate_gain_error, 1 + r.rate_gain_error, 0.005)
    check(p.thrust_scale, 1 - r.thrust_scale_error, 1 + r.thrust_scale_error, 0.005)
    check(p.drag, *r.drag_range, 0.005)
    for delay, tau, jitter in (
        (p.thrust_delay, cfg.actuator.thrust_delay, r.thrust_delay_jitter),
        (p.rate_delay, cfg.actuator.rate_delay, r.rate_delay_jitter),
    ):
        lo, hi = tau * (1 - jitter) / cfg.sub_dt, tau * (1 + jitter) / cfg.sub_dt
        check(delay, math.floor(lo), math.ceil(hi), 1)
        assert np.asarray(delay).dtype == np.int32


def test_strength_scales_ranges_and_zero_is_nominal():
    cfg = SimConfig()
    key = jax.random.PRNGKey(1)
    zero = randomization.sample(key, cfg, (1000,), strength=0.0)
    nominal = randomization.nominal(cfg, (1000,))
    for a, b in zip(jax.tree.leaves(zero), jax.tree.leaves(nominal)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    half = randomization.sample(key, cfg, (5000,), strength=0.5)
    err = cfg.randomization.rate_gain_error * 0.5
    assert float(jnp.max(jnp.abs(half.rate_gain - 1))) <= err + 1e-6
    assert float(jnp.max(jnp.abs(half.rate_gain - 1))) > 0.9 * err


def test_randomization_off_means_nominal():
    cfg = SimConfig(randomization=RandomizationConfig(enabled=False))
    p = randomization.sample(jax.random.PRNGKey(2), cfg, (10,))
    assert np.all(np.asarray(p.thrust_gain) == 1.0) and np.all(np.asarray(p.drag) == 0.0)


def test_sampled_values_are_visible_in_state():
    cfg = SimConfig()
    s = sim.reset(jax.random.PRNGKey(5), cfg, jnp.zeros((3, 3)), Q.identity((3,)))
    d = randomization.describe(s.params, cfg)
    assert set(d) >= {
        "thrust_scale",
        "drag",
        "thrust_gain",
        "rate_gain",
        "thrust_delay_s",
        "rate_delay_s",
    }
    np.testing.assert_allclose(
        np.asarray(d["thrust_delay_s"]), np.asarray(s.params.thrust_delay) * cfg.sub_dt
    )
