"""Calibration logs with known answers, flown by the project's own simulator.

A calibration flight's excitation (rate doublets per axis, thrust steps) goes through
`agilepe.sim` with chosen actuator parameters and its per-step gain noise; the applied
response per sub-step is what an ideal gyro and accelerometer read in the kinematic model
(body rates are applied directly, the specific force along body z is the applied thrust).
Sensor noise and timestamp jitter are added on top, and the sensors sample at their own
irregular times, so a fit sees what it would see in a PX4 log.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from agilepe import sim
from agilepe.calibrate.series import Recording, from_arrays
from agilepe.sim import quaternion as Q
from agilepe.sim import randomization
from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig
from agilepe.sim.maneuvers import excitation


@dataclass(frozen=True)
class TrueActuator:
    """Actuator parameters a synthetic log is flown with (the answers a fit must find)."""

    thrust_delay: float = 0.045
    """Thrust delay (s); rounded to whole sub-steps by the simulator."""
    rate_delay: float = 0.030
    """Body-rate delay (s), shared by the three axes as in the simulator."""
    smoothing: tuple[float, float, float, float] = (0.0064, 0.0064, 0.0064, 0.0064)
    """λ (s) per channel [thrust, roll, pitch, yaw]."""
    thrust_gain: float = 1.0
    rate_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rate_accel_limit: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Slew limit (rad/s², before the gain) per rate axis; 0: none."""
    thrust_noise: float = 0.10
    """Per-step multiplicative gain noise amplitude of thrust (the simulator's ±10 %)."""
    rate_noise: float = 0.30
    """Per-step multiplicative gain noise amplitude of the rates (the simulator's ±30 %)."""
    delay_fluctuation: float = 0.0
    """Relative in-episode delay walk of both delays (0: fixed delays)."""

    def sim_config(self, base: SimConfig | None = None) -> SimConfig:
        """The simulator config that flies these parameters (nothing else randomized)."""
        base = base or SimConfig()
        f = self.delay_fluctuation
        return SimConfig(
            control_dt=base.control_dt,
            substeps=base.substeps,
            gravity=base.gravity,
            actuator=ActuatorConfig(
                thrust_delay=self.thrust_delay,
                rate_delay=self.rate_delay,
                channel_smoothing=tuple(self.smoothing),
                thrust_gain=self.thrust_gain,
                rate_gain=tuple(self.rate_gain),
                rate_accel_limit=tuple(self.rate_accel_limit),
            ),
            randomization=RandomizationConfig(
                thrust_gain_error=0.0,
                rate_gain_error=0.0,
                thrust_gain_noise=self.thrust_noise,
                rate_gain_noise=self.rate_noise,
                thrust_delay_jitter=0.0,
                rate_delay_jitter=0.0,
                thrust_delay_fluctuation=f,
                rate_delay_fluctuation=f,
                thrust_scale_error=0.0,
                drag_range=(0.0, 0.0),
            ),
        )


@dataclass(frozen=True)
class Sensors:
    """How the synthetic log is recorded: sensor rates, noise, timestamp jitter."""

    rate_hz: float = 250.0
    """Mean gyro / accelerometer sample rate (samples fall on random sub-steps)."""
    gyro_noise: float = 0.05
    """Gyro noise std (rad/s)."""
    accel_noise: float = 0.5
    """Accelerometer noise std (m/s²)."""
    jitter: float = 0.0003
    """Timestamp jitter std (s) on every command and sample, clipped at ±0.45 sub-step."""
    gyro_bias: tuple[float, float, float] = (0.01, -0.02, 0.005)
    """Constant gyro bias (rad/s), FLU."""


PARAMETER_SETS: dict[str, TrueActuator] = {
    "paper": TrueActuator(),
    "slow": TrueActuator(
        thrust_delay=0.062,
        rate_delay=0.022,
        smoothing=(0.015, 0.005, 0.0055, 0.012),
        thrust_gain=0.9,
        rate_gain=(1.1, 0.95, 0.8),
    ),
    "fast": TrueActuator(
        thrust_delay=0.020,
        rate_delay=0.0125,
        smoothing=(0.003, 0.004, 0.004, 0.0075),
        thrust_gain=1.12,
        rate_gain=(0.85, 0.9, 1.2),
        thrust_noise=0.05,
        rate_noise=0.15,
    ),
    "torque": TrueActuator(
        rate_delay=0.025,
        smoothing=(0.0064, 0.008, 0.008, 0.005),
        rate_gain=(1.0, 0.95, 0.9),
        rate_accel_limit=(60.0, 45.0, 25.0),
    ),
}
"""Known actuators the tests and `benchmarks/calibrate_synthetic.py` recover: the paper's,
one slower and one faster with non-unit gains and per-channel λ, and one whose rates are
torque-limited (yaw strongly, as a small quadrotor's)."""


@functools.partial(jax.jit, static_argnames="cfg")
def _scan(state: sim.DroneState, commands: jax.Array, cfg: SimConfig):
    """The simulator over a command sequence (jitted once per config and length)."""

    def step(s, c):
        s2, applied = sim.applied_response(s, c[None, 0], c[None, 1:], cfg)
        return s2, (applied[:, 0], s.pos[0], s.quat[0])

    return jax.lax.scan(step, state, commands)


def fly(
    true: TrueActuator,
    commands: np.ndarray,
    base: SimConfig | None = None,
    seed: int = 0,
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fly `commands` (K, 4) through the simulator: applied [T, ω] per sub-step (K·n, 4),
    and position (K + 1, 3) and attitude (K + 1, 4) at every control step's start.

    `noise=False` turns the per-step gain noise off in the drawn parameters, not in the
    config, so both fly the same compiled program."""
    cfg = true.sim_config(base or SimConfig())
    params = randomization.sample(jax.random.PRNGKey(seed), cfg, (1,))
    if not noise:
        params = params.replace(
            thrust_noise=jnp.zeros_like(params.thrust_noise),
            rate_noise=jnp.zeros_like(params.rate_noise),
        )
    start = jnp.array([[0.0, 0.0, 1.5]])
    state = sim.reset(jax.random.PRNGKey(seed), cfg, start, Q.identity((1,)), params=params)
    last, (applied, pos, quat) = _scan(state, jnp.asarray(commands, jnp.float32), cfg)
    pos = np.concatenate([np.asarray(pos, np.float64), np.asarray(last.pos, np.float64)])
    quat = np.concatenate([np.asarray(quat, np.float64), np.asarray(last.quat, np.float64)])
    return np.asarray(applied, np.float64).reshape(-1, 4), pos, quat


@dataclass(frozen=True)
class SyntheticLog:
    """A synthetic flight: what was commanded and flown, and the log a reader would give."""

    recording: Recording
    commands: np.ndarray
    """Commands (K, 4) per control step, at times k·control_dt."""
    command_t: np.ndarray
    """Logged (jittered) command times (K,)."""
    applied: np.ndarray
    """Applied response (K·n, 4) per sub-step, noise-free sensor truth."""
    pos: np.ndarray
    quat: np.ndarray
    cfg: SimConfig


def synthetic_log(
    true: TrueActuator,
    duration: float = 30.0,
    sensors: Sensors | None = None,
    seed: int = 0,
    base: SimConfig | None = None,
    noise: bool = True,
) -> SyntheticLog:
    """A calibration log from the simulator with `true` parameters, as PX4 would record it."""
    sensors, base = sensors or Sensors(), base or SimConfig()
    rng = np.random.default_rng(seed + 1)
    cfg = true.sim_config(base)
    dt, n = cfg.sub_dt, cfg.substeps
    commands = excitation(duration, cfg.control_dt, seed, cfg.gravity)
    applied, pos, quat = fly(true, commands, base, seed, noise)
    lim = 0.45 * dt

    def jitter(size: int) -> np.ndarray:
        return np.clip(rng.normal(0.0, sensors.jitter, size), -lim, lim)

    k = len(commands)
    command_t = np.arange(k) * cfg.control_dt + jitter(k)
    # A sensor sample of sub-step i reads the value applied during it, near its middle.
    keep = np.nonzero(rng.random(k * n) < min(1.0, sensors.rate_hz * dt))[0]
    sample_t = (keep + 0.5) * dt + jitter(len(keep))
    rates = applied[keep, 1:] + np.asarray(sensors.gyro_bias)
    rates = rates + rng.normal(0.0, sensors.gyro_noise, rates.shape)
    thrust = applied[keep, 0] + rng.normal(0.0, sensors.accel_noise, len(keep))
    rec = from_arrays(
        f"synthetic ({duration:g} s, seed {seed})", command_t, commands, sample_t, rates, thrust
    )
    rec = replace(rec, notes=(f"{true}",))
    return SyntheticLog(rec, commands, command_t, applied, pos, quat, cfg)


def mocap_ticks(
    log: SyntheticLog, hover: float = 0.45, pose_noise: float = 1e-4, seed: int = 5
) -> list[dict]:
    """The flight as `agilepe deploy` would log it: one tick record per control step.

    Each control step's start state is a mocap frame (position noise `pose_noise` m,
    attitude noise about a quarter of it in rad), arriving 3 ± 0.5 ms later; the tick reads it
    0.5–2 ms after that and sends the command the simulator applied from the frame's time.
    """
    rng = np.random.default_rng(seed)
    dt, g = log.cfg.control_dt, log.cfg.gravity
    ticks = []
    for k, cmd in enumerate(log.commands):
        arrival = 100.0 + k * dt + 0.003 + rng.normal(0.0, 0.0005)
        age = float(rng.uniform(0.0005, 0.002))
        q = log.quat[k] + rng.normal(0.0, pose_noise / 4, 4)
        ticks.append({
            "t": arrival + age, "phase": "policy", "sent": "rates", "response": "NONE",
            "pos": log.pos[k] + rng.normal(0.0, pose_noise, 3), "quat": q / np.linalg.norm(q),
            "vel": np.zeros(3), "mocap_age": age, "ctbr": cmd,
            "thrust_px4": float(cmd[0] * hover / g), "events": [],
        })  # fmt: skip
    return ticks


def true_delay_steps(seconds: float, cfg: SimConfig) -> int:
    """The whole sub-steps the simulator resolves a delay to."""
    return int(round(seconds / cfg.sub_dt))


def relative_error(estimate: float, truth: float) -> float:
    """|estimate − truth| / |truth| (absolute error when the truth is 0)."""
    return abs(estimate - truth) / (abs(truth) if truth else 1.0)


__all__ = [
    "Sensors",
    "SyntheticLog",
    "TrueActuator",
    "excitation",
    "fly",
    "mocap_ticks",
    "relative_error",
    "synthetic_log",
    "true_delay_steps",
]
