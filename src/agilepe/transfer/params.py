"""Parameters of the rotor-level plant: airframe, rotors, drag, rate controller, mocap.

The airframe is the AscTec Hummingbird as the RotorS simulator models it (ETH Zurich ASL,
`rotors_description/urdf/hummingbird.xacro`,
https://github.com/ethz-asl/rotors_simulator/blob/master/rotors_description/urdf/hummingbird.xacro;
RotorS takes its numbers from J. Wang et al., "Novel dynamic inversion architecture design for
quadrocopter control"): a 0.68 kg body plus four 9 g rotors on 0.17 m arms in the "+"
layout, rotor thrust k_f ω² with k_f = 8.54858e-6 N/(rad/s)², reaction torque 0.016 m × thrust,
first-order motors with τ_up 12.5 ms / τ_down 25 ms up to 838 rad/s, and rotor drag
8.06428e-5 N/(rad/s · m/s) (the in-plane force RotorS applies, −|ω| c v⊥ per rotor). That
is a small research quadrotor of the class the paper flew: 0.716 kg, 340 mm motor to motor,
thrust-to-weight 3.4, so the policies' 2.5 g command range fits inside its envelope.

What is ours (no source gives it): the quadratic body drag (½ ρ C_D A per body axis, an
order-of-magnitude estimate from RotorS's 0.10 × 0.12 m body box plus arms and rotor discs),
the rate-controller gains (PX4's structure and parameter names, tuned on this airframe's step
response: see README "Sim-to-sim transfer"), the command latency and the mocap noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agilepe.config import ConfigError, Validated, bounded, choice, nested


@dataclass(frozen=True)
class AirframeConfig(Validated):
    """Rigid body, rotors and drag of the plant (defaults: RotorS's AscTec Hummingbird)."""

    body_mass: float = bounded(0.68, 0.005, 50.0)
    """Mass of the body without rotors (kg); RotorS hummingbird `mass`."""
    rotor_mass: float = bounded(0.009, 0.0, 5.0)
    """Mass of one rotor (kg), a point mass at the rotor's position; RotorS `mass_rotor`."""
    body_inertia: tuple[float, float, float] = bounded((0.007, 0.007, 0.012), 1e-7, 10.0)
    """Principal inertia of the body (kg m², FLU axes), without rotors; RotorS `body_inertia`."""
    arm_length: float = bounded(0.17, 0.01, 2.0)
    """Distance from the centre to each rotor (m); RotorS `arm_length`."""
    layout: str = choice("plus", "plus", "x")
    """Rotor layout: `plus` (rotors on the body axes, the Hummingbird) or `x` (at ±45°)."""
    rotor_height: float = bounded(0.01, -0.5, 0.5)
    """Height of the rotor plane above the centre of mass (m); RotorS `rotor_offset_top`."""
    thrust_coefficient: float = bounded(8.54858e-6, 1e-12, 1.0)
    """k_f: rotor thrust = k_f ω² (N/(rad/s)²); RotorS `motor_constant`."""
    moment_constant: float = bounded(0.016, 0.0, 1.0)
    """Reaction torque per unit thrust (m): drag torque = this × k_f ω²; RotorS `moment_constant`."""
    motor_tau_up: float = bounded(0.0125, 1e-4, 1.0)
    """Time constant (s) of a rotor speeding up (first order on ω); RotorS `time_constant_up`."""
    motor_tau_down: float = bounded(0.025, 1e-4, 1.0)
    """Time constant (s) of a rotor slowing down; RotorS `time_constant_down`."""
    rotor_speed_max: float = bounded(838.0, 1.0, 1e5)
    """Largest rotor speed (rad/s); RotorS `max_rot_velocity`."""
    rotor_speed_idle: float = bounded(0.0, 0.0, 1e5)
    """Smallest rotor speed while armed (rad/s); 0 as in RotorS (PX4's idle is an ESC setting)."""
    rotor_drag: float = bounded(8.06428e-5, 0.0, 1.0)
    """In-plane rotor drag c: each rotor adds −|ω| c v⊥ (N), v⊥ the body velocity in the rotor
    plane; RotorS `rotor_drag_coefficient`. It is the linear drag (about 0.2 /s at hover)."""
    drag_area: tuple[float, float, float] = bounded((0.015, 0.015, 0.04), 0.0, 10.0)
    """C_D · A per body axis (m²) of the quadratic body drag −½ ρ C_D A |v| v. Ours: an
    order-of-magnitude estimate (RotorS models no body drag)."""
    air_density: float = bounded(1.2, 0.0, 2.0)
    """ρ (kg/m³)."""

    def check(self) -> None:
        """Cross-field rule: the idle speed lies below the top speed."""
        if self.rotor_speed_idle >= self.rotor_speed_max:
            raise ConfigError(
                f"rotor_speed_idle = {self.rotor_speed_idle} must be below "
                f"rotor_speed_max = {self.rotor_speed_max}"
            )

    @property
    def mass(self) -> float:
        """Total mass (kg): body plus rotors."""
        return self.body_mass + 4 * self.rotor_mass

    @property
    def rotor_positions(self) -> np.ndarray:
        """Rotor positions (4, 3) in the body frame (m), FLU: front, left, back, right for
        `plus` (RotorS's order); front-left, back-left, back-right, front-right for `x`."""
        a = self.arm_length
        angles = np.arange(4) * (math.pi / 2) + (0.0 if self.layout == "plus" else math.pi / 4)
        return np.stack([a * np.cos(angles), a * np.sin(angles), np.full(4, self.rotor_height)], -1)

    @property
    def spin(self) -> np.ndarray:
        """Sign of each rotor's reaction torque about body +z (4,): a rotor turning clockwise
        seen from above pushes the body counter-clockwise (+1). RotorS: front and back cw."""
        return np.array([1.0, -1.0, 1.0, -1.0])

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Principal inertia (kg m²) with the rotors as point masses (what RotorS builds)."""
        p = self.rotor_positions
        m = self.rotor_mass
        extra = (
            m * np.sum(p[:, 1] ** 2 + p[:, 2] ** 2),
            m * np.sum(p[:, 0] ** 2 + p[:, 2] ** 2),
            m * np.sum(p[:, 0] ** 2 + p[:, 1] ** 2),
        )
        return tuple(float(i + e) for i, e in zip(self.body_inertia, extra))

    @property
    def rotor_thrust_max(self) -> float:
        """Largest thrust of one rotor (N)."""
        return self.thrust_coefficient * self.rotor_speed_max**2

    @property
    def thrust_to_weight(self) -> float:
        """All rotors at full speed over the weight at g = 9.81 m/s²."""
        return 4 * self.rotor_thrust_max / (self.mass * 9.81)

    def hover_thrust(self, gravity: float = 9.81) -> float:
        """PX4-normalized collective thrust that hovers (MPC_THR_HOVER, calibrated)."""
        return self.mass * gravity / (4 * self.rotor_thrust_max)


@dataclass(frozen=True)
class RateControlConfig(Validated):
    """The PX4-style body-rate controller (mc_rate_control) and its gyro filtering.

    Structure and names as PX4's: torque = P·e + I∫e − D·ω̇ + FF·ω_sp per axis, in torque
    normalized to the mixer's full scale, the integral frozen on an axis the mixer saturates
    and shrunk at large errors, the gyro low-passed (IMU_GYRO_CUTOFF) and its derivative
    low-passed on its own (IMU_DGYRO_CUTOFF). PX4's defaults are roll/pitch P 0.15, I 0.2,
    D 0.003, FF 0, yaw P 0.2, I 0.1 (mc_rate_control_params.yaml); the defaults here are tuned
    on this airframe (its normalized torque is not a generic frame's), ours.
    """

    rate: float = bounded(500.0, 50.0, 10000.0)
    """Rate-loop frequency (Hz): PX4 runs it on every filtered gyro sample (IMU_GYRO_RATEMAX,
    400 Hz by default, up to 2 kHz on racers); a whole divisor of the physics rate."""
    p: tuple[float, float, float] = bounded((0.5, 0.5, 1.5), 0.0, 100.0)
    """P gains (roll, pitch, yaw): normalized torque per rad/s (MC_ROLLRATE_P, …)."""
    i: tuple[float, float, float] = bounded((0.2, 0.2, 0.3), 0.0, 100.0)
    """I gains (MC_ROLLRATE_I, …): normalized torque per rad."""
    d: tuple[float, float, float] = bounded((0.008, 0.008, 0.02), 0.0, 10.0)
    """D gains on the measured angular acceleration (MC_ROLLRATE_D, …): per rad/s²."""
    ff: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), 0.0, 100.0)
    """Feed-forward on the rate setpoint (MC_ROLLRATE_FF, …): per rad/s. 0, as PX4's default:
    this airframe has next to no rotational damping, so a rate feed-forward is a standing
    torque the integrator has to unwind (measured: FF 0.05 leaves the roll rate 9 % high
    0.6 s after a step); it pays on frames with large propellers, whose damping it cancels."""
    integrator_limit: tuple[float, float, float] = bounded((0.3, 0.3, 0.3), 0.0, 1.0)
    """Integrator limits in normalized torque (MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM)."""
    gyro_cutoff: float = bounded(30.0, 1.0, 1000.0)
    """Gyro low-pass cutoff (Hz), second-order Butterworth: IMU_GYRO_CUTOFF (30 Hz is PX4's
    older default; current PX4's is 40 Hz)."""
    dgyro_cutoff: float = bounded(30.0, 1.0, 1000.0)
    """Low-pass cutoff (Hz) of the angular acceleration the D term uses: IMU_DGYRO_CUTOFF (30 Hz
    is PX4's older default; current PX4's is 20 Hz)."""
    gyro_noise: float = bounded(0.002, 0.0, 1.0)
    """White gyro noise σ per sample (rad/s); ours: twice a current MEMS gyro's white noise at
    this sample rate (ICM-42688-P class, 2.8 m°/s/√Hz ≈ 1 mrad/s), for frame vibration. The
    motors' asymmetric time constants rectify it into a small thrust excess (about 0.2 % of
    hover at this level), which a closed loop takes out."""


@dataclass(frozen=True)
class MocapConfig(Validated):
    """The motion-capture system the plant's poses go through."""

    rate: float = bounded(120.0, 1.0, 1000.0)
    """Pose rate (Hz): the paper's mocap streams at 120 Hz."""
    position_noise: float = bounded(0.001, 0.0, 0.1)
    """White position noise σ per axis (m); ours, sub-millimetre to millimetre for a Vicon or
    OptiTrack system tracking a marker set of this size."""
    attitude_noise: float = bounded(0.005, 0.0, 0.5)
    """White attitude noise σ per axis (rad, a small rotation applied in the body frame)."""
    latency: float = bounded(0.004, 0.0, 0.2)
    """Seconds from a pose's sample time to its arrival at the runtime; ours (mocap systems
    quote a few ms end to end)."""


@dataclass(frozen=True)
class PlantConfig(Validated):
    """The whole rotor-level plant: physics step, airframe, rate controller, link, mocap."""

    physics_dt: float = bounded(0.002, 1e-4, 0.01)
    """MuJoCo time step (s), RK4; the motors and drag update every step."""
    command_latency: float = bounded(0.003, 0.0, 0.2)
    """Seconds from the runtime sending a setpoint to PX4 acting on it (MAVLink over serial and
    PX4's receiving thread); ours."""
    airframe: AirframeConfig = nested(AirframeConfig)
    """The airframe."""
    rate_control: RateControlConfig = nested(RateControlConfig)
    """The body-rate controller."""
    mocap: MocapConfig = nested(MocapConfig)
    """The motion capture."""

    def check(self) -> None:
        """Cross-field rule: the rate loop runs every whole number of physics steps."""
        ratio = 1.0 / (self.rate_control.rate * self.physics_dt)
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(
                f"rate_control.rate = {self.rate_control.rate} Hz must divide the physics rate "
                f"1 / physics_dt = {1.0 / self.physics_dt:g} Hz"
            )

    @property
    def control_every(self) -> int:
        """Physics steps per rate-loop update."""
        return round(1.0 / (self.rate_control.rate * self.physics_dt))
