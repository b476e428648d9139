"""A scripted opponent behind the runtime's policy interface (`info`, `__call__`, `reset`).

Only cone-limited perception can fly: such a script sees nothing but its own observation, which
the runtime builds from mocap exactly as for a learned policy. Omniscient scripts read the
simulator's state, which a real arena does not have.
"""

from __future__ import annotations

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.config import ConfigError
from agilepe.deploy.export import config_hash
from agilepe.deploy.policy import PolicyInfo
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.scripted import resolve
from agilepe.sim.commands import action_to_ctbr, clip_action


@functools.partial(jax.jit, static_argnums=(0, 1))
def _act(policy, env, key, obs, memory):
    actions, memory = policy.act(None, env, key, obs, None, memory)
    a = actions[0, 0]
    thrust, rates = action_to_ctbr(a, env.cfg.sim)
    return clip_action(a), jnp.concatenate([thrust[None], rates]), memory


class ScriptedRuntimePolicy:
    """`scripted:<name>` for one agent of its role, one observation at a time."""

    def __init__(self, spec: str, env_cfg: EnvConfig | None = None, seed: int = 0):
        self.policy = resolve(spec)
        if self.policy.perception != "limited":
            raise ConfigError(
                f"{spec}: only cone-limited scripts can fly (omniscient reads the sim)"
            )
        # A script reads its yaw from its observation (the runtime has no simulator state).
        env_cfg = dataclasses.replace(env_cfg or EnvConfig(), observe_heading=True)
        self.env = env = PursuitEvasion(env_cfg)
        s = env_cfg.sim
        self.agent = env.team(self.policy.role).start
        self.info = PolicyInfo(
            role=self.policy.role,
            agent_index=self.agent,
            obs_dim=env.obs_dim,
            control_dt=s.control_dt,
            thrust_limits=(s.thrust_min, s.thrust_max),
            rate_max=tuple(s.rate_max),
            gravity=s.gravity,
            env_config=env_cfg,
            source_run=spec,
            checkpoint="",
            config_hash=config_hash(env_cfg),
            obs_layout=[tuple(x) for x in json.loads(json.dumps(env.describe_observation()))],
        )
        self._key = jax.random.PRNGKey(seed)
        self._tick = 0
        self.reset()

    def reset(self) -> None:
        """Fresh memory: the script starts as at an episode start."""
        self.memory = self.policy.init(self._key, self.env, 1)
        self._tick = 0

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(clipped action (4,), ctbr (4,)) for this agent's observation (obs_dim,)."""
        full = np.zeros((1, self.env.num_agents, self.env.obs_dim), np.float32)
        full[0, self.agent] = obs  # a limited script reads its own row only
        self._tick += 1
        key = jax.random.fold_in(self._key, self._tick)
        action, ctbr, self.memory = _act(self.policy, self.env, key, jnp.asarray(full), self.memory)
        return np.asarray(action), np.asarray(ctbr)


def load_policy(spec: str, env_cfg: EnvConfig | None = None):
    """An exported ONNX file, `scripted:<name>` or `calibration[:…]` (the calibration
    manoeuvre), behind the runtime's policy interface."""
    from agilepe.deploy.policy import OnnxPolicy

    if spec.startswith("scripted:"):
        return ScriptedRuntimePolicy(spec, env_cfg)
    if spec.split(":")[0] == "calibration":
        from agilepe.deploy.calibration_flight import CalibrationPolicy

        return CalibrationPolicy(spec, env_cfg)
    return OnnxPolicy(spec)
