"""The training iteration against a fixed opponent: runs, stays finite, is deterministic, and
does not recompile when curriculum values change."""

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.networks import NetworkConfig
from agilepe.policies.scripted import resolve
from agilepe.rl.config import PPOConfig
from agilepe.rl.learner import IterationValues
from agilepe.rl.train import Trainer

ENV = PursuitEvasion(EnvConfig(episode_steps=50))
NET = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32))
PPO = PPOConfig(num_envs=8, num_steps=16, epochs=2, minibatches=2)


def _cur(fov=np.pi, strength=0.0, speed=1.0, smooth=0.05):
    f = jnp.float32
    return IterationValues(f(fov), f(strength), f(speed), f(smooth))


def _run(trainer, iterations, seed=0, curricula=None):
    carry = trainer.init(jax.random.PRNGKey(seed))
    out = []
    for i in range(iterations):
        carry, m = trainer.iteration(carry, curricula[i] if curricula else _cur())
        out.append(jax.device_get(m))
    return carry, out


def test_iteration_runs_finite_for_both_roles():
    for role, opp in (("pursuer", "scripted:flee"), ("evader", "scripted:pn")):
        trainer = Trainer(ENV, role, resolve(opp), NET, PPO, 4)
        carry, metrics = _run(trainer, 4)
        for m in metrics:
            assert all(np.isfinite(v) for v in m.values()), m
        # Time limit 50 steps, 64 steps collected: every arena finished at least once by now.
        assert sum(m["episodes"] for m in metrics) >= PPO.num_envs
        assert int(carry.train.step) == 4 * PPO.epochs * PPO.minibatches


def test_same_seed_same_parameters_and_no_recompile_on_curriculum_change():
    trainer = Trainer(ENV, "pursuer", resolve("scripted:hover"), NET, PPO, 4)
    curricula = [_cur(np.pi, 0.0, 0.5, 0.05), _cur(1.5, 0.5, 0.8, 0.1), _cur(0.8, 1.0, 1.0, 0.2)]
    a, _ = _run(trainer, 3, curricula=curricula)
    before = Trainer.iteration._cache_size()
    b, _ = _run(trainer, 3, curricula=curricula)
    assert Trainer.iteration._cache_size() == before
    for x, y in zip(jax.tree.leaves(a.train), jax.tree.leaves(b.train)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c, _ = _run(trainer, 3, seed=1, curricula=curricula)
    diff = [
        np.max(np.abs(np.asarray(x) - np.asarray(y)))
        for x, y in zip(
            jax.tree.leaves(a.train.actor_params), jax.tree.leaves(c.train.actor_params)
        )
    ]
    assert max(diff) > 0


def test_curriculum_reaches_the_arenas():
    trainer = Trainer(ENV, "pursuer", resolve("scripted:hover"), NET, PPO, 2)
    carry, _ = _run(trainer, 1, curricula=[_cur(0.7, 0.25, 1.0, 0.3)])
    p = carry.env_state.params
    np.testing.assert_allclose(np.asarray(p.obs_half_angle), 0.7, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(p.randomization), 0.25, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(p.reward.smooth), 0.3, rtol=1e-6)
