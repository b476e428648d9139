"""benchmarks/pressed.py counts what it says: live steps, close steps, close steps at a wall."""

import pytest

from agilepe.env import PursuitEvasion
from agilepe.env.config import EnvConfig
from agilepe.policies import resolve


@pytest.fixture
def pressed(benchmark):
    """benchmarks/pressed.py as a module."""
    return benchmark("pressed")


def test_two_hovering_drones_are_counted_by_the_thresholds(pressed):
    """Drones spawn at least 1.5 m apart and a pursuit script starting from rest closes at most
    a few centimetres in 0.16 s: nothing is within 1 m and nobody leaves; every live step is
    within 100 m, and with a 100 m wall band every close step is at a wall."""
    env = PursuitEvasion(EnvConfig(episode_steps=10, num_obstacles=0))
    pursuit, hover = resolve("scripted:pursuit"), resolve("scripted:hover")
    args = (env, pursuit, None, hover, None, 8, 0)
    tight = pressed.counts(*args, near=1.0, wall=0.4)
    assert tight["live"] == 8 * 10 and tight["near"] == 0 and tight["exits"] == 0
    wide = pressed.counts(*args, near=100.0, wall=100.0)
    assert wide["near"] == wide["near_wall"] == wide["live"] == 8 * 10
