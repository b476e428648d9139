"""Two learners in one rollout: naive self-play, where the pursuer and the evader both update.

    jt = JointTrainer(env, net, ppo, total_iterations)
    carry = jt.init(key)                       # or with warm-started train states
    carry, metrics = jt.iteration(carry, values)   # metrics["pursuer"], ["evader"]

Every arena runs the current pursuer against the current evader, both sampling. Each role's
agents form that role's batch (its observations, actions, log-probabilities, values and
rewards), and each role gets its own GAE and PPO update from the same frames: one simulation
step feeds both learners. The pieces are the `rl.learner.RoleLearner`s of `rl.train.Trainer`,
so a joint iteration is the single-learner iteration run for two roles at once. A `mesh`
splits the arenas over devices exactly as in `Trainer`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array
from jax.sharding import Mesh

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, batch_reset, reset_finished
from agilepe.env.roles import ROLES
from agilepe.policies.learned import action_offset
from agilepe.policies.networks import NetworkConfig
from agilepe.rl import devices as D
from agilepe.rl.config import PPOConfig
from agilepe.rl.learner import IterationValues, RoleLearner, apply_values


@struct.dataclass
class JointCarry:
    """Both learners' train states and the shared arenas."""

    trains: dict
    """{"pursuer": TrainState, "evader": TrainState}."""
    env_state: EnvState
    obs: Array
    key: Array


@dataclass(frozen=True)
class JointTrainer:
    """The pursuer and the evader learning from one shared rollout (static shapes and configs)."""

    env: PursuitEvasion
    net: NetworkConfig
    ppo: PPOConfig
    total_iterations: int
    mesh: Mesh | None = None
    """Devices the arenas are split over (`rl.devices.arena_mesh`); None: the default device."""

    def __post_init__(self) -> None:
        if self.mesh is not None:
            D.check_arenas(self.ppo.num_envs, self.mesh)

    @property
    def learners(self) -> dict[str, RoleLearner]:
        """Both roles' rollout and update pieces."""
        return {role: RoleLearner(self.env, role, self.net, self.ppo, self.mesh) for role in ROLES}

    def layout(self, carry: JointCarry) -> JointCarry | None:
        """The carry's shardings: arenas split over the mesh, both train states replicated."""
        if self.mesh is None:
            return None
        m = self.mesh
        return JointCarry(
            trains=D.replicated_layout(m, carry.trains),
            env_state=D.rollout_layout(m, carry.env_state),
            obs=D.arenas(m, carry.obs.size),
            key=D.replicated(m),
        )

    def place(self, carry: JointCarry) -> JointCarry:
        """`carry` (fresh, warm-started or restored) moved onto the mesh in `layout`."""
        return carry if self.mesh is None else D.place(carry, self.layout(carry))

    def init(self, key: Array, trains: dict | None = None) -> JointCarry:
        """Fresh arenas; fresh networks unless `trains` ({role: TrainState}) warm-starts them."""
        k_p, k_e, k_env, key = jax.random.split(key, 4)
        if trains is None:
            trains = {
                role: lr.init(k, self.total_iterations)
                for (role, lr), k in zip(self.learners.items(), (k_p, k_e), strict=True)
            }
        obs, state = batch_reset(self.env, k_env, self.ppo.num_envs)
        return self.place(JointCarry(dict(trains), state, obs, key))

    @functools.partial(jax.jit, static_argnums=0)
    def iteration(self, carry: JointCarry, values: IterationValues) -> tuple[JointCarry, dict]:
        """num_steps × num_envs shared steps, then one PPO update per role."""
        env, cfg, learners = self.env, self.ppo, self.learners
        carry = D.constrain(carry, self.layout(carry))
        trains = carry.trains
        state = apply_values(carry.env_state, values, cfg.num_envs)
        offset = action_offset(env)

        def step(c, key):
            obs_t, state = c
            # The keys of Trainer's step (learner, opponent, reset, memory): the pursuer's half of
            # a joint iteration is exactly a single-learner iteration against a sampling evader.
            k_p, k_e, k_r, _ = jax.random.split(key, 4)
            gs = jax.vmap(env.global_state)(state)
            acts, samples = {}, {}
            for role, k in zip(ROLES, (k_p, k_e), strict=True):
                acts[role], samples[role] = learners[role].act(trains[role], k, obs_t, gs)
            actions = jnp.concatenate([acts["pursuer"] + offset, acts["evader"] + offset], 1)
            stepped, reward, done, info = jax.vmap(env.advance)(state, actions)
            gs_next = jax.vmap(env.global_state)(stepped)
            stats = {}
            for role, lr in learners.items():
                samples[role] = lr.finish(trains[role], samples[role], gs_next, reward, done, info)
                stats[role] = lr.stats(done, info)
            state = reset_finished(env, k_r, stepped, done)
            obs = jax.vmap(env.observe)(state)
            return (obs, state), (samples, stats)

        key, k_roll, k_upd = jax.random.split(carry.key, 3)
        keys = jax.random.split(k_roll, cfg.num_steps)
        (obs, state), (traj, stats) = jax.lax.scan(step, (carry.obs, state), keys)
        new, metrics = {}, {}
        for role, k in zip(ROLES, (k_upd, jax.random.fold_in(k_upd, 1)), strict=True):
            new[role], metrics[role] = learners[role].learn(
                trains[role], traj[role], stats[role], k
            )
        out = JointCarry(new, state, obs, key)
        return D.constrain(out, self.layout(out)), metrics
