"""The action → CTBR map: limits, clipping, inverse, and finite states under any input."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agilepe import sim
from agilepe.sim import quaternion as Q
from agilepe.sim.config import SimConfig

CFG = SimConfig()
finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
to_ctbr = jax.jit(lambda a: sim.action_to_ctbr(a, CFG))


@given(st.lists(finite, min_size=4, max_size=4))
@settings(max_examples=200, deadline=None)
def test_any_finite_action_maps_inside_the_limits(a):
    thrust, rates = to_ctbr(jnp.asarray(a, jnp.float32))
    assert CFG.thrust_min <= float(thrust) <= CFG.thrust_max
    assert np.all(np.abs(np.asarray(rates)) <= np.asarray(CFG.rate_max) + 1e-6)


def test_map_endpoints_and_inverse():
    t, w = sim.action_to_ctbr(jnp.array([[-1.0, -1, -1, -1], [1, 1, 1, 1], [5, -7, 0, 0.5]]), CFG)
    np.testing.assert_allclose(
        np.asarray(t), [CFG.thrust_min, CFG.thrust_max, CFG.thrust_max], rtol=1e-6
    )
    np.testing.assert_allclose(np.asarray(w[1]), CFG.rate_max, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(w[2]), [-np.pi, 0, 0.5 * np.pi], rtol=1e-6)
    a = jax.random.uniform(jax.random.PRNGKey(0), (100, 4), minval=-1, maxval=1)
    np.testing.assert_allclose(
        np.asarray(sim.ctbr_to_action(*sim.action_to_ctbr(a, CFG), CFG)), np.asarray(a), atol=1e-6
    )
    t, w = sim.action_to_ctbr(sim.hover_action(CFG), CFG)
    assert abs(float(t) - CFG.gravity) < 1e-5 and np.all(np.asarray(w) == 0)


def test_non_finite_actions_are_neutralized():
    t, w = sim.action_to_ctbr(jnp.array([jnp.nan, jnp.inf, -jnp.inf, jnp.nan]), CFG)
    assert np.isfinite(float(t)) and np.all(np.isfinite(np.asarray(w)))


@given(st.floats(min_value=-1e30, max_value=1e30), st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_extreme_actions_keep_states_finite(scale, seed):
    n, steps = 32, 200
    s = sim.reset(jax.random.PRNGKey(seed), CFG, jnp.zeros((n, 3)), Q.identity((n,)))
    acts = scale * jax.random.normal(jax.random.PRNGKey(seed + 1), (steps, n, 4))
    s = _rollout(s, acts)
    for leaf in jax.tree.leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf)))


@jax.jit
def _rollout(s, acts):
    return jax.lax.scan(lambda s, a: (sim.step(s, a, CFG), None), s, acts)[0]
