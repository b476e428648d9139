"""Configuration of the flight simulator: integration, command limits, actuator, randomization."""

from __future__ import annotations

import math
from dataclasses import dataclass

from agilepe.config import ConfigError, Validated, bounded, nested

G = 9.81


@dataclass(frozen=True)
class ActuatorConfig(Validated):
    """Nominal actuator response (the paper's ResponseTool): pure delay, then smoothing."""

    enabled: bool = True
    """Model the actuator; when false the applied command equals the commanded one at once."""
    thrust_delay: float = bounded(0.045, 0.0, 0.5)
    """Nominal thrust response delay τ_T (s), a sliding-window (pure) delay."""
    rate_delay: float = bounded(0.030, 0.0, 0.5)
    """Nominal body-rate response delay τ_ω (s)."""
    smoothing: float = bounded(0.0064, 0.0, 1.0)
    """First-order smoothing time constant λ (s) after the delay; 0 disables it."""
    channel_smoothing: tuple[float, ...] = bounded((), 0.0, 1.0)
    """Per-channel λ (s) [thrust, roll, pitch, yaw] in place of `smoothing`; empty (the
    default): every channel uses `smoothing`. `agilepe calibrate` fits and writes it."""
    thrust_gain: float = bounded(1.0, 0.1, 10.0)
    """Nominal thrust gain: applied thrust = gain × smoothed command (1: the deployment's
    hover-thrust map is exact). The per-episode bias and per-step noise multiply it."""
    rate_gain: tuple[float, float, float] = bounded((1.0, 1.0, 1.0), 0.1, 10.0)
    """Nominal body-rate gains (roll, pitch, yaw): the rate the vehicle flies per commanded
    rate; randomization multiplies them like the thrust gain."""
    rate_accel_limit: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), 0.0, 1.0e4)
    """Largest change (rad/s²) of the smoothed body rate per axis (roll, pitch, yaw): the
    vehicle's torque limit, weakest in yaw where only the rotors' drag turns it; 0: none.
    Part of the actuator model: off with it."""

    def check(self) -> None:
        """Cross-field rule: per-channel smoothing names all four channels or none."""
        if len(self.channel_smoothing) not in (0, 4):
            raise ConfigError(
                f"channel_smoothing = {list(self.channel_smoothing)!r} must hold 4 values "
                "[thrust, roll, pitch, yaw] or none"
            )

    @property
    def smoothing_per_channel(self) -> tuple[float, float, float, float]:
        """λ (s) of each channel [thrust, roll, pitch, yaw]."""
        if self.channel_smoothing:
            return tuple(self.channel_smoothing)  # type: ignore[return-value]
        return (self.smoothing,) * 4


@dataclass(frozen=True)
class RandomizationConfig(Validated):
    """Domain randomization ranges (uniform, symmetric around nominal), on two time scales.

    Per episode: a gain bias and a delay centre per channel (and mass, drag). Per control
    step: multiplicative gain noise, and a delay that walks around its centre. The paper gives
    one figure per channel ("±10 % thrust, ±30 % rates", delay jitter "±30 % / ±20 %"); it
    sets the in-episode parts, and the per-episode parts keep the same figures (ours), so
    the widest applied gain is (1 ± e_bias)(1 ± e_noise)."""

    enabled: bool = True
    """Sample per-episode parameters; when false every drone runs the nominal model."""
    thrust_gain_error: float = bounded(0.10, 0.0, 0.9)
    """Per-episode thrust gain bias: gain ∈ [1 − e, 1 + e], held for the episode."""
    rate_gain_error: float = bounded(0.30, 0.0, 0.9)
    """Per-episode body-rate gain bias, sampled per axis: gain ∈ [1 − e, 1 + e]."""
    thrust_gain_noise: float = bounded(0.10, 0.0, 0.9)
    """Per-step thrust noise (the paper's ±10 %): each control step's applied thrust is
    × (1 + n), n uniform in [−e, e], drawn afresh every step, on top of the bias."""
    rate_gain_noise: float = bounded(0.30, 0.0, 0.9)
    """Per-step body-rate noise (the paper's ±30 %), drawn per axis and per control step."""
    thrust_delay_jitter: float = bounded(0.30, 0.0, 0.9)
    """Relative per-episode jitter of the thrust delay's centre: c ∈ [τ(1 − j), τ(1 + j)]."""
    rate_delay_jitter: float = bounded(0.20, 0.0, 0.9)
    """Relative per-episode jitter of the body-rate delay's centre."""
    thrust_delay_fluctuation: float = bounded(0.30, 0.0, 0.9)
    """Relative range of the thrust delay's variation within an episode (the paper's "temporal
    latency fluctuation" ±30 %): a bounded random walk of ±1 sub-step per control step inside
    c ± f·τ."""
    rate_delay_fluctuation: float = bounded(0.20, 0.0, 0.9)
    """Relative range of the body-rate delay's variation within an episode (the paper's ±20 %)."""
    thrust_scale_error: float = bounded(0.10, 0.0, 0.5)
    """Thrust-to-weight (inverse mass) scale error: applied thrust × s, s ∈ [1 − e, 1 + e]."""
    drag_range: tuple[float, float] = bounded((0.0, 0.3), 0.0, 10.0)
    """Range of the linear drag coefficient D (1/s), sampled per world axis; nominal is 0."""

    rate_accel_limit_spread: float = bounded(1.0, 1.0, 100.0)
    """Per-episode spread of each body rate's torque limit (where `actuator.rate_accel_limit`
    sets one): the limit × f, f log-uniform in [1/spread, spread], held for the episode, so a
    policy meets both quick and sluggish axes; 1: the configured limit itself."""

    @property
    def spreads_limits(self) -> bool:
        """Whether each episode draws its own factor on the torque limits."""
        return self.enabled and self.rate_accel_limit_spread > 1.0

    def check(self) -> None:
        """Cross-field rule: the drag range is ordered."""
        if self.drag_range[0] > self.drag_range[1]:
            raise ConfigError(f"drag_range = {self.drag_range!r} must satisfy low <= high")


@dataclass(frozen=True)
class SimConfig(Validated):
    """Kinematic CTBR simulator: time steps, gravity, command limits, actuator, randomization."""

    control_dt: float = bounded(0.016, 1e-4, 1.0)
    """Control step Δt (s): one policy action per step (60 Hz in the paper)."""
    substeps: int = bounded(10, 1, 1000)
    """RK4 sub-steps per control step (dt = control_dt / substeps)."""
    gravity: float = bounded(G, 0.0, 100.0)
    """Gravitational acceleration g (m/s²), along world −z."""
    thrust_min: float = bounded(0.0, 0.0, 200.0)
    """Smallest mass-normalized collective thrust T_min (m/s²).

    0 is the bottom of PX4's normalized thrust command (SET_ATTITUDE_TARGET thrust ∈ [0, 1]);
    the motors' idle thrust on a real vehicle lies a little above it."""
    thrust_max: float = bounded(2.5 * G, 0.0, 200.0, lo_open=True)
    """Largest mass-normalized collective thrust T_max (m/s²).

    Our choice, not a PX4 parameter: it is the airframe's thrust-to-weight ratio (2.5 here, a
    conservative figure for an agile indoor quadrotor) times g. PX4 takes thrust normalized to
    full throttle; the deployment maps T onto it through the hover thrust (MPC_THR_HOVER)."""
    roll_rate_max: float = bounded(math.pi, 0.0, 10 * math.pi, lo_open=True)
    """Body roll-rate limit ω_x,max (rad/s): a = ±1 commands ±this.

    PX4's counterpart is MC_ROLLRATE_MAX, the limit its attitude controller puts on the roll
    rate it asks for (default 220°/s ≈ 3.84 rad/s, at most 1800°/s, this field's upper bound).
    Our π rad/s (180°/s) stays inside the stock default; whether a higher limit helps agile
    flight is for a measurement to decide."""
    pitch_rate_max: float = bounded(math.pi, 0.0, 10 * math.pi, lo_open=True)
    """Body pitch-rate limit ω_y,max (rad/s).

    PX4: MC_PITCHRATE_MAX (default 220°/s ≈ 3.84 rad/s); π rad/s for the same reason as roll."""
    yaw_rate_max: float = bounded(math.pi, 0.0, 10 * math.pi, lo_open=True)
    """Body yaw-rate limit ω_z,max (rad/s).

    PX4: MC_YAWRATE_MAX (default 200°/s ≈ 3.49 rad/s; yaw has the least control authority of
    the three axes); our π rad/s stays inside it."""
    actuator: ActuatorConfig = nested(ActuatorConfig)
    """Actuator response model."""
    randomization: RandomizationConfig = nested(RandomizationConfig)
    """Domain randomization ranges."""

    def check(self) -> None:
        """Cross-field rules: thrust limits are ordered; a limit spread has a limit to spread."""
        if self.thrust_min >= self.thrust_max:
            raise ConfigError(
                f"thrust_min = {self.thrust_min} must be below thrust_max = {self.thrust_max}"
            )
        spread = self.randomization.rate_accel_limit_spread
        if spread > 1.0 and not any(self.actuator.rate_accel_limit):
            raise ConfigError(
                f"randomization.rate_accel_limit_spread = {spread:g} spreads the torque limit, "
                "but actuator.rate_accel_limit is 0 on every axis (no limit): set a limit, "
                "e.g. [0, 0, 16], or the spread to 1"
            )

    @property
    def rate_max(self) -> tuple[float, float, float]:
        """Body-rate limits (roll, pitch, yaw) in rad/s, as one triple for the command map."""
        return (self.roll_rate_max, self.pitch_rate_max, self.yaw_rate_max)

    @property
    def sub_dt(self) -> float:
        """RK4 sub-step dt (s)."""
        return self.control_dt / self.substeps
