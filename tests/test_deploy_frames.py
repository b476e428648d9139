"""ENU/FLU ↔ NED/FRD conversions and the PX4 thrust map: round trips and known rotations."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agilepe.deploy import frames as F

finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
unit_quat = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda q: np.linalg.norm(q) > 1e-3)
    .map(lambda q: np.array(q) / np.linalg.norm(q))
)


def axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def same_rotation(a, b, atol=1e-12):
    return np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_world_and_body_vectors_round_trip(v):
    assert np.array_equal(F.ned_to_enu(F.enu_to_ned(v)), v)
    assert np.array_equal(F.frd_to_flu(F.flu_to_frd(v)), v)


@settings(max_examples=200, deadline=None)
@given(unit_quat)
def test_attitude_round_trip(q):
    back = F.quat_ned_frd_to_enu_flu(F.quat_enu_flu_to_ned_frd(q))
    assert np.allclose(back, q, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit_quat, vec3)
def test_attitude_conversion_agrees_with_vector_conversions(q, v_flu):
    """Rotating a body vector then converting equals converting both then rotating."""
    world_enu = F.quat_rotate(q, v_flu)
    q_ned = F.quat_enu_flu_to_ned_frd(q)
    world_ned = F.quat_rotate(q_ned, F.flu_to_frd(v_flu))
    assert np.allclose(world_ned, F.enu_to_ned(world_enu), atol=1e-9)


def test_known_points():
    # East 1, north 2, up 3 is north 2, east 1, down −3.
    assert np.array_equal(F.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    # A roll rate to the right (FLU +x) stays +x; a yaw to the left (FLU +z) is FRD −z.
    assert np.array_equal(F.flu_to_frd([0.5, 0.2, 1.0]), [0.5, -0.2, -1.0])


def test_level_attitudes():
    # Level, nose east (ENU identity) is, in PX4's frames, level with yaw +90° (nose east).
    q = F.quat_enu_flu_to_ned_frd(np.array([1.0, 0.0, 0.0, 0.0]))
    assert same_rotation(q, axis_angle([0, 0, 1], math.pi / 2))
    # Level, nose north (ENU yaw +90°) is NED identity.
    q = F.quat_enu_flu_to_ned_frd(axis_angle([0, 0, 1], math.pi / 2))
    assert same_rotation(q, np.array([1.0, 0.0, 0.0, 0.0]))
    # ENU yaw ψ is NED yaw π/2 − ψ.
    for psi in np.linspace(-3.0, 3.0, 13):
        q = F.quat_enu_flu_to_ned_frd(axis_angle([0, 0, 1], psi))
        assert same_rotation(q, axis_angle([0, 0, 1], float(F.yaw_enu_to_ned(psi))))


def test_tilt_keeps_its_sense():
    # Nose north, rolled right (right side down) by 0.5 rad: in FLU a positive rotation about
    # +x turns y (left) toward z (up), so the left side rises.
    q_enu = F.quat_multiply(axis_angle([0, 0, 1], math.pi / 2), axis_angle([1, 0, 0], 0.5))
    q_ned = F.quat_enu_flu_to_ned_frd(q_enu)
    # In FRD a positive rotation about +x turns y (right) toward z (down): the same right roll,
    # and with the nose north the NED attitude is that roll alone.
    assert same_rotation(q_ned, axis_angle([1, 0, 0], 0.5), atol=1e-12)
    # The body's thrust axis points up-and-east in ENU and up-and-east in NED (−z, +y).
    up_enu = F.quat_rotate(q_enu, [0.0, 0.0, 1.0])
    down_ned = F.quat_rotate(q_ned, [0.0, 0.0, 1.0])
    assert up_enu[0] > 0 and up_enu[2] > 0
    assert np.allclose(down_ned, -F.enu_to_ned(up_enu))


def test_batched_shapes():
    q = np.tile([1.0, 0.0, 0.0, 0.0], (5, 7, 1))
    assert F.quat_enu_flu_to_ned_frd(q).shape == (5, 7, 4)
    assert F.enu_to_ned(np.zeros((5, 3))).shape == (5, 3)


def test_canonical_sign():
    q = axis_angle([0, 0, 1], 3.0)
    assert F.canonical(-q)[0] >= 0
    assert np.array_equal(F.canonical(-q, reference=-q), -q)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 2.5 * 9.81), st.floats(0.05, 0.95))
def test_thrust_map(thrust, hover):
    t_norm = F.thrust_to_px4(thrust, hover, 9.81)
    if t_norm < 1.0:
        assert math.isclose(float(F.thrust_from_px4(t_norm, hover, 9.81)), thrust, abs_tol=1e-9)
    assert 0.0 <= t_norm <= 1.0


def test_thrust_hover_and_limits():
    assert F.thrust_to_px4(9.81, 0.42, 9.81) == pytest.approx(0.42)
    assert F.thrust_to_px4(0.0, 0.42, 9.81) == 0.0
    assert F.thrust_to_px4(1e3, 0.42, 9.81) == 1.0
    with pytest.raises(ValueError, match="hover_thrust"):
        F.thrust_to_px4(9.81, 1.2, 9.81)
