"""Validation of a learner during its first stage (`train.select`): the state it ends with.

A run with `select.mode: best` plays each role's deterministic policy against its own
training opponent every `select.every` of its iterations from `select.start` of the first
stage on (and at its last one), always from the same initial conditions, at the
curriculum's end and nominal dynamics. When the stage ends the role continues from (or, with
no refinement, ends with) the train state that scored best: late in the first stage a
learner can lose what it had learned, and its last state is then not its best (README).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from agilepe.eval.match import play
from agilepe.policies.learned import policy_params
from agilepe.rl.config_train import TrainConfig

VALIDATION_SEED = 11
"""Added to the run's seed: the key of every validation's initial conditions."""


def due(cfg: TrainConfig, stage_frames: int, last: bool) -> bool:
    """Whether a role that has trained `stage_frames` of its first stage validates now."""
    s = cfg.select
    if s.mode != "best" or stage_frames < s.start * cfg.frames:
        return False
    return last or (stage_frames // cfg.frames_per_iteration) % s.every == 0


def score(cfg: TrainConfig, role: str, trainer: Any, train_state: Any, opp_params: Any) -> float:
    """The role's metric (in-FOV rate, or 1 − it for an evader) in one validation."""
    env = trainer.env
    mine = (cfg.policy(role, deterministic=True, label=role), policy_params(train_state))
    theirs = (trainer.opponent, opp_params)
    p, e = (mine, theirs) if role == "pursuer" else (theirs, mine)
    res = play(
        env,
        p[0],
        e[0],
        jax.random.PRNGKey(cfg.seed + VALIDATION_SEED),
        cfg.select.episodes,
        pursuer_params=p[1],
        evader_params=e[1],
        env_params=env.default_params().replace(randomization=np.float32(0.0)),
        mesh=trainer.mesh,
    )
    fov = float(np.mean(res["in_fov_rate"]))
    return fov if role == "pursuer" else 1.0 - fov
