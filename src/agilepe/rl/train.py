"""MAPPO against a fixed opponent: the jitted iteration (rollout scan + GAE + update).

    it = Trainer(cfg)                     # compiles once
    carry = it.init(key)
    carry, metrics = it.iteration(carry, curriculum_values)

The learner drives every agent of its role with one shared policy; the opponent (scripted,
or a frozen learned policy passed as data) drives the others. Only the learner's agents
enter the batch: the opponent's actions reach the learner through the environment alone.
Curriculum values (observation FOV, randomization strength, opponent speed) are array
arguments, so changing them never recompiles.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.env.pursuit_evasion import EnvState, PursuitEvasion, reset_finished
from agilepe.rl import ppo
from agilepe.rl.config import NetworkConfig, PPOConfig
from agilepe.rl.gae import gae
from agilepe.rl.policy import action_offset


@struct.dataclass
class Curriculum:
    """Runtime curriculum values for one iteration (scalars)."""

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


@struct.dataclass
class Carry:
    """Everything that continues from one iteration to the next."""

    train: ppo.TrainState
    env_state: EnvState
    obs: Array
    opp_memory: object
    key: Array


@dataclass(frozen=True)
class Trainer:
    """One learner role against one opponent policy, with static shapes and configs."""

    env: PursuitEvasion
    role: str
    opponent: object
    net: NetworkConfig
    ppo: PPOConfig
    total_iterations: int

    def init(self, key: Array) -> Carry:
        """Fresh networks, optimizer, arenas and opponent memory."""
        k_net, k_env, k_opp, key = jax.random.split(key, 4)
        total = self.total_iterations * self.ppo.epochs * self.ppo.minibatches
        ts = ppo.init_train_state(
            k_net, self.env.obs_dim, self.env.global_state_dim, 4, self.net, self.ppo, total
        )
        obs, state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.ppo.num_envs))
        memory = self.opponent.init(k_opp, self.env, self.ppo.num_envs)
        return Carry(ts, state, obs, memory, key)

    @functools.partial(jax.jit, static_argnums=0)
    def iteration(self, carry: Carry, cur: Curriculum, opp_params=None) -> tuple[Carry, dict]:
        """Collect num_steps × num_envs steps, then one PPO update."""
        env = self.env
        ts = carry.train
        state = apply_curriculum(carry.env_state, cur, self.ppo.num_envs)

        def step(c, key):
            obs_t, state, memory = c
            k_a, k_o, k_r, k_m = jax.random.split(key, 4)
            gs = jax.vmap(env.global_state)(state)
            action, sample = policy_step(env, self.role, ts, self.net, self.ppo, k_a, obs_t, gs)
            a_opp, memory = self.opponent.act(
                opp_params, env, k_o, obs_t, state, memory, cur.opponent_speed
            )
            mine = action + action_offset(env)
            if self.role == "pursuer":
                actions = jnp.concatenate([mine, a_opp], axis=1)
            else:
                actions = jnp.concatenate([a_opp, mine], axis=1)
            stepped, reward, done, info = jax.vmap(env.advance)(state, actions)
            gs_next = jax.vmap(env.global_state)(stepped)
            sample = finish_sample(
                env, self.role, ts, self.net, self.ppo, sample, gs_next, reward, done, info
            )
            state = reset_finished(env, k_r, stepped, done)
            # Which pool member each arena faced (a PoolOpponent's memory), for win rates.
            opp_index = memory["index"] if isinstance(memory, dict) and "index" in memory else None
            memory = self.opponent.reset_done(k_m, env, done, memory)
            obs = jax.vmap(env.observe)(state)
            stats = step_stats(env, self.role, done, info)
            if opp_index is not None:
                stats["opponent"] = opp_index
            return (obs, state, memory), (sample, stats)

        key, k_roll, k_upd = jax.random.split(carry.key, 3)
        keys = jax.random.split(k_roll, self.ppo.num_steps)
        (obs, state, memory), (traj, stats) = jax.lax.scan(
            step, (carry.obs, state, carry.opp_memory), keys
        )
        ts, metrics = learn(ts, traj, stats, k_upd, self.net, self.ppo)
        if "opponent" in stats:  # per-episode results (T, B) for the league's win rates
            metrics["episodes_detail"] = {
                "done": stats["done"],
                "in_fov_rate": stats["in_fov_rate"],
                "opponent": stats["opponent"],
            }
        return Carry(ts, state, obs, memory, key), metrics


# ----- the pieces of an iteration (shared with the two-learner `rl.joint.JointTrainer`) -----


def apply_curriculum(state: EnvState, cur: Curriculum, num_envs: int) -> EnvState:
    """The arenas' runtime params for this iteration (they apply to episodes that start now)."""
    w = state.params.reward.replace(smooth=cur.smooth_weight)
    full = lambda x: jnp.broadcast_to(x, (num_envs,))
    params = state.params.replace(
        obs_half_angle=full(cur.obs_half_angle),
        randomization=full(cur.randomization),
        reward=jax.tree.map(full, w),
        spawn_scale=full(cur.spawn_scale),
    )
    return state.replace(params=params)


def policy_step(
    env: PursuitEvasion,
    role: str,
    ts: ppo.TrainState,
    net: NetworkConfig,
    cfg: PPOConfig,
    key: Array,
    obs: Array,
    global_states: Array,
) -> tuple[Array, dict]:
    """A learner's sampled action (B, team, 4) and the sample fields known before the step,
    from the arenas' observations and global states (B, A, ·)."""
    team = env.team(role)
    critic_in = global_states[:, team.start : team.stop]
    action, logp = ppo.act(ts, key, obs[:, team.start : team.stop], net, cfg)
    v_batch, v_raw = ppo.predict_values(ts, critic_in, net, cfg)
    sample = {
        "obs": obs[:, team.start : team.stop],
        "critic_in": critic_in,
        "actions": action,
        "logp": logp,
        "values": v_batch,
        "values_raw": v_raw,
    }
    return action, sample


def finish_sample(
    env: PursuitEvasion,
    role: str,
    ts: ppo.TrainState,
    net: NetworkConfig,
    cfg: PPOConfig,
    sample: dict,
    next_global_states: Array,
    reward: Array,
    done: Array,
    info: dict,
) -> dict:
    """Complete a role's sample after the step: rewards, end flags (B, team) and the bootstrap
    value of the true next state (its global states before a finished arena is reset).

    The bootstrap serves a time-out; a termination is not bootstrapped (GAE masks it).
    """
    team = env.team(role)
    k = team.stop - team.start
    _, v_next = ppo.predict_values(ts, next_global_states[:, team.start : team.stop], net, cfg)
    return {
        **sample,
        "bootstrap": v_next,
        "reward": reward[:, team.start : team.stop],
        "terminated": jnp.repeat(info["terminated"][:, None], k, 1),
        "done": jnp.repeat(done[:, None], k, 1),
    }


def step_stats(env: PursuitEvasion, role: str, done: Array, info: dict) -> dict:
    """Per-arena logging fields of one step: episode results and the role's reward terms."""
    team = env.team(role)
    ep = info["episode"]
    return {
        "done": done,
        "in_fov_rate": ep["in_fov_rate"],
        "capture": ep["capture"],
        "out_of_bounds": ep["out_of_bounds"],
        "mean_distance": ep["mean_distance"],
        "smoothness": ep["smoothness"],
        "length": ep["length"],
        **{
            f"reward/{n}": v[:, team.start : team.stop].mean(-1)
            for n, v in info["reward_terms"].items()
        },
        "step_in_fov": info["in_fov"].any(-1),
    }


def learn(
    ts: ppo.TrainState, traj: dict, stats: dict, key: Array, net: NetworkConfig, cfg: PPOConfig
) -> tuple[ppo.TrainState, dict]:
    """GAE over a (T, B, team) trajectory, one PPO update; (state, losses + episode metrics)."""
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
    ts, losses = ppo.update(ts, batch, key, net, cfg)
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
