"""Actuator response: delay, smoothing, gains, in-episode noise and delay walk; randomization."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe import sim
from agilepe.config import ConfigError
from agilepe.sim import actuator, randomization
from agilepe.sim import quaternion as Q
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


def test_per_channel_smoothing_and_nominal_gains():
    """`channel_smoothing` gives each channel its λ and the nominal gains scale what is applied
    (what `agilepe calibrate` writes); strength 0 keeps them, as the nominal vehicle."""
    lams, gains = (0.012, 0.004, 0.0064, 0.009), (0.9, 1.1, 1.0, 0.8)
    cfg = SimConfig(
        actuator=ActuatorConfig(channel_smoothing=lams, thrust_gain=gains[0], rate_gain=gains[1:])
    )
    t = (np.arange(20) + 1) * cfg.sub_dt
    for ch in (0, 1, 3):
        _, cmds, applied = step_response(cfg, ch)
        tau = cfg.actuator.thrust_delay if ch == 0 else cfg.actuator.rate_delay
        start = 5 * cfg.substeps + randomization.delay_substeps(tau, cfg)
        a0 = applied[start - 1, 0, ch]
        a1 = gains[ch] * cmds[-1, 0, ch]
        expected = a1 + (a0 - a1) * np.exp(-t / lams[ch])
        np.testing.assert_allclose(applied[start : start + 20, 0, ch], expected, rtol=1e-5)
    assert SimConfig().actuator.smoothing_per_channel == (0.0064,) * 4
    with pytest.raises(ConfigError, match="channel_smoothing"):
        ActuatorConfig(channel_smoothing=(0.01, 0.01, 0.01))


EPISODE_ONLY = RandomizationConfig(
    thrust_gain_noise=0.0,
    rate_gain_noise=0.0,
    thrust_delay_fluctuation=0.0,
    rate_delay_fluctuation=0.0,
)
"""Randomization with the per-episode draw alone (no in-episode noise or delay walk)."""


def test_each_drone_sees_its_own_sampled_delay_and_gain():
    cfg = SimConfig(randomization=EPISODE_ONLY)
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
    for a, b in zip(
        jax.tree.leaves(zero.replace(seed=0)), jax.tree.leaves(nominal.replace(seed=0))
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    half = randomization.sample(key, cfg, (5000,), strength=0.5)
    r = cfg.randomization
    err = r.rate_gain_error * 0.5
    assert float(jnp.max(jnp.abs(half.rate_gain - 1))) <= err + 1e-6
    assert float(jnp.max(jnp.abs(half.rate_gain - 1))) > 0.9 * err
    # The in-episode amplitudes scale too: noise linearly, the walk bound in whole sub-steps.
    np.testing.assert_allclose(np.asarray(half.thrust_noise), 0.5 * r.thrust_gain_noise)
    np.testing.assert_allclose(np.asarray(half.rate_noise), 0.5 * r.rate_gain_noise)
    walk = round(0.5 * r.thrust_delay_fluctuation * cfg.actuator.thrust_delay / cfg.sub_dt)
    assert np.all(np.asarray(half.thrust_walk) == walk)
    full = randomization.sample(key, cfg, (5000,), strength=1.0)
    assert len(np.unique(np.asarray(full.seed))) > 4990  # 32-bit seeds, nearly all distinct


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
        "thrust_noise",
        "rate_noise",
        "thrust_delay_walk_s",
        "rate_delay_walk_s",
    }
    np.testing.assert_allclose(
        np.asarray(d["thrust_delay_s"]), np.asarray(s.params.thrust_delay) * cfg.sub_dt
    )


# ----- in-episode noise and delay walk --------------------------------------------------


def run_commands(cfg, cmds, strength, seed=0):
    """Reset D drones, play commands (K, D, 4) physical [T, ω] in one scan; return the applied
    [T·s, ω] per sub-step (K, n, D, 4), the delays in effect (K, 2, D), the params."""
    d = cmds.shape[1]
    s = sim.reset(
        jax.random.PRNGKey(seed), cfg, jnp.zeros((d, 3)), Q.identity((d,)), strength=strength
    )

    def body(s, c):
        s, u = sim.applied_response(s, c[:, 0], c[:, 1:], cfg)
        return s, (u, jnp.stack(actuator.delays(s.actuator.walk, s.params, cfg)))

    _, (applied, delays) = jax.lax.scan(body, s, cmds)
    return applied, delays, s.params


_run = jax.jit(run_commands, static_argnums=0)


@pytest.mark.parametrize("strength", [1.0, 0.5])
def test_per_step_gain_noise_has_the_configured_range(strength):
    """Zero delays and no smoothing: applied = command × bias × (1 + noise) × scale, so the
    per-step factor is read exactly; it is uniform on [1 − s·e, 1 + s·e], fresh every step."""
    cfg = SimConfig(actuator=ActuatorConfig(thrust_delay=0.0, rate_delay=0.0, smoothing=0.0))
    r = cfg.randomization
    k, d = 200, 512
    cmds = jnp.broadcast_to(jnp.array([10.0, 1.0, -1.0, 1.0]), (k, d, 4))
    applied, _, p = _run(cfg, cmds, strength)
    applied = np.asarray(applied)
    # Held over each control step, like the command.
    assert np.all(applied == applied[:, :1])
    bias = np.concatenate(
        [np.asarray(p.thrust_gain * p.thrust_scale)[:, None], np.asarray(p.rate_gain)], -1
    )
    factor = applied[:, 0] / (np.asarray(cmds[0]) * bias)  # (K, D, 4)
    for ch, e in ((0, r.thrust_gain_noise), (1, r.rate_gain_noise), (3, r.rate_gain_noise)):
        x = factor[..., ch]
        a = strength * e
        assert x.min() >= 1 - a - 1e-5 and x.max() <= 1 + a + 1e-5, ch
        assert x.min() < 1 - 0.99 * a and x.max() > 1 + 0.99 * a, ch
        assert abs(x.mean() - 1.0) < 0.02 * a, ch
        assert abs(x.std() / (a / math.sqrt(3.0)) - 1.0) < 0.02, ch
        # Fresh every step: consecutive steps are uncorrelated.
        lag = np.corrcoef(x[1:].ravel(), x[:-1].ravel())[0, 1]
        assert abs(lag) < 0.03, (ch, lag)
    # The axes are drawn independently.
    assert abs(np.corrcoef(factor[..., 1].ravel(), factor[..., 2].ravel())[0, 1]) < 0.03


EXACT_GAINS = dict(
    thrust_gain_error=0.0,
    rate_gain_error=0.0,
    thrust_gain_noise=0.0,
    rate_gain_noise=0.0,
    thrust_scale_error=0.0,
)
"""Randomization fields that, at 0, leave every gain and the thrust scale nominal."""


def test_delay_walks_in_range_and_never_reorders_commands():
    """Each command carries its own index, so the applied value says which command the
    window read: the read index never goes back (no command applied twice or out of order),
    and it is exactly the one the recorded delay implies."""
    cfg = SimConfig(
        actuator=ActuatorConfig(smoothing=0.0), randomization=RandomizationConfig(**EXACT_GAINS)
    )
    r, n = cfg.randomization, cfg.substeps
    k, d = 400, 256
    idx = jnp.arange(k, dtype=jnp.float32)
    cmds = jnp.broadcast_to((idx + 1.0)[:, None, None], (k, d, 4))
    applied, delays, p = _run(cfg, cmds, 1.0)
    applied, delays = np.asarray(applied), np.asarray(delays)
    dmax = randomization.max_delay_substeps(cfg)
    start = dmax // n + 2  # from here on every read is an issued command
    for ch, (centre, bound) in enumerate(
        ((p.thrust_delay, p.thrust_walk), (p.rate_delay, p.rate_walk))
    ):
        centre, bound = np.asarray(centre), np.asarray(bound)
        assert np.all(bound == round(r.thrust_delay_fluctuation * 0.045 / cfg.sub_dt)) or ch
        dl = delays[:, ch]  # (K, D)
        assert np.all(dl >= np.maximum(centre - bound, 0)) and np.all(dl <= centre + bound)
        assert np.all(np.abs(np.diff(dl, axis=0)) <= 1)  # at most one sub-step per step
        assert np.mean(np.diff(dl, axis=0) != 0) > 0.5  # it does move
        # Started from and kept at its stationary law: uniform over centre ± bound.
        b = int(bound.max())
        freq = np.bincount((dl - centre).ravel() + b, minlength=2 * b + 1) / dl.size
        np.testing.assert_allclose(freq, 1.0 / (2 * b + 1), rtol=0.25)
        assert abs(np.mean(dl - centre)) < 0.1 * b
        # The command read at sub-step j of step t is floor((t·n + j − delay_t) / n).
        read = applied[:, :, :, 0 if ch == 0 else 1] - 1.0  # (K, n, D)
        t = np.arange(k)[:, None, None] * n + np.arange(n)[None, :, None]
        expected = np.floor((t - dl[:, None, :]) / n)
        np.testing.assert_array_equal(read[start:], expected[start:])
        flat = read.reshape(k * n, d)[start * n :]
        assert np.all(np.diff(flat, axis=0) >= 0)  # never back to an older command
        assert np.all(flat == np.round(flat))  # always one issued command, never a blend


def test_strength_zero_is_the_nominal_response_and_needs_no_recompile():
    key = jax.random.PRNGKey(3)
    k, d = 60, 16
    cmds = jnp.concatenate(
        [
            9.81 + 3.0 * jax.random.uniform(key, (k, d, 1), minval=-1, maxval=1),
            jax.random.uniform(jax.random.fold_in(key, 1), (k, d, 3), minval=-3, maxval=3),
        ],
        -1,
    )
    on = SimConfig()
    off = SimConfig(randomization=RandomizationConfig(enabled=False))
    run_on = jax.jit(lambda c, st: run_commands(on, c, st)[:2])
    a0, d0 = run_on(cmds, jnp.float32(0.0))
    a_off, d_off = jax.jit(lambda c: run_commands(off, c, 1.0)[:2])(cmds)
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a_off))
    np.testing.assert_array_equal(np.asarray(d0), np.asarray(d_off))
    # Another strength changes the response but not the compiled program.
    a1, _ = run_on(cmds, jnp.float32(1.0))
    assert run_on._cache_size() == 1
    assert np.max(np.abs(np.asarray(a1) - np.asarray(a0))) > 0.1


def test_rate_acceleration_limit_turns_a_step_into_a_ramp_of_that_slope():
    """A torque-limited axis: the applied rate climbs at the limit (rad/s²) until it meets the
    first-order response, then follows it; the unlimited axes are untouched."""
    limit = 8.0
    free = SimConfig(randomization=RandomizationConfig(enabled=False))
    cfg = SimConfig(
        actuator=ActuatorConfig(rate_accel_limit=(0.0, 0.0, limit)),
        randomization=RandomizationConfig(enabled=False),
    )
    for channel in (1, 3):
        _, cmds, applied = step_response(cfg, channel, steps=40)
        _, _, reference = step_response(free, channel, steps=40)
        if channel == 1:  # roll has no limit: bit for bit the unlimited model
            np.testing.assert_array_equal(applied, reference)
            continue
        d = randomization.delay_substeps(cfg.actuator.rate_delay, cfg)
        start = 5 * cfg.substeps + d
        ramp = applied[start : start + 40, 0, 3]
        # 1 rad/s at 8 rad/s² takes 125 ms: 64 ms in, the ramp is at half, the first-order
        # response all the way.
        expected = limit * cfg.sub_dt * (np.arange(40) + 1)
        np.testing.assert_allclose(ramp, expected, rtol=1e-5)
        assert reference[start + 39, 0, 3] > 0.99 and ramp[-1] < 0.6
        assert np.all(np.diff(applied[:, 0, 3]) <= limit * cfg.sub_dt * (1 + 1e-5))
        assert abs(applied[-1, 0, 3] - 1.0) < 1e-3  # it gets there in the end
        assert np.all(applied[:start, 0, 3] == 0.0)


def test_rate_acceleration_limit_is_validated():
    with pytest.raises(ConfigError, match="rate_accel_limit"):
        ActuatorConfig(rate_accel_limit=(0.0, 0.0, -1.0))


def test_rate_acceleration_limit_is_validated_against_its_spread():
    with pytest.raises(ConfigError, match="rate_accel_limit_spread"):
        SimConfig(randomization=RandomizationConfig(rate_accel_limit_spread=4.0))
    SimConfig(randomization=RandomizationConfig(rate_accel_limit_spread=1.0))  # the default


ONLY_THE_SPREAD = RandomizationConfig(
    **EXACT_GAINS,
    thrust_delay_jitter=0.0,
    rate_delay_jitter=0.0,
    thrust_delay_fluctuation=0.0,
    rate_delay_fluctuation=0.0,
    drag_range=(0.0, 0.0),
    rate_accel_limit_spread=4.0,
)


def test_limit_spread_is_log_uniform_per_axis_and_scales_with_strength():
    limited = ActuatorConfig(rate_accel_limit=(0.0, 0.0, 8.0))
    cfg = SimConfig(
        actuator=limited, randomization=RandomizationConfig(rate_accel_limit_spread=4.0)
    )
    key = jax.random.PRNGKey(3)
    p = randomization.sample(key, cfg, (20_000,))
    x = np.log(np.asarray(p.rate_accel_scale)) / math.log(4.0)  # uniform in [−1, 1]
    assert x.min() >= -1 - 1e-6 and x.max() <= 1 + 1e-6
    assert x.min() < -0.99 and x.max() > 0.99
    np.testing.assert_allclose(np.mean(x, 0), 0.0, atol=0.02)
    assert np.allclose(np.mean(x < 0.0, 0), 0.5, atol=0.02)
    assert abs(np.corrcoef(x[:, 0], x[:, 2])[0, 1]) < 0.03  # each axis its own draw
    assert abs(np.corrcoef(x[:, 2], np.asarray(p.rate_gain)[:, 2])[0, 1]) < 0.03
    lim = np.asarray(randomization.describe(p, cfg)["rate_accel_limit"])
    assert (
        np.all(lim[:, :2] == 0.0) and 2.0 - 1e-4 <= lim[:, 2].min() < lim[:, 2].max() <= 32.0 + 1e-3
    )
    half = randomization.sample(key, cfg, (20_000,), strength=0.5)
    np.testing.assert_allclose(
        np.log(np.asarray(half.rate_accel_scale)), 0.5 * x * math.log(4.0), atol=1e-5
    )
    zero = randomization.sample(key, cfg, (100,), strength=0.0)
    assert np.all(np.asarray(zero.rate_accel_scale) == 1.0)
    # Every earlier parameter of a key is what it was without the spread.
    before = randomization.sample(key, SimConfig(actuator=limited), (20_000,))
    assert np.all(np.asarray(before.rate_accel_scale) == 1.0)
    for a, b in zip(
        jax.tree.leaves(before.replace(rate_accel_scale=0)),
        jax.tree.leaves(p.replace(rate_accel_scale=0)),
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_each_drone_ramps_at_its_own_episodes_limit():
    limit = 8.0
    cfg = SimConfig(
        actuator=ActuatorConfig(rate_accel_limit=(0.0, 0.0, limit)), randomization=ONLY_THE_SPREAD
    )
    s, _, applied = step_response(cfg, 3, strength=1.0, n=6, steps=40)
    scale = np.asarray(s.params.rate_accel_scale)[:, 2]
    assert scale.max() / scale.min() > 1.5  # six drones, six limits
    d = randomization.delay_substeps(cfg.actuator.rate_delay, cfg)
    start = 5 * cfg.substeps + d
    # 10 sub-steps in, even the quickest limit (32 rad/s²) is still below the first-order
    # response (0.51 rad/s of 1): every drone is on its own ramp.
    ramp = applied[start : start + 10, :, 3]
    expected = limit * cfg.sub_dt * scale[None, :] * (np.arange(10) + 1)[:, None]
    np.testing.assert_allclose(ramp, expected, rtol=1e-4)
    # Roll has no limit to spread: it answers as the unlimited model does.
    _, _, roll = step_response(cfg, 1, strength=1.0, n=6, steps=40)
    free = SimConfig(
        randomization=dataclasses.replace(ONLY_THE_SPREAD, rate_accel_limit_spread=1.0)
    )
    _, _, roll_free = step_response(free, 1, strength=1.0, n=6, steps=40)
    np.testing.assert_array_equal(roll, roll_free)
