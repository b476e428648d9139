"""The environment's observation, built tick by tick from state estimates.

Not a copy: every number comes from `PursuitEvasion.sight`, `.perceive` and `.assemble`, the
functions the environment's own `step` and `observe` call. What the environment keeps in its
state between steps (the command history, the masked opponent windows of relative state and
attitude, the time since each opponent was seen) this builder keeps between ticks, and it starts them as `reset` does.

Per tick, in the environment's order: `observe(poses and velocities of every agent)` pushes
this tick's opponent entries (through the nominal FOV cone and the occlusion test) and returns
the observation; `commanded(action)` then records the action sent, for the next observation.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.env import observation as O
from agilepe.sim.commands import hover_action


@functools.partial(jax.jit, static_argnums=0)
def _tick(env: PursuitEvasion, pos, quat, vel, commands, windows, obstacles, half_angle):
    history, attitude, since = windows
    _, vis_obs, _ = env.sight(pos, quat, obstacles, half_angle)
    history, attitude, since = env.perceive(pos, vel, quat, vis_obs, history, attitude, since)
    obs = env.assemble(pos, quat, vel, commands, history, attitude, since, obstacles)
    return obs, (history, attitude, since)


class ObservationBuilder:
    """Observations of every agent (A, obs_dim) from estimates, as the environment builds them."""

    def __init__(self, env_cfg: EnvConfig, obstacles: np.ndarray | None = None):
        self.env = PursuitEvasion(env_cfg)
        cyl = np.zeros((0, 4)) if obstacles is None else np.asarray(obstacles, np.float64)
        if cyl.ndim != 2 or cyl.shape[1] != 4:
            raise ValueError(f"obstacles must be rows [x, y, radius, height], got {cyl.shape}")
        self.obstacles = jnp.asarray(cyl, jnp.float32)
        # The nominal cone: the curriculum's wider observation cone is a training device only.
        self.half_angle = jnp.float32(self.env.nominal_half_angle)
        self.reset()

    def reset(self) -> None:
        """Forget everything seen and commanded: the state of an episode's start."""
        cfg, a, o = self.env.cfg, self.env.num_agents, self.env.cfg.max_opponents
        self._hover = np.asarray(hover_action(cfg.sim), np.float32)
        self.commands = np.broadcast_to(self._hover, (a, cfg.command_history, 4)).copy()
        entry = np.array([cfg.mask_value] * 6 + [0.0], np.float32)
        self.history = jnp.asarray(np.tile(entry, (a, o, cfg.history)))
        self.attitude = jnp.full((a, o, O.ATTITUDE * cfg.history), cfg.mask_value, jnp.float32)
        self.since = jnp.full((a, o), O.SINCE_SEEN_CAP, jnp.float32)

    def observe(self, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Every agent's observation (A, obs_dim) float32 from poses (A, 3), (A, 4), (A, 3)."""
        f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
        obs, (self.history, self.attitude, self.since) = _tick(
            self.env,
            f32(pos),
            f32(quat),
            f32(vel),
            jnp.asarray(self.commands),
            (self.history, self.attitude, self.since),
            self.obstacles,
            self.half_angle,
        )
        return np.asarray(obs)

    def commanded(self, action: np.ndarray, agent: int | None = None) -> None:
        """Record the clipped normalized action sent: of one `agent`, or of all (A, 4)."""
        action = np.asarray(action, np.float32)
        new = np.roll(self.commands, 1, axis=1)
        if agent is None:
            new[:, 0] = action
        else:
            # Agents this runtime does not command keep hover entries; their rows are unused.
            new[:, 0] = self._hover
            new[agent, 0] = action
        self.commands = new
