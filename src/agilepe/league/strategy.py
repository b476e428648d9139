"""The league's two ways of playing an iteration, behind one interface (`Strategy`).

    shared rollout (sp)        every arena plays the current pursuer against the current
                               evader; both learners update from the same frames
    split arenas (fsp, pfsp)   half the arenas train each role against members of the other
                               role's pool, drawn per arena at episode start: uniformly (FSP)
                               or in proportion to f(win rate) (PFSP)

`strategy_for(cfg, env)` is the one place that reads the regime. A strategy owns the jitted
trainers and their carries; `league.run.LeagueRun` owns the pools, win rates, plateaus and
checkpoints, and runs the same loop for every regime.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import replace
from typing import Any

import jax
import numpy as np

from agilepe.env import PursuitEvasion
from agilepe.env.roles import ROLES, Role, other
from agilepe.eval.crosseval import versus_pool
from agilepe.league.config import SelfPlayConfig
from agilepe.league.matchmaking import WinRates, outcome, sampling_probs
from agilepe.league.pool import Pool
from agilepe.policies import MixedOpponent, PoolOpponent, policy_params, resolve
from agilepe.rl import devices as D
from agilepe.rl import ppo
from agilepe.rl.config import PPOConfig
from agilepe.rl.joint import JointTrainer
from agilepe.rl.learner import IterationValues
from agilepe.rl.run import curriculum_end
from agilepe.rl.train import Trainer


class Strategy(ABC):
    """How both learners of a league play and learn in one iteration."""

    def __init__(self, cfg: SelfPlayConfig, env: PursuitEvasion, arena_ppo: PPOConfig):
        self.cfg = cfg
        self.env = env
        self.ppo = arena_ppo
        """The PPO config of one learner's arenas (its num_envs is what that learner plays)."""
        self.mesh = D.arena_mesh(cfg.train.devices)
        """The devices every trainer splits its arenas over; pools and win rates replicated."""

    @property
    def frames_per_iteration(self) -> int:
        """Frames one learner's batch holds per iteration."""
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def total_iterations(self) -> int:
        """Iterations every round may take, summed over rounds, plus the refinement's (the
        learning-rate schedule)."""
        per = self.frames_per_iteration
        total = math.ceil(self.cfg.round_frames / per) * self.cfg.rounds
        refine = self.cfg.train.refine
        return total + (math.ceil(refine.frames / per) if refine.enabled else 0)

    def restarted(self, warm: ppo.TrainState) -> ppo.TrainState:
        """A warm-up train state with its learning-rate schedule restarted over the league's
        iterations."""
        return ppo.restart_schedule(warm, self.total_iterations * self.ppo.steps_per_update)

    @abstractmethod
    def build(self, key: jax.Array, warm: dict[str, ppo.TrainState]) -> None:
        """Trainers and carries, warm-started from the warm-up's train states."""

    @abstractmethod
    def train_state(self, role: Role) -> ppo.TrainState:
        """The current TrainState of `role`'s learner."""

    @abstractmethod
    def step(
        self, values: IterationValues, pools: dict[str, Pool], win_rates: dict[str, WinRates]
    ) -> dict[str, dict]:
        """One iteration of both learners: {role: metrics (host arrays)}."""

    @abstractmethod
    def carries(self) -> dict[str, Any]:
        """What continues from one iteration to the next (checkpointed)."""

    @abstractmethod
    def restore(self, tree: dict[str, Any]) -> None:
        """Take the carries back from a checkpoint tree shaped like `carries()`."""

    def exploiter_step(self, values: dict[str, IterationValues]) -> dict[str, dict]:
        """One iteration of each main exploiter (with `values[role]`) against the other role's
        current learner: {role: metrics (host arrays)}; none by default."""
        return {}

    def exploiter_state(self, role: Role) -> ppo.TrainState:
        """The current TrainState of `role`'s main exploiter."""
        raise KeyError(f"this league has no {role} exploiter")

    def log_fields(self, role: Role, pools: dict[str, Pool], win_rates: WinRates) -> dict:
        """Extra per-iteration log fields of `role` (none by default)."""
        return {}

    def start_round(self, pools: dict[str, Pool], round_index: int) -> None:
        """Called once the pools hold every member of the round that starts now."""
        return None

    def state_dict(self) -> dict:
        """JSON-able state beyond the carries (checkpoint metadata)."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Take back what `state_dict` returned."""
        return None


class SharedRollout(Strategy):
    """Naive self-play: one rollout on every arena, both learners update from it."""

    def __init__(self, cfg: SelfPlayConfig, env: PursuitEvasion):
        super().__init__(cfg, env, cfg.train.ppo)
        self.joint: JointTrainer | None = None
        self.carry: Any = None

    def build(self, key: jax.Array, warm: dict[str, ppo.TrainState]) -> None:
        """One joint trainer on every arena."""
        D.check_arenas(self.ppo.num_envs, self.mesh)
        self.joint = JointTrainer(
            self.env, self.cfg.train.net, self.ppo, self.total_iterations, self.mesh
        )
        self.carry = self.joint.init(key, {r: self.restarted(ts) for r, ts in warm.items()})

    def train_state(self, role: Role) -> ppo.TrainState:
        """The joint carry's train state of `role`."""
        return self.carry.trains[role]

    def step(self, values, pools, win_rates) -> dict[str, dict]:
        """One shared rollout, two updates."""
        self.carry, metrics = self.joint.iteration(self.carry, values)
        return D.to_host(metrics)

    def carries(self) -> dict[str, Any]:
        """The joint carry (both train states and the shared arenas)."""
        return {"joint": self.carry}

    def restore(self, tree: dict[str, Any]) -> None:
        """The joint carry, placed on the mesh."""
        self.carry = self.joint.place(tree["joint"])


class SplitArenas(Strategy):
    """(P)FSP: each learner on half the arenas, against its opponents' pool (and scripts)."""

    def __init__(
        self, cfg: SelfPlayConfig, env: PursuitEvasion, prioritized: bool, initial: bool = False
    ):
        half = replace(cfg.train.ppo, num_envs=cfg.train.ppo.num_envs // 2)
        super().__init__(cfg, env, half)
        self.prioritized = prioritized
        """Draw members by the PFSP priority of the learner's win rate (else uniformly)."""
        self.initial = initial
        """Priorities from the win rates measured when each round starts (else running)."""
        self.held: dict[str, list[float]] = {}
        """The round-start win rates of each learner against each member (`initial`)."""
        self.trainers: dict[str, Trainer] = {}
        self.carry: dict[str, Any] = {}
        self.magnets: dict[str, dict | None] = {}
        """Each learner's magnet (its warm-up policy and weight, `ppo.update`), or None."""
        self.exploiters: dict[str, Trainer] = {}
        """Each main exploiter's trainer (`league.exploiter`), by the role it plays."""
        self.exploiter_carry: dict[str, Any] = {}

    def build(self, key: jax.Array, warm: dict[str, ppo.TrainState]) -> None:
        """One trainer per role, each against a pool of the other role."""
        t = self.cfg.train
        D.check_arenas(self.ppo.num_envs, self.mesh, "train.ppo.num_envs / 2 (one learner's)")
        for i, role in enumerate(ROLES):
            opp_role = other(role)
            opponent = PoolOpponent(t.policy(opp_role, deterministic=False, label=opp_role))
            if self.cfg.league.share(role) > 0:
                opponent = MixedOpponent(opponent, resolve(t.opponent_for(role)))
            trainer = Trainer(
                self.env, role, opponent, t.net, self.ppo, self.total_iterations, self.mesh
            )
            carry = trainer.init(jax.random.fold_in(key, i))
            self.trainers[role] = trainer
            self.carry[role] = trainer.place(carry.replace(train=self.restarted(warm[role])))
            weight = self.cfg.league.magnet_weight(role)
            magnet = None
            if weight > 0:
                magnet = {**policy_params(warm[role]), "coef": np.float32(weight)}
                magnet = D.place(magnet, D.replicated_layout(self.mesh, magnet))
            self.magnets[role] = magnet
        for i, role in enumerate(self.cfg.league.exploiter_roles()):
            # Its opponent is the other role's learner itself, sampling as it trains.
            target = t.policy(other(role), deterministic=False, label=other(role))
            ppo_cfg = self.ppo
            if not self.cfg.league.exploiter_symmetry:
                ppo_cfg = replace(ppo_cfg, symmetry_coef=0.0)
            trainer = Trainer(
                self._exploiter_env(role),
                role,
                target,
                t.net,
                ppo_cfg,
                self.total_iterations,
                self.mesh,
            )
            carry = trainer.init(jax.random.fold_in(key, len(ROLES) + i))
            if self.cfg.league.exploiter_init == "warmup":
                carry = trainer.place(carry.replace(train=self.restarted(warm[role])))
            self.exploiters[role] = trainer
            self.exploiter_carry[role] = carry

    def _exploiter_env(self, role: Role) -> PursuitEvasion:
        """The arenas `role`'s main exploiter trains in: an evader's pay the exit bonus."""
        bonus = self.cfg.league.exploiter_exit_bonus
        if role != "evader" or bonus <= 0.0:
            return self.env
        cfg = self.env.cfg
        return PursuitEvasion(replace(cfg, reward=replace(cfg.reward, exit_bonus=bonus)))

    def train_state(self, role: Role) -> ppo.TrainState:
        """The train state of `role`'s own trainer."""
        return self.carry[role].train

    def opponent_params(self, role: Role, pool: Pool, win_rates: WinRates | None) -> dict:
        """The stacked members of the other role's `pool` and the draw probabilities a learner
        of `role` faces now, with `win_rates` its record against each member."""
        probs = np.zeros(pool.capacity)
        if self.prioritized:
            if self.initial:
                x = np.asarray(self.held[role], np.float64)
                games = np.full(x.shape, self.cfg.league.initial_episodes)
            else:
                x, games = win_rates.estimate()
            probs[: pool.size] = sampling_probs(x, games, self.cfg.league)
        else:
            probs[: pool.size] = 1.0 / pool.size
        params = {
            "pool": pool.params,
            "probs": np.asarray(probs, np.float32),
            "share": np.float32(self.cfg.league.share(role)),
        }
        # Replicated on the mesh: every device's arenas draw from the whole pool.
        return D.place(params, D.replicated_layout(self.mesh, params))

    def step(self, values, pools, win_rates) -> dict[str, dict]:
        """Each learner's iteration on its own arenas."""
        out = {}
        for role in ROLES:
            params = self.opponent_params(role, pools[other(role)], win_rates[role])
            trainer, magnet = self.trainers[role], self.magnets[role]
            carry, metrics = trainer.iteration(self.carry[role], values, params, magnet)
            self.carry[role] = carry
            out[role] = D.to_host(metrics)
        return out

    def exploiter_step(self, values: dict[str, IterationValues]) -> dict[str, dict]:
        """Each main exploiter's iteration on its own arenas, against the current learner."""
        out = {}
        for role, trainer in self.exploiters.items():
            target = policy_params(self.train_state(other(role)))
            target = D.place(target, D.replicated_layout(self.mesh, target))
            self.exploiter_carry[role], metrics = trainer.iteration(
                self.exploiter_carry[role], values[role], target
            )
            out[role] = D.to_host(metrics)
        return out

    def exploiter_state(self, role: Role) -> ppo.TrainState:
        """The train state of `role`'s main exploiter."""
        return self.exploiter_carry[role].train

    def carries(self) -> dict[str, Any]:
        """Both trainers' carries, by role, and the exploiters' as `ROLE_exploiter`."""
        return {**self.carry, **{f"{r}_exploiter": c for r, c in self.exploiter_carry.items()}}

    def restore(self, tree: dict[str, Any]) -> None:
        """Both trainers' carries (and the exploiters'), placed on the mesh."""
        self.carry = {role: self.trainers[role].place(tree[role]) for role in ROLES}
        self.exploiter_carry = {
            role: t.place(tree[f"{role}_exploiter"]) for role, t in self.exploiters.items()
        }

    def log_fields(self, role: Role, pools: dict[str, Pool], win_rates: WinRates) -> dict:
        """The opponents' pool size and the learner's mean win rate against it."""
        x, _ = win_rates.estimate()
        return {
            f"{role}/pool_size": pools[other(role)].size,
            f"{role}/mean_win_rate": float(np.mean(x)),
        }

    def start_round(self, pools: dict[str, Pool], round_index: int) -> None:
        """`initial`: play each learner against every member of the other role's pool."""
        if not (self.prioritized and self.initial):
            return
        t, league = self.cfg.train, self.cfg.league
        randomization = curriculum_end(t)["randomization"]
        for role in ROLES:
            pool = pools[other(role)]
            opponents = PoolOpponent(t.policy(other(role), deterministic=True, label=other(role)))
            rates = versus_pool(
                self.env,
                t.policy(role, deterministic=True, label=role),
                policy_params(self.train_state(role)),
                opponents,
                pool.params,
                pool.size,
                league.initial_episodes,
                seed=t.seed + 1000 + round_index,
                randomization=randomization,
                mesh=self.mesh,
            )
            wins = outcome(rates.reshape(-1), league, role).reshape(rates.shape)
            self.held[role] = [float(x) for x in wins.mean(axis=1)]

    def state_dict(self) -> dict:
        """The held round-start win rates."""
        return {"held": self.held}

    def load_state_dict(self, state: dict) -> None:
        """The held round-start win rates."""
        self.held = {role: list(map(float, x)) for role, x in state.get("held", {}).items()}


def strategy_for(cfg: SelfPlayConfig, env: PursuitEvasion) -> Strategy:
    """The strategy of the config's regime: the one place that reads it."""
    if cfg.regime == "sp":
        return SharedRollout(cfg, env)
    pfsp = cfg.regime == "pfsp"
    return SplitArenas(
        cfg, env, prioritized=pfsp, initial=pfsp and cfg.league.win_rate == "initial"
    )
