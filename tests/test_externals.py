"""The outside opponents of benchmarks/generalization.py do what their docstrings say."""

import jax
import numpy as np
import pytest

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.env.observation import heading
from agilepe.eval.match import play
from agilepe.policies.scripted import ScriptedPolicy, resolve

ENV = PursuitEvasion(EnvConfig())


@pytest.fixture
def gen(benchmark):
    """benchmarks/generalization.py as a module."""
    return benchmark("generalization")


def test_bob_climbs_and_dives_inside_the_arena(gen):
    """Against `pn`, `external:bob` swings through more than 0.9 m of the safe box's 1.4 m
    of height within 4 s and never leaves; `flee` keeps near its cruise height (can fail)."""
    bob = next(e for e in gen.EXTERNAL_EVADERS if e.name == "bob")
    t = int(4.0 / ENV.cfg.sim.control_dt)

    def swing(evader):
        r = play(ENV, resolve("scripted:pn"), evader, jax.random.PRNGKey(2), 8, record=8)
        z = r["trajectory"]["pos"][:, :t, 1, 2]
        return r, z.max(axis=1) - z.min(axis=1)

    r, span = swing(bob)
    assert not np.any(r["evader_oob"] | r["pursuer_oob"])
    assert np.all(span > 0.9), span  # 1.07–1.72 m measured; `flee` 0.04–0.58
    _, span_flee = swing(resolve("scripted:flee"))
    assert np.all(span_flee < 0.8), span_flee


def _camera_bearing(traj, t):
    """Range (m) and angle (deg) of the evader off the pursuer's camera axis, horizontally."""
    axis = np.asarray(heading(traj["quat"][:, t, 0]))  # unit, horizontal
    rel = traj["pos"][:, t, 1, :2] - traj["pos"][:, t, 0, :2]
    cos = np.sum(axis * rel, -1) / np.linalg.norm(rel, axis=-1)
    return np.linalg.norm(rel, axis=-1), np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_quarter_settles_in_a_still_pursuers_rear_quarter(gen):
    """Against a pursuer hovering on its spawn heading, `external:quarter` ends about 150° off
    the camera axis, 1.5 m away; `flee` does not (the test can fail)."""
    quarter = next(e for e in gen.EXTERNAL_EVADERS if e.name == "quarter")
    still = ScriptedPolicy("hover", "pursuer", "omniscient")
    t = int(6.0 / ENV.cfg.sim.control_dt)

    def settled(evader):
        r = play(ENV, still, evader, jax.random.PRNGKey(5), 16, record=16)
        dist, angle = _camera_bearing(r["trajectory"], t)
        return r, (np.abs(angle - 150.0) < 20.0) & (np.abs(dist - 1.5) < 0.4)

    r, ok = settled(quarter)
    assert not np.any(r["evader_oob"] | r["pursuer_oob"])
    assert np.mean(ok) >= 0.6, ok  # 13 of 16 measured; `flee` 0
    _, ok_flee = settled(resolve("scripted:flee"))
    assert np.mean(ok_flee) < 0.25, ok_flee


def test_members_pick_the_warm_up_the_final_or_both(gen):
    # An exploiter's snapshot is never a final; a league that refined ends with `refined`.
    names = ["iter0", "iter1", "exploit1", "refined", "exploit2"]
    assert gen.chosen(names) == ["iter0", "refined"]
    assert gen.chosen(names, ("final",)) == ["refined"]
    assert gen.chosen(names, ("iter0",)) == ["iter0"]
    assert gen.chosen(["iter0"], ("iter0", "final")) == ["iter0"]  # a league with no rounds yet


def test_orbit_circles_a_still_pursuer_at_its_radius(gen):
    """Against a pursuer that holds its spawn, `external:orbit` sweeps round it 1.2–2.5 m off
    and changes direction; `hover`, the same scene, sweeps nothing (the test can fail)."""
    orbit = next(e for e in gen.EXTERNAL_EVADERS if e.name == "orbit")
    still = ScriptedPolicy("hover", "pursuer", "omniscient")
    swept = {}
    for name, evader in (("orbit", orbit), ("hover", resolve("scripted:hover"))):
        r = play(ENV, still, evader, jax.random.PRNGKey(5), 16, record=16)
        rel = r["trajectory"]["pos"][:, 125:, 1, :2] - r["trajectory"]["pos"][:, 125:, 0, :2]
        step = np.diff(np.unwrap(np.arctan2(rel[..., 1], rel[..., 0]), axis=1), axis=1)
        swept[name] = (np.abs(step).sum(axis=1), np.linalg.norm(rel, axis=-1), step)
        assert not np.any(r["evader_oob"] | r["pursuer_oob"])
    total, dist, step = swept["orbit"]
    assert np.all(total > 2 * np.pi), total  # at least one full turn in the 18 s after settling
    assert 1.0 < np.median(dist) < 2.7, np.median(dist)
    reverses = np.mean(np.any(step > 0.01, axis=1) & np.any(step < -0.01, axis=1))
    assert reverses > 0.5, reverses
    assert np.all(swept["hover"][0] < 0.5), swept["hover"][0]
