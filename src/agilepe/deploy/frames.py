"""The one place where AgilePE's frames meet PX4's: ENU/FLU ↔ NED/FRD, thrust ↔ PX4 thrust.

AgilePE (and ROS) use a world frame x east, y north, z up (ENU) and a body frame x forward,
y left, z up (FLU). PX4 uses x north, y east, z down (NED) and x forward, y right, z down
(FRD). Both changes are 180° rotations, so every map here is its own inverse:

    world   v_ned = (v_e_y, v_e_x, −v_e_z)   a rotation by π about (1, 1, 0)/√2
    body    v_frd = (v_x, −v_y, −v_z)        a rotation by π about body x
    attitude q_ned_frd = q_ENU→NED ⊗ q_enu_flu ⊗ q_FRD→FLU

Quaternions are (w, x, y, z), body → world, Hamilton product, as in `agilepe.sim.quaternion`.
PX4's collective thrust is normalized to [0, 1]; this module maps it linearly to force through
the measured hover thrust: T_norm = hover · T / g. PX4's normalized thrust is proportional to
force only when its THR_MDL_FAC is fitted to the motors.
All functions take NumPy arrays with any leading batch dimensions and return float64.
"""

from __future__ import annotations

import math

import numpy as np

SQRT_HALF = math.sqrt(0.5)
Q_ENU_TO_NED = np.array([0.0, SQRT_HALF, SQRT_HALF, 0.0])
"""Rotation taking ENU coordinates to NED ones (π about the bisector of east and north)."""
Q_FLU_TO_FRD = np.array([0.0, 1.0, 0.0, 0.0])
"""Rotation between FLU and FRD body coordinates (π about body x; its own inverse)."""


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (…, 4) quaternions (w, x, y, z)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (…, 3) vectors from body to world coordinates by unit quaternions (…, 4)."""
    q, v = np.asarray(q, np.float64), np.asarray(v, np.float64)
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + q[..., :1] * t + np.cross(u, t)


def canonical(q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """q or −q (the same rotation): the one nearer `reference`, else the one with w ≥ 0.

    Policies see the quaternion itself, so a sign flip between two ticks would be a jump in
    the observation; a runtime keeps the sign continuous with the previous estimate.
    """
    q = np.asarray(q, np.float64)
    ref = np.array([1.0, 0.0, 0.0, 0.0]) if reference is None else np.asarray(reference)
    flip = np.sum(q * ref, axis=-1, keepdims=True) < 0.0
    return np.where(flip, -q, q)


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vectors (positions, velocities, accelerations) (…, 3): ENU → NED."""
    v = np.asarray(v, np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned
"""World vectors NED → ENU (the swap is its own inverse)."""


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vectors (body rates, body forces) (…, 3): FLU → FRD."""
    v = np.asarray(v, np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd
"""Body vectors FRD → FLU (its own inverse)."""


def quat_enu_flu_to_ned_frd(q: np.ndarray) -> np.ndarray:
    """Attitude (FLU body → ENU world) → (FRD body → NED world), (…, 4)."""
    return quat_multiply(quat_multiply(Q_ENU_TO_NED, q), Q_FLU_TO_FRD)


def quat_ned_frd_to_enu_flu(q: np.ndarray) -> np.ndarray:
    """Attitude (FRD body → NED world) → (FLU body → ENU world), (…, 4)."""
    # A π rotation A has A⁻¹ = −A, so A⁻¹ p B⁻¹ = A p B: the same product maps back.
    return quat_multiply(quat_multiply(Q_ENU_TO_NED, q), Q_FLU_TO_FRD)


def yaw_enu_to_ned(yaw: np.ndarray) -> np.ndarray:
    """Heading (rad): ENU yaw (from east, counter-clockwise) → NED yaw (from north, clockwise)."""
    return _wrap(math.pi / 2 - np.asarray(yaw, np.float64))


yaw_ned_to_enu = yaw_enu_to_ned
"""Heading NED → ENU (the same reflection)."""


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angle(s) into [−π, π)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def thrust_to_px4(thrust: np.ndarray, hover_thrust: float, gravity: float) -> np.ndarray:
    """Mass-normalized thrust T (m/s²) → PX4 normalized thrust in [0, 1] (clipped).

    `hover_thrust` is the normalized thrust that holds the vehicle in hover (measured on the
    vehicle: PX4's `hover_thrust_estimate.hover_thrust`): T = g maps to it, and the map is
    linear.
    """
    _check_hover(hover_thrust)
    return np.clip(np.asarray(thrust, np.float64) * (hover_thrust / gravity), 0.0, 1.0)


def thrust_from_px4(thrust_norm: np.ndarray, hover_thrust: float, gravity: float) -> np.ndarray:
    """PX4 normalized thrust → mass-normalized thrust T (m/s²), the inverse of the map above."""
    _check_hover(hover_thrust)
    return np.asarray(thrust_norm, np.float64) * (gravity / hover_thrust)


def _check_hover(hover_thrust: float) -> None:
    if not 0.0 < hover_thrust < 1.0:
        raise ValueError(f"hover_thrust = {hover_thrust} must lie in (0, 1)")
