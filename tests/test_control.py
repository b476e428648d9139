"""The geometric controller in the simulator: acceleration tracking, hover hold, delay robustness."""

import jax
import jax.numpy as jnp

from agilepe import sim
from agilepe.control import ControllerConfig, acceleration_to_ctbr, track
from agilepe.sim import quaternion as Q
from agilepe.sim.config import SimConfig

CTRL = ControllerConfig()


def fly(cfg, policy, steps, pos=(0.0, 0.0, 1.5), strength=0.0, seed=0, n=1):
    s = sim.reset(
        jax.random.PRNGKey(seed),
        cfg,
        jnp.broadcast_to(jnp.asarray(pos), (n, 3)),
        Q.identity((n,)),
        strength=strength,
    )

    @jax.jit
    def run(s):
        def body(s, _):
            s = sim.step(s, policy(s), cfg)
            return s, (s.pos, s.vel)

        return jax.lax.scan(body, s, None, length=steps)

    return run(s)


def test_tracks_constant_acceleration_within_10_percent():
    cfg = SimConfig()  # actuator on, nominal parameters (strength 0)
    target = jnp.array([1.5, -1.0, 0.5])

    def policy(s):
        t, w = acceleration_to_ctbr(
            s.quat, jnp.broadcast_to(target, s.pos.shape), jnp.zeros(s.pos.shape[0]), cfg, CTRL
        )
        return sim.ctbr_to_action(t, w, cfg)

    _, (pos, vel) = fly(cfg, policy, steps=70)
    k0, k1 = int(0.5 / cfg.control_dt), 69
    measured = (vel[k1, 0] - vel[k0, 0]) / ((k1 - k0) * cfg.control_dt)
    err = float(jnp.linalg.norm(measured - target) / jnp.linalg.norm(target))
    assert err < 0.10, (measured, target)


def test_holds_hover_setpoint_for_10s():
    """Started at the setpoint, nominal actuator: within 5 cm for 10 s."""
    cfg = SimConfig()
    ref = jnp.array([0.0, 0.0, 1.5])

    def policy(s):
        return track(s.pos, s.vel, s.quat, ref, jnp.zeros(3), jnp.zeros(s.pos.shape[0]), cfg, CTRL)

    _, (pos, _) = fly(cfg, policy, steps=int(10.0 / cfg.control_dt), pos=ref, n=4)
    assert float(jnp.max(jnp.linalg.norm(pos - ref, axis=-1))) < 0.05


def test_converges_from_an_offset_with_the_longest_delays():
    """With the largest delays jitter allows (τ_T 58.5 ms, τ_ω 36 ms), a 36 cm offset and a
    90° heading change settle within 2 cm: the delay does not destabilize the loop."""
    base = SimConfig()
    cfg = SimConfig(
        actuator=base.actuator.__class__(thrust_delay=0.0585, rate_delay=0.036),
        randomization=base.randomization.__class__(enabled=False),
    )
    ref = jnp.array([1.0, 1.0, 2.0])

    def policy(s):
        yaw = jnp.full(s.pos.shape[0], 1.57)
        return track(s.pos, s.vel, s.quat, ref, jnp.zeros(3), yaw, cfg, CTRL)

    _, (pos, vel) = fly(cfg, policy, steps=int(10.0 / cfg.control_dt), pos=(0.7, 1.2, 1.8), n=2)
    assert float(jnp.max(jnp.linalg.norm(pos[-60:] - ref, axis=-1))) < 0.02
    assert float(jnp.max(jnp.linalg.norm(vel, axis=-1))) < 3.0


def test_controller_respects_each_configured_limit():
    """Per-axis rate limits and the thrust limit come from the config, not from constants."""
    from agilepe.control.geometric import accelerate
    from agilepe.sim.commands import action_to_ctbr

    cfg = SimConfig(roll_rate_max=0.5, pitch_rate_max=0.8, yaw_rate_max=0.2, thrust_max=12.0)
    quat = Q.identity()
    accel = jnp.array([15.0, -15.0, 5.0])  # a hard diagonal tilt: roll and pitch errors ~0.8 rad
    thrust, rates = acceleration_to_ctbr(quat, accel, jnp.float32(3.0), cfg, CTRL)
    limits = jnp.asarray(cfg.rate_max)
    assert float(thrust) <= 12.0
    assert bool(jnp.all(jnp.abs(rates) <= limits + 1e-6))
    # Errors this large saturate every axis at its own limit.
    assert bool(jnp.allclose(jnp.abs(rates), limits, rtol=1e-6)), rates
    # A commanded yaw rate above the limit (the spinning script's) is held at it.
    a = accelerate(quat, accel, jnp.float32(0.0), cfg, CTRL, yaw_rate=jnp.float32(3.0))
    t, w = action_to_ctbr(a, cfg)
    assert abs(float(w[2]) - 0.2) < 1e-6 and float(t) <= 12.0 + 1e-5
    assert abs(float(w[0])) <= 0.5 + 1e-6 and abs(float(w[1])) <= 0.8 + 1e-6
