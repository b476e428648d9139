"""Visibility on hand-made scenes, and its invariance under moving the whole scene."""

import math

import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agilepe.env.visibility import in_cone, segment_blocked, visible
from agilepe.sim import quaternion as Q

HALF = math.radians(45.0)
NO_CYL = jnp.zeros((0, 4))


def sees(target, quat=None, cyl=NO_CYL, pos=(0.0, 0.0, 1.0), half=HALF, rng=10.0):
    q = Q.identity() if quat is None else jnp.asarray(quat)
    return bool(
        visible(
            jnp.asarray(pos),
            q,
            jnp.asarray(target, jnp.float32),
            jnp.asarray(cyl, jnp.float32),
            half,
            rng,
        )
    )


def at_angle(deg, dist=3.0):
    a = math.radians(deg)
    return (dist * math.cos(a), dist * math.sin(a), 1.0)


def test_cone_and_range():
    assert sees((2.0, 0.0, 1.0))
    assert not sees((-2.0, 0.0, 1.0))  # behind
    assert sees(at_angle(44.0)) and not sees(at_angle(46.0))  # a degree inside / outside
    assert not sees((0.0, 0.0, 4.0))  # straight up is 90° off axis
    assert not sees((10.5, 0.0, 1.0)) and sees((9.5, 0.0, 1.0))  # range 10 m
    # The cone turns with the body: yawed 90°, +y is ahead.
    assert sees((0.0, 2.0, 1.0), quat=Q.from_euler(0.0, 0.0, math.pi / 2))
    # Half-angle π sees everything in range (the curriculum's widest setting).
    assert sees((-2.0, 0.0, 1.0), half=math.pi)


def test_cylinder_occlusion_in_3d():
    target = (3.0, 0.0, 1.0)
    assert not sees(target, cyl=[[1.5, 0.0, 0.2, 3.0]])  # on the sight line
    assert sees(target, cyl=[[1.5, 1.0, 0.2, 3.0]])  # beside it
    assert sees(target, cyl=[[1.5, 0.0, 0.2, 0.5]])  # below a level sight line
    # A rising sight line passes over the top of a short cylinder, not a tall one.
    rising = (3.0, 0.0, 2.0)
    assert sees(rising, cyl=[[1.5, 0.0, 0.2, 1.2]])
    assert not sees(rising, cyl=[[1.5, 0.0, 0.2, 1.6]])
    # Only cylinders between the two drones count: one behind the target does not block.
    assert sees(target, cyl=[[4.0, 0.0, 0.3, 3.0]])
    # Several cylinders: any one blocking is enough.
    assert not sees(target, cyl=[[1.5, 1.0, 0.2, 3.0], [2.0, 0.0, 0.2, 3.0]])


def test_vertical_sight_line():
    a = jnp.array([1.0, 1.0, 0.5])
    b = jnp.array([1.0, 1.0, 2.5])
    assert bool(segment_blocked(a, b, jnp.array([[1.0, 1.0, 0.3, 1.0]])))
    assert not bool(segment_blocked(a, b, jnp.array([[2.0, 1.0, 0.3, 1.0]])))


coord = st.floats(-3.0, 3.0, allow_nan=False)
height = st.floats(0.2, 2.8, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@given(
    obs=st.tuples(coord, coord, height),
    tgt=st.tuples(coord, coord, height),
    euler=st.tuples(angle, st.floats(-1.2, 1.2), angle),
    cyls=st.lists(st.tuples(coord, coord, st.floats(0.1, 0.6), st.floats(0.3, 3.0)), max_size=4),
    yaw=angle,
    shift=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
)
@settings(max_examples=150, deadline=None)
def test_yaw_and_translation_of_scene_keep_visibility(obs, tgt, euler, cyls, yaw, shift):
    """Cylinders stand on the floor, so the scene may turn about z and slide in x, y."""
    pos, target = jnp.array(obs), jnp.array(tgt)
    quat = Q.from_euler(*euler)
    cyl = jnp.array(cyls, jnp.float32).reshape(-1, 4)
    turn = Q.from_euler(0.0, 0.0, yaw)
    move = jnp.array([shift[0], shift[1], 0.0])

    def moved(p):
        return Q.rotate(turn, p) + move

    cyl2 = cyl.at[:, :2].set((jax_rot_xy(cyl[:, :2], yaw)) + move[:2]) if len(cyls) else cyl
    before = visible(pos, quat, target, cyl, HALF, 10.0)
    after = visible(moved(pos), Q.multiply(turn, quat), moved(target), cyl2, HALF, 10.0)
    # Points within float round-off of the cone surface may flip; skip those.
    d = target - pos
    fwd = Q.rotate(quat, jnp.array([1.0, 0.0, 0.0]))
    cos = float(jnp.dot(fwd, d) / jnp.maximum(jnp.linalg.norm(d), 1e-9))
    if abs(cos - math.cos(HALF)) > 1e-4 and all(
        abs(float(jnp.linalg.norm(_closest_xy(pos, target, c) - c[:2])) - float(c[2])) > 1e-4
        for c in cyl
    ):
        assert bool(before) == bool(after)


@given(
    obs=st.tuples(coord, coord, height),
    tgt=st.tuples(coord, coord, height),
    e1=st.tuples(angle, st.floats(-1.5, 1.5), angle),
    e2=st.tuples(angle, st.floats(-1.5, 1.5), angle),
)
@settings(max_examples=100, deadline=None)
def test_any_rotation_keeps_cone_visibility(obs, tgt, e1, e2):
    pos, target = jnp.array(obs), jnp.array(tgt)
    quat, turn = Q.from_euler(*e1), Q.from_euler(*e2)
    before = in_cone(pos, quat, target, HALF, 10.0)
    after = in_cone(Q.rotate(turn, pos), Q.multiply(turn, quat), Q.rotate(turn, target), HALF, 10.0)
    d = target - pos
    fwd = Q.rotate(quat, jnp.array([1.0, 0.0, 0.0]))
    cos = float(jnp.dot(fwd, d) / jnp.maximum(jnp.linalg.norm(d), 1e-9))
    if abs(cos - math.cos(HALF)) > 1e-4 and abs(float(jnp.linalg.norm(d)) - 10.0) > 1e-4:
        assert bool(before) == bool(after)


def jax_rot_xy(xy, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return jnp.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], -1)


def _closest_xy(a, b, c):
    """Closest point of segment a→b (xy) to a cylinder axis: to skip grazing cases."""
    d = np.asarray(b[:2] - a[:2])
    f = np.asarray(a[:2] - c[:2])
    t = np.clip(-np.dot(f, d) / max(np.dot(d, d), 1e-12), 0.0, 1.0)
    return jnp.asarray(np.asarray(a[:2]) + t * d)
