"""benchmarks/exits.py on hand-made trajectories: which face, and whether the drone backed out."""

import numpy as np
import pytest

from agilepe.env import PursuitEvasion
from agilepe.env.config import EnvConfig


@pytest.fixture
def exits(benchmark):
    """benchmarks/exits.py as a module."""
    return benchmark("exits")


@pytest.mark.parametrize("yaw, behind", [(np.pi, True), (0.0, False)])
def test_a_pursuer_leaving_through_x_plus(exits, yaw, behind):
    """At x = +3 m moving +x at 0.3 m/s, the evader 1 m to its +y: facing −x it backed out
    (the wall behind, 0.3 m/s backwards, the evader 90° off its axis), facing +x it did not."""
    env = PursuitEvasion(EnvConfig())
    steps = 40
    pos = np.zeros((1, steps, 2, 3))
    pos[0, :, 0] = [3.0, 0.0, 1.5]
    pos[0, :, 1] = [3.0, 1.0, 1.5]
    vel = np.zeros_like(pos)
    vel[0, :, 0, 0] = 0.3
    quat = np.zeros((1, steps, 2, 4))
    quat[..., 0], quat[..., 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    result = {
        "trajectory": {"lengths": np.array([steps]), "pos": pos, "vel": vel, "quat": quat},
        "pursuer_oob": np.array([True]),
        "evader_oob": np.array([False]),
    }
    (row,) = exits.exits_of(env, result, "pursuer:x", "scripted:hover")
    assert row["face"] == "x+" and row["role"] == "pursuer"
    assert row["face_behind"] is behind
    assert row["backing_speed"] == pytest.approx(0.3 if behind else -0.3, abs=1e-6)
    assert row["opponent_off_axis_deg"] == pytest.approx(90.0, abs=1e-3)
    assert row["opponent_in_cone"] is False
    assert "backwards" in exits.summary([row], 1)
