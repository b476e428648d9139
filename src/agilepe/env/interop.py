"""Adapters from the pure-JAX :class:`PursuitEvasion` to the PettingZoo and Gymnasium APIs.

    par = PursuitEvasionParallelEnv(EnvConfig())              # all agents, NumPy dicts
    vec = PursuitEvasionVectorEnv(8, role="evader")           # one learner vs a fixed opponent

Both take and return NumPy arrays; each compiles its step and reset once, in `__init__`.
Kept apart from `agilepe.env` so that importing the environment never needs gymnasium or
pettingzoo.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from jax import Array
from pettingzoo import ParallelEnv

from agilepe.env.config import EnvConfig
from agilepe.env.pursuit_evasion import PursuitEvasion, batch_reset, batch_step
from agilepe.env.roles import check_role
from agilepe.sim import hover_action

Opponent = Callable[[Array, Array], Array]
"""Pure JAX policy: (observations (n, team, obs_dim), key) -> actions (n, team, 4)."""

EPISODE_METRICS = tuple("in_fov_rate mean_distance capture out_of_bounds length smoothness".split())


def _spaces(env: PursuitEvasion) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
    """One agent's (observation, action) spaces."""
    Box = gymnasium.spaces.Box
    return Box(-np.inf, np.inf, (env.obs_dim,), np.float32), Box(-1.0, 1.0, (4,), np.float32)


class PursuitEvasionParallelEnv(ParallelEnv):
    """PettingZoo Parallel API over one arena; agents "pursuer_0".. then "evader_0"...

    When the episode ends every agent is terminated or truncated and `agents` becomes empty;
    call :meth:`reset` to start the next one. The JAX env has already reset the arena by then,
    so the observation returned on that final step is each agent's last observation of the
    finished episode that the adapter holds (the one the final action was chosen on), never the
    new episode's. Infos carry each agent's `reward_terms` and, on the final step, `episode`
    (the JAX env's metrics as Python scalars).
    """

    metadata: dict[str, Any] = {"name": "agilepe_pursuit_evasion_v0", "render_modes": []}
    render_mode: str | None = None

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0) -> None:
        """Build the env for `cfg`; `seed` seeds resets until `reset(seed=...)` says otherwise."""
        self.env = PursuitEvasion(cfg)
        self.cfg = self.env.cfg
        self.possible_agents = [f"pursuer_{i}" for i in range(self.env.num_pursuers)] + [
            f"evader_{i}" for i in range(self.env.num_evaders)
        ]
        self.agents: list[str] = []
        obs_space, act_space = _spaces(self.env)
        # One object per agent, returned every time: PettingZoo seeds spaces by identity.
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self._key = jax.random.PRNGKey(seed)
        self._state = None
        self._obs: np.ndarray | None = None
        self._reset = jax.jit(self._reset_impl)
        self._step = jax.jit(self._step_impl)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """Unbounded float32 Box of the observation length."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """Normalized CTBR command, float32 Box [-1, 1]^4."""
        return self._act_spaces[agent]

    def _reset_impl(self, key: Array):
        key, sub = jax.random.split(key)
        obs, state = self.env.reset(sub)
        return key, obs, state

    def _step_impl(self, key: Array, state, actions: Array):
        key, sub = jax.random.split(key)
        obs, state, reward, done, info = self.env.step(sub, state, actions)
        return key, obs, state, reward, done, info

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start a fresh episode (reseeded when `seed` is given); `options` is unused."""
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, obs, self._state = self._reset(self._key)
        self._obs = np.array(obs)
        self.agents = list(self.possible_agents)
        return self._split(self._obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance every agent one control step; every live agent must have an action."""
        if not self.agents:
            raise RuntimeError("no live agents: call reset() before step()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agent(s) {', '.join(missing)}")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions for unknown or finished agent(s) {', '.join(unknown)}")
        stacked = np.stack([np.asarray(actions[a], np.float32) for a in self.agents])
        if stacked.shape != (len(self.agents), 4):
            raise ValueError(f"each agent's action must have shape (4,), got {stacked.shape[1:]}")
        self._key, obs, self._state, reward, done, info = self._step(
            self._key, self._state, stacked
        )
        # One transfer for everything the host needs, instead of one per leaf.
        obs, reward, done, info = jax.device_get((obs, reward, done, info))
        if not done:
            self._obs = np.array(obs)
        terms = {k: np.asarray(v) for k, v in info["reward_terms"].items()}
        infos: dict[str, dict[str, Any]] = {
            a: {"reward_terms": {k: float(v[i]) for k, v in terms.items()}}
            for i, a in enumerate(self.agents)
        }
        if done:
            episode = {k: np.asarray(v).item() for k, v in info["episode"].items()}
            for a in self.agents:
                infos[a]["episode"] = dict(episode)
        rewards = {a: float(reward[i]) for i, a in enumerate(self.agents)}
        term = {a: bool(info["terminated"]) for a in self.agents}
        trunc = {a: bool(info["truncated"]) for a in self.agents}
        if done:
            # The arena in self._state is already the next episode; reset() draws its own.
            self.agents = []
        return self._split(self._obs), rewards, term, trunc, infos

    def _split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        # Copies, so a caller that edits one agent's observation cannot touch the held one.
        return {a: obs[i].copy() for i, a in enumerate(self.possible_agents)}


class PursuitEvasionVectorEnv(VectorEnv):
    """Gymnasium vector env of `num_envs` arenas where one learner plays `role` vs `opponent`.

    The learner's team must have exactly one agent; the opponent team may have any size and is
    driven by `opponent`, a pure JAX function (default: hover). The opponent's actions and the
    env step run in one jitted, vmapped call. Autoreset is `SAME_STEP`: the observation returned
    for a finished sub-env is already the new episode's first one, and `infos["final_obs"]` is
    NOT provided (the JAX env does not expose the terminal observation). The finished episodes'
    metrics come as `infos["episode_<metric>"]` (num_envs,) arrays with `infos["_episode_<metric>"]`
    masks, only on steps where some sub-env finished. Rewards are float64, observations float32.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}
    render_mode: str | None = None

    def __init__(
        self,
        num_envs: int,
        role: str = "pursuer",
        opponent: Opponent | None = None,
        cfg: EnvConfig | None = None,
        seed: int = 0,
    ) -> None:
        """Build `num_envs` arenas of `cfg` with the learner as `role` ("pursuer" or "evader")."""
        check_role(role)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = PursuitEvasion(cfg)
        self.cfg = self.env.cfg
        n_p, n_e = self.env.num_pursuers, self.env.num_evaders
        team, opp_team = (n_p, n_e) if role == "pursuer" else (n_e, n_p)
        if team != 1:
            raise ValueError(
                f"the learner's team ({role}s) must have exactly 1 agent, got {team}; "
                "use PursuitEvasionParallelEnv for teams"
            )
        self.num_envs = num_envs
        self.role = role
        self._learner = 0 if role == "pursuer" else n_p
        self._opp = slice(1, None) if role == "pursuer" else slice(0, n_p)
        if opponent is None:
            hover = hover_action(self.cfg.sim)
            opponent = lambda obs, key: jnp.broadcast_to(hover, (*obs.shape[:-1], 4))
        self.opponent = opponent
        # Trace the opponent once now, so a wrong output shape fails here, not on first step.
        probe = jax.ShapeDtypeStruct((num_envs, opp_team, self.env.obs_dim), jnp.float32)
        out = jax.eval_shape(opponent, probe, jax.random.PRNGKey(0))
        if tuple(out.shape) != (num_envs, opp_team, 4):
            raise ValueError(
                f"opponent must return actions of shape {(num_envs, opp_team, 4)}, got {out.shape}"
            )
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._key = jax.random.PRNGKey(seed)
        self._state = None
        self._obs: Array | None = None
        self._reset = jax.jit(self._reset_impl)
        self._step = jax.jit(self._step_impl)

    def _reset_impl(self, key: Array):
        key, sub = jax.random.split(key)
        obs, state = batch_reset(self.env, sub, self.num_envs)
        return key, obs, state

    def _step_impl(self, key: Array, state, obs: Array, learner_actions: Array):
        key, k_opp, k_env = jax.random.split(key, 3)
        opp_actions = self.opponent(obs[:, self._opp], k_opp).astype(jnp.float32)
        mine = learner_actions[:, None]
        parts = [mine, opp_actions] if self.role == "pursuer" else [opp_actions, mine]
        obs, state, reward, done, info = batch_step(
            self.env, k_env, state, jnp.concatenate(parts, axis=1)
        )
        mine = (obs[:, self._learner], reward[:, self._learner])
        return key, obs, state, (*mine, info["terminated"], info["truncated"], info["episode"])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every arena (reseeded when `seed` is given); `options` is unused."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, self._obs, self._state = self._reset(self._key)
        return np.array(self._obs[:, self._learner]), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every arena with the learner's `actions` (num_envs, 4)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.num_envs, 4):
            raise ValueError(f"actions must have shape {(self.num_envs, 4)}, got {actions.shape}")
        self._key, self._obs, self._state, out = self._step(
            self._key, self._state, self._obs, actions
        )
        # Only the learner's rows leave the device; the full obs stays there for the opponent.
        obs, reward, term, trunc, episode = jax.device_get(out)
        done = term | trunc
        infos: dict[str, Any] = {}
        if done.any():
            for name in EPISODE_METRICS:
                value = np.asarray(episode[name])
                infos[f"episode_{name}"] = np.where(done, value, np.zeros_like(value))
                infos[f"_episode_{name}"] = done.copy()
        reward = np.asarray(reward, np.float64)
        return np.array(obs), reward, np.array(term, bool), np.array(trunc, bool), infos


__all__ = ["EPISODE_METRICS", "Opponent", "PursuitEvasionParallelEnv", "PursuitEvasionVectorEnv"]
