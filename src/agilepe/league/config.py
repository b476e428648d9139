"""What a league run is configured by: regime, rounds and budgets, the warm-up, matchmaking."""

from __future__ import annotations

from dataclasses import dataclass, replace

from agilepe.config import ConfigError, Validated, bounded, choice, nested
from agilepe.league.matchmaking import LeagueConfig
from agilepe.rl.config_train import TrainConfig

SPLIT_ARENAS_ONLY = ("scripted_share", "evader_scripted_share", "magnet", "evader_magnet")
"""The numeric `league` fields that act on FSP's and PFSP's split arenas only (SP refuses
them above 0)."""
SPLIT_ARENAS_ONLY_KEYS = (*SPLIT_ARENAS_ONLY, "exploiter", "exploiter_init", "exploiter_refine")
"""Every `league` key a preset sets for the split arenas alone (an SP run drops them)."""


@dataclass(frozen=True)
class SelfPlayConfig(Validated):
    """A league run: regime, rounds and budgets, the warm-up's train config, matchmaking."""

    regime: str = choice("pfsp", "sp", "fsp", "pfsp")
    """Opponent selection: naive self-play, fictitious self-play, or prioritized FSP."""
    rounds: int = bounded(6, 1, 10_000)
    """League rounds after the warm-up; each archives one pursuer and one evader."""
    round_frames: int = bounded(4_000_000, 1, 10**13)
    """Most training frames of one round, per role."""
    plateau_window: int = bounded(10, 1, 100_000)
    """Iterations per window of the round-end plateau rule."""
    plateau_tolerance: float = bounded(0.01, 0.0, 1.0)
    """A round ends early when both learners' mean outcome improved by less than this."""
    plateau_min_iterations: int = bounded(30, 0, 10**9)
    """Iterations of a round before the plateau rule may end it."""
    eval_episodes: int = bounded(128, 1, 100_000)
    """Episodes of each archived policy against the scripted opponent (the per-round table)."""
    checkpoint_every: int = bounded(50, 1, 10**9)
    """Iterations between periodic checkpoints inside a round."""
    train: TrainConfig = nested(TrainConfig)
    """Env, networks, PPO, curriculum; the warm-up's budget (`frames`) and scripted opponents."""
    league: LeagueConfig = nested(LeagueConfig)
    """PFSP priority, win-rate estimator and pool capacity."""

    def check(self) -> None:
        """Cross-field rule: the arenas split into two halves that each fill the minibatches."""
        ppo = self.train.ppo
        if ppo.num_envs % 2 or (ppo.num_envs // 2 * ppo.num_steps) % ppo.minibatches:
            raise ConfigError(
                f"train.ppo.num_envs = {ppo.num_envs} must be even, and each half × num_steps "
                f"must split into minibatches = {ppo.minibatches}"
            )
        half, k = ppo.num_envs // 2, self.train.devices
        if k and self.regime != "sp" and half % k:
            raise ConfigError(
                f"train.ppo.num_envs = {ppo.num_envs}: each learner's half ({half} arenas) "
                f"does not split over train.devices = {k}: choose a multiple of {2 * k}"
            )
        if self.regime == "sp" and self.league.exploiter != "none":
            raise ConfigError(
                f"league.exploiter = {self.league.exploiter} applies to fsp and pfsp (an "
                "exploiter's snapshots join a pool, which naive SP does not play): set it to "
                "none or choose regime fsp or pfsp"
            )
        if self.league.exploiter_refine and self.league.exploiter == "none":
            raise ConfigError(
                "league.exploiter_refine = true needs a main exploiter: set league.exploiter "
                "to evader, pursuer or both, or exploiter_refine to false"
            )
        if self.league.exploiter_exit_bonus > 0 and "evader" not in self.league.exploiter_roles():
            raise ConfigError(
                f"league.exploiter_exit_bonus = {self.league.exploiter_exit_bonus} pays an evader "
                "exploiter: set league.exploiter to evader or both, or the bonus to 0"
            )
        for name in SPLIT_ARENAS_ONLY:
            if self.regime == "sp" and getattr(self.league, name) > 0:
                raise ConfigError(
                    f"league.{name} applies to fsp and pfsp: naive SP's arenas all play the "
                    "two learners against each other in one shared rollout; set it to 0 or "
                    "choose regime fsp or pfsp"
                )


def warmup_config(cfg: SelfPlayConfig) -> TrainConfig:
    """The warm-up's TrainConfig: both roles, alternating, no reward refinement."""
    t = cfg.train
    return replace(t, role="both", refine=replace(t.refine, enabled=False))
