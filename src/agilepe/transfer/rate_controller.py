"""A PX4-style body-rate controller and mixer, vectorized over drones (NumPy).

The cascade below the policy's CTBR command, as PX4 runs it in OFFBOARD with body-rate
setpoints (mc_rate_control, then the control allocator):

    gyro → low-pass (IMU_GYRO_CUTOFF) → rate ω;  d(gyro)/dt → low-pass (IMU_DGYRO_CUTOFF) → ω̇
    u = P·(ω_sp − ω) + I + FF·ω_sp − D·ω̇          normalized torque per axis
    I += (1 − (e/400°/s)²)₊ · K_I · e · dt         unless the mixer saturated that axis that way
    mixer: (collective, u) → rotor thrusts in [0, 1] of full thrust, roll and pitch before yaw

Normalized torque 1 on an axis is the torque of the mixer's full scale on it: the rotors that
act on the axis at 0 and full thrust (for the "+" Hummingbird, l·f_max in roll and pitch,
2·κ·f_max in yaw). Written from PX4's documented structure and parameters; the code is ours.
"""

from __future__ import annotations

import math

import numpy as np

from agilepe.transfer.params import AirframeConfig, RateControlConfig

_I_FACTOR_RATE = math.radians(400.0)
"""Rate error (rad/s) at which the integrator stops integrating (PX4's I-term factor)."""


class Butterworth2:
    """Second-order Butterworth low-pass (bilinear transform), one per channel of an array."""

    def __init__(self, cutoff: float, sample_rate: float, shape: tuple[int, ...]):
        if not 0.0 < cutoff < sample_rate / 2:
            raise ValueError(f"cutoff {cutoff} Hz must lie in (0, {sample_rate / 2:g}) Hz")
        k = math.tan(math.pi * cutoff / sample_rate)
        q = math.sqrt(2.0)
        norm = 1.0 / (1.0 + q * k + k * k)
        self.b = (k * k * norm, 2.0 * k * k * norm, k * k * norm)
        self.a = (2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm)
        self.z1 = np.zeros(shape)
        self.z2 = np.zeros(shape)

    def reset(self, value: np.ndarray) -> None:
        """Settle on a constant input (unit DC gain: the output equals it)."""
        v = np.asarray(value, np.float64)
        b0, b1, b2 = self.b
        a1, a2 = self.a
        # Transposed direct form II at rest: z2 = (b2 − a2) v, z1 = (b1 − a1) v + z2.
        self.z2 = (b2 - a2) * v
        self.z1 = (b1 - a1) * v + self.z2

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample (transposed direct form II)."""
        b0, b1, b2 = self.b
        a1, a2 = self.a
        y = b0 * x + self.z1
        self.z1 = b1 * x - a1 * y + self.z2
        self.z2 = b2 * x - a2 * y
        return y


class Mixer:
    """Control allocation of a quadrotor: (collective, normalized torques) → rotor thrusts."""

    def __init__(self, airframe: AirframeConfig):
        p, s, kappa = airframe.rotor_positions, airframe.spin, airframe.moment_constant
        # Torque (FLU, N m) per newton of each rotor: r × (0, 0, f) and the reaction torque.
        self.effectiveness = np.stack([p[:, 1], -p[:, 0], s * kappa])  # (3, 4)
        pinv = np.linalg.pinv(self.effectiveness)  # (4, 3): a torque's least-norm thrusts
        scale = 0.5 / np.max(np.abs(pinv), axis=0)  # full scale: rotors at 0 and 1
        self.columns = pinv * scale  # (4, 3) rotor thrust fraction per unit normalized torque
        self.torque_max = airframe.rotor_thrust_max * scale  # (3,) N m at normalized torque 1

    def __call__(
        self, collective: np.ndarray, torque: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotor thrust fractions (N, 4) in [0, 1] and the saturation flags (N, 3) (positive,
        negative) for collective (N,) in [0, 1] and normalized torques (N, 3).

        As PX4's allocator with airmode off (its default): roll and pitch first, scaled down
        when their spread exceeds the rotors' range or would push a rotor below 0 (the
        collective is never raised for them); an upper saturation lowers the collective; yaw
        last, scaled to the headroom left. An axis whose command was cut is flagged in the
        direction it was cut, so the rate controller stops integrating that way.
        """
        c = np.clip(collective, 0.0, 1.0)[:, None]
        rp = torque[:, :2] @ self.columns[:, :2].T  # (N, 4)
        yaw = torque[:, 2:3] * self.columns[:, 2][None]
        t = c + rp + yaw
        if t.min() >= 0.0 and t.max() <= 1.0:  # the common case: nothing saturates
            none = np.zeros(torque.shape, bool)
            return t, none, none
        lo = np.min(rp, axis=1, keepdims=True)
        hi = np.max(rp, axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            k_rp = np.minimum(1.0, np.where(hi - lo > 1.0, 1.0 / (hi - lo), 1.0))
            k_rp = np.minimum(k_rp, np.where(lo < 0.0, c / -lo, 1.0))
        c = np.minimum(c, 1.0 - k_rp * hi)
        t = c + k_rp * rp
        k_y = _fit(t, yaw)
        t = np.clip(t + k_y * yaw, 0.0, 1.0)
        cut = np.concatenate([np.repeat(k_rp, 2, axis=1), k_y], axis=1) < 1.0 - 1e-9
        return t, cut & (torque > 0), cut & (torque < 0)


def _fit(base: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Largest k ∈ [0, 1] (N, 1) with base + k·delta inside [0, 1] for every rotor."""
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(delta > 0, (1.0 - base) / delta, np.inf)
        down = np.where(delta < 0, -base / delta, np.inf)
    k = np.min(np.minimum(up, down), axis=1, keepdims=True)
    return np.clip(k, 0.0, 1.0)


class RateController:
    """PX4's rate loop for N drones: gyro filtering, PID with feed-forward, anti-windup."""

    def __init__(self, cfg: RateControlConfig, n: int, seed: int = 0):
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate
        self.p, self.i = np.asarray(cfg.p), np.asarray(cfg.i)
        self.d, self.ff = np.asarray(cfg.d), np.asarray(cfg.ff)
        self.limit = np.asarray(cfg.integrator_limit)
        self.gyro_lpf = Butterworth2(cfg.gyro_cutoff, cfg.rate, (n, 3))
        self.dgyro_lpf = Butterworth2(cfg.dgyro_cutoff, cfg.rate, (n, 3))
        self.rng = np.random.default_rng(seed)
        self.reset(np.zeros((n, 3)))

    def reset(self, omega: np.ndarray) -> None:
        """At rest on body rates `omega` (N, 3): filters settled, integrators empty."""
        omega = np.asarray(omega, np.float64)
        self.integral = np.zeros_like(omega)
        self.gyro_lpf.reset(omega)
        self.dgyro_lpf.reset(np.zeros_like(omega))
        self._last_gyro = omega.copy()
        self.rate = omega.copy()
        """The filtered body rate the last update used (N, 3)."""

    def update(
        self,
        rate_sp: np.ndarray,
        omega: np.ndarray,
        sat_pos: np.ndarray,
        sat_neg: np.ndarray,
    ) -> np.ndarray:
        """Normalized torques (N, 3) for setpoints (N, 3) and true body rates (N, 3), FLU;
        `sat_pos` / `sat_neg` are the mixer's flags from the previous update."""
        gyro = omega + self.cfg.gyro_noise * self.rng.standard_normal(omega.shape)
        self.rate = self.gyro_lpf(gyro)
        accel = self.dgyro_lpf((gyro - self._last_gyro) / self.dt)
        self._last_gyro = gyro
        err = rate_sp - self.rate
        torque = self.p * err + self.integral - self.d * accel + self.ff * rate_sp
        grow = np.where(sat_pos, np.minimum(err, 0.0), np.where(sat_neg, np.maximum(err, 0.0), err))
        factor = np.maximum(0.0, 1.0 - (grow / _I_FACTOR_RATE) ** 2)
        self.integral = np.clip(
            self.integral + factor * self.i * grow * self.dt, -self.limit, self.limit
        )
        return torque
