"""The pieces of one training iteration, bound to a learning role (shared by both trainers).

    values = IterationValues.create(curriculum.values(), smooth_weight)   # runtime scalars
    state = apply_values(env_state, values, num_envs)
    lr = RoleLearner(env, "pursuer", net, ppo)
    action, sample = lr.act(ts, key, obs, global_states)       # before the env step
    sample = lr.finish(ts, sample, next_global_states, reward, done, info)
    stats = lr.stats(done, info)
    ts, metrics = lr.learn(ts, traj, stats, key)               # GAE + one PPO update

`rl.train.Trainer` (one learner against a fixed opponent) and `rl.joint.JointTrainer` (both
learners in one rollout) are these pieces in two arrangements, so a joint iteration is the
single-learner iteration run for two roles at once.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import Array
from jax.sharding import Mesh

from agilepe.env import symmetry
from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion
from agilepe.env.roles import Role
from agilepe.policies.networks import NetworkConfig
from agilepe.rl import ppo
from agilepe.rl.config import PPOConfig
from agilepe.rl.gae import gae


@struct.dataclass
class IterationValues:
    """The runtime values of one training iteration (scalars: data, never recompiled)."""

    obs_half_angle: Array
    """Observation cone half-angle (rad)."""
    randomization: Array
    """Domain-randomization (and actuator-noise) strength ∈ [0, 1] for new episodes."""
    opponent_speed: Array
    """Scale of a scripted opponent's top speed."""
    smooth_weight: Array
    """Weight of the smoothness penalty (the second reward stage raises it)."""
    spawn_scale: Array = 1.0
    """Scale on the env's spawn separation range for new episodes."""
    spawn_speed: Array = 0.0
    """Largest initial speed (m/s) of new episodes' drones."""
    pinned_share: Array = 0.0
    """Share of new episodes that start with the pursuer pinned at a wall."""

    @classmethod
    def create(cls, values: Mapping[str, float], smooth_weight: float) -> IterationValues:
        """From curriculum values (`rl.curriculum.VALUE_KEYS`) and a smoothness weight."""
        f32 = np.float32
        return cls(
            obs_half_angle=f32(values["obs_half_angle"]),
            randomization=f32(values["randomization"]),
            opponent_speed=f32(values["opponent_speed"]),
            smooth_weight=f32(smooth_weight),
            spawn_scale=f32(values["spawn_scale"]),
            spawn_speed=f32(values.get("spawn_speed", 0.0)),
            pinned_share=f32(values.get("pinned_share", 0.0)),
        )


def apply_values(state: EnvState, values: IterationValues, num_envs: int) -> EnvState:
    """The arenas' runtime params for this iteration (they apply to episodes that start now)."""
    w = state.params.reward.replace(smooth=values.smooth_weight)
    # float32 whatever the caller passed: a weak-typed default (0.0) would change the carry's
    # types after the first iteration, and the second would compile again.
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (num_envs,))
    params = state.params.replace(
        obs_half_angle=full(values.obs_half_angle),
        randomization=full(values.randomization),
        reward=jax.tree.map(full, w),
        spawn_scale=full(values.spawn_scale),
        spawn_speed=full(values.spawn_speed),
        pinned_share=full(values.pinned_share),
    )
    return state.replace(params=params)


@dataclass(frozen=True)
class RoleLearner:
    """One learning role's share of a rollout and its update (static: a jit-safe value)."""

    env: PursuitEvasion
    role: Role
    net: NetworkConfig
    ppo: PPOConfig
    mesh: Mesh | None = None
    """Devices the arenas (and so the update's samples) are split over; None: one device."""

    def init(self, key: Array, total_iterations: int) -> ppo.TrainState:
        """Fresh networks and optimizer for a run of `total_iterations` iterations."""
        cfg, env = self.ppo, self.env
        total = total_iterations * cfg.steps_per_update
        return ppo.init_train_state(key, env.obs_dim, env.global_state_dim, 4, self.net, cfg, total)

    def _symmetry(self, obs: Array, actions: Array, key: Array) -> tuple[Array, Array]:
        """The batch's samples in the world of one random symmetry of the arena each."""
        cfg = self.env.cfg
        group = jnp.asarray(symmetry.elements(cfg, self.ppo.symmetry_group))
        g = group[jax.random.randint(key, (obs.shape[0],), 0, group.shape[0])]
        turned = symmetry.transform_observation(obs, g, cfg)
        return symmetry.keep_hemisphere(turned, obs, cfg), symmetry.transform_action(actions, g)

    def _mine(self, x: Array) -> Array:
        team = self.env.team(self.role)
        return x[:, team.start : team.stop]

    def act(
        self, ts: ppo.TrainState, key: Array, obs: Array, global_states: Array
    ) -> tuple[Array, dict]:
        """The sampled action (B, team, 4) and the sample fields known before the step, from
        the arenas' observations and global states (B, A, ·)."""
        critic_in = self._mine(global_states)
        action, logp = ppo.act(ts, key, self._mine(obs), self.net, self.ppo)
        v_batch, v_raw = ppo.predict_values(ts, critic_in, self.net, self.ppo)
        sample = {
            "obs": self._mine(obs),
            "critic_in": critic_in,
            "actions": action,
            "logp": logp,
            "values": v_batch,
            "values_raw": v_raw,
        }
        return action, sample

    def finish(
        self,
        ts: ppo.TrainState,
        sample: dict,
        next_global_states: Array,
        reward: Array,
        done: Array,
        info: dict,
    ) -> dict:
        """The sample after the step: rewards, end flags (B, team) and the bootstrap value of
        the true next state (its global states before a finished arena is reset).

        The bootstrap serves a time-out; a termination is not bootstrapped (GAE masks it).
        """
        team = self.env.team(self.role)
        k = team.stop - team.start
        _, v_next = ppo.predict_values(ts, self._mine(next_global_states), self.net, self.ppo)
        return {
            **sample,
            "bootstrap": v_next,
            "reward": self._mine(reward),
            "terminated": jnp.repeat(info["terminated"][:, None], k, 1),
            "done": jnp.repeat(done[:, None], k, 1),
        }

    def stats(self, done: Array, info: dict) -> dict:
        """Per-arena logging fields of one step: episode results and the role's reward terms."""
        ep = info["episode"]
        return {
            "done": done,
            "in_fov_rate": ep["in_fov_rate"],
            "capture": ep["capture"],
            "out_of_bounds": ep["out_of_bounds"],
            "mean_distance": ep["mean_distance"],
            "smoothness": ep["smoothness"],
            "length": ep["length"],
            **{f"reward/{n}": self._mine(v).mean(-1) for n, v in info["reward_terms"].items()},
            "step_in_fov": info["in_fov"].any(-1),
        }

    def learn(
        self, ts: ppo.TrainState, traj: dict, stats: dict, key: Array, magnet: dict | None = None
    ) -> tuple[ppo.TrainState, dict]:
        """GAE over a (T, B, team) trajectory, one PPO update (`ppo.update`'s `magnet`);
        (state, losses + episode metrics)."""
        cfg = self.ppo
        adv, ret = gae(
            traj["reward"],
            traj["values_raw"],
            traj["bootstrap"],
            traj["terminated"],
            traj["done"],
            cfg.gamma,
            cfg.gae_lambda,
        )
        flat = lambda x: x.reshape(-1, *x.shape[3:])
        batch = ppo.Batch(
            obs=flat(traj["obs"]),
            critic_in=flat(traj["critic_in"]),
            actions=flat(traj["actions"]),
            logp=flat(traj["logp"]),
            values=flat(traj["values"]),
            advantages=flat(adv),
            returns=flat(ret),
        )
        augment = self._symmetry if cfg.symmetry_coef > 0 else None
        ts, losses = ppo.update(ts, batch, key, self.net, cfg, self.mesh, magnet, augment)
        metrics = {**losses, **_episode_metrics(stats), "reward/total": jnp.mean(traj["reward"])}
        return ts, metrics


def _episode_metrics(stats: dict) -> dict:
    """Means over the episodes that finished this iteration (count in "episodes")."""
    done = stats["done"].astype(jnp.float32)
    count = jnp.sum(done)
    out = {"episodes": count, "step_in_fov": jnp.mean(stats["step_in_fov"])}
    for k in ("in_fov_rate", "capture", "out_of_bounds", "mean_distance", "smoothness", "length"):
        out[f"episode/{k}"] = jnp.sum(stats[k].astype(jnp.float32) * done) / jnp.maximum(count, 1)
    for k, v in stats.items():
        if k.startswith("reward/"):
            out[k] = jnp.mean(v)
    return out
