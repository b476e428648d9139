"""The bilateral self-play league (`agilepe league`): warm-up, then rounds of SP, FSP or PFSP.

    run = LeagueRun.create(cfg, "runs/NAME")     # or LeagueRun.resume("runs/NAME")
    run.train()

1. Warm-up: a `TrainRun` with `role: both` in `NAME/warmup` (the roles alternate iterations
   against the scripted opponents, under the online curriculum, until each plateaus or spends
   its budget). Its final policies become member "iter0" of each pool.
2. Rounds, at the curriculum's end (nominal FOV, full randomization).
   - sp:   one shared rollout in every arena, the current pursuer against the current evader,
           and both update from it each iteration (`rl.joint.JointTrainer`).
   For FSP and PFSP the arenas are split in halves: one trains the pursuer, the other the
   evader, each against frozen members of the other role's pool:
   - fsp:  members of the other role's pool, uniformly (the current policy is not a member);
   - pfsp: members drawn in proportion to f(x) of the learner's running win rate x against
           each (`LeagueConfig.priority`), updated from every finished episode.
   Each arena redraws its opponent when its episode ends. A round ends when both learners'
   mean outcome plateaus (windowed rule of `rl.curriculum.Plateau`) or after `round_frames`
   frames per role; then both current policies join their pools (warm-started onward: each
   round continues from the previous weights), and each is evaluated against the scripted
   opponent of the other role (`rounds.jsonl`, the paper's per-iteration table).

A frozen opponent's samples never enter a learner's batch: each learner's `Trainer` batches
its own role's agents only. Frames are counted per role (the samples in that role's batches):
one SP frame feeds both learners, so at equal frames per role SP simulates half as much.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.config import (
    ConfigError,
    Validated,
    bounded,
    choice,
    dump_yaml,
    from_dict,
    nested,
    to_dict,
)
from agilepe.control.registry import resolve
from agilepe.env import PursuitEvasion
from agilepe.league.matchmaking import LeagueConfig, WinRates, outcome, sampling_probs
from agilepe.league.opponent import MixedOpponent, PoolOpponent
from agilepe.league.pool import Pool
from agilepe.rl import checkpoint as C
from agilepe.rl.checkpoint import atomic_write
from agilepe.rl.config_train import TrainConfig
from agilepe.rl.curriculum import Plateau
from agilepe.rl.joint import JointTrainer
from agilepe.rl.policy import LearnedPolicy, params_from_state, policy_params
from agilepe.rl.run import TrainRun, curriculum_end
from agilepe.rl.runlog import RunLogger
from agilepe.rl.train import Curriculum as Values
from agilepe.rl.train import Trainer

ROLES = ("pursuer", "evader")
CONFIG_FILE = "league.yaml"
ROUNDS_FILE = "rounds.jsonl"
FORMAT = 1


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
        if self.regime == "sp" and self.league.scripted_share > 0:
            raise ConfigError(
                "league.scripted_share applies to fsp and pfsp: naive SP's arenas all play the "
                "two learners against each other"
            )


def warmup_config(cfg: SelfPlayConfig) -> TrainConfig:
    """The warm-up's TrainConfig: both roles, alternating, no reward refinement."""
    t = cfg.train
    return replace(t, role="both", refine=replace(t.refine, enabled=False))


@dataclass
class Side:
    """One learning role in the league."""

    role: str
    trainer: Trainer | None
    """Its own trainer on half the arenas (FSP, PFSP); None under SP's joint trainer."""
    carry: Any
    """Its trainer's carry; None under SP (the joint carry holds both train states)."""
    win_rates: WinRates
    plateau: Plateau
    frames: int = 0
    round_frames: int = 0


class LeagueRun:
    """A league run directory: warm-up, pools, rounds; resumable at any point."""

    def __init__(self, cfg: SelfPlayConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.env = PursuitEvasion(cfg.train.env)
        self.round = 0
        self.iteration = 0
        self.sides: dict[str, Side] = {}
        self.pools: dict[str, Pool] = {}
        self.joint: JointTrainer | None = None
        self.joint_carry: Any = None

    # ----- construction --------------------------------------------------------------------

    @classmethod
    def create(cls, cfg: SelfPlayConfig, run_dir: str | Path) -> LeagueRun:
        """A fresh league; refuses a directory that already holds a run."""
        run_dir = Path(run_dir)
        if (run_dir / CONFIG_FILE).exists():
            raise ConfigError(f"{run_dir} already holds a league: continue it with --resume")
        run_dir.mkdir(parents=True, exist_ok=True)
        dump_yaml(cfg, run_dir / CONFIG_FILE)
        return cls(cfg, run_dir)

    @classmethod
    def resume(cls, run_dir: str | Path) -> LeagueRun:
        """Continue a league from its latest checkpoint (or its warm-up)."""
        from agilepe.config import load_yaml

        run_dir = Path(run_dir)
        if not (run_dir / CONFIG_FILE).exists():
            raise ConfigError(f"--resume {run_dir}: no league there (no {CONFIG_FILE})")
        run = cls(load_yaml(SelfPlayConfig, run_dir / CONFIG_FILE), run_dir)
        if C.latest(run_dir) is not None:
            run._restore()
        return run

    def _policy(self, role: str) -> LearnedPolicy:
        t = self.cfg.train
        return LearnedPolicy(role, t.net, t.ppo, deterministic=False, label=role)

    def _build(self, warm_trains: dict) -> None:
        """Trainers warm-started from the warm-up's train states: SP's joint trainer on every
        arena, or one trainer per role on half the arenas each."""
        t = self.cfg.train
        key = jax.random.PRNGKey(t.seed + 1)
        ppo_cfg = t.ppo if self.cfg.regime == "sp" else replace(t.ppo, num_envs=t.ppo.num_envs // 2)
        iters = math.ceil(self.cfg.round_frames / (ppo_cfg.num_envs * ppo_cfg.num_steps))
        if self.cfg.regime == "sp":
            self.joint = JointTrainer(self.env, t.net, ppo_cfg, iters * self.cfg.rounds)
            self.joint_carry = self.joint.init(key, warm_trains)
        for i, role in enumerate(ROLES):
            trainer = carry = None
            if self.joint is None:
                other = "evader" if role == "pursuer" else "pursuer"
                opponent = PoolOpponent(self._policy(other))
                if self.cfg.league.scripted_share > 0:
                    spec = t.evader_opponent if role == "pursuer" else t.pursuer_opponent
                    opponent = MixedOpponent(opponent, resolve(spec))
                trainer = Trainer(self.env, role, opponent, t.net, ppo_cfg, iters * self.cfg.rounds)
                carry = trainer.init(jax.random.fold_in(key, i))
                carry = carry.replace(train=warm_trains[role])
            p = Plateau(
                self.cfg.plateau_window, self.cfg.plateau_tolerance, self.cfg.plateau_min_iterations
            )
            self.sides[role] = Side(role, trainer, carry, WinRates(self.cfg.league, role), p)
        cap = self.cfg.league.pool_capacity
        for role in ROLES:
            self.pools[role] = Pool.create(policy_params(self.train_state(role)), cap)

    def train_state(self, role: str):
        """The current TrainState of `role`'s learner."""
        if self.joint is not None:
            return self.joint_carry.trains[role]
        return self.sides[role].carry.train

    def _warmup(self, on_iteration=None) -> None:
        """Run (or finish) the warm-up, then seed both pools with its policies."""
        wdir = self.run_dir / "warmup"
        if C.latest(wdir) is None and not (wdir / "config.yaml").exists():
            warm = TrainRun.create(warmup_config(self.cfg), wdir)
        else:
            warm = TrainRun.resume(wdir)
        if not warm.done:
            warm.train(on_iteration=on_iteration)
        trains = {ln.role: ln.carry.train for ln in warm.learners}
        self._build(trains)
        for role in ROLES:
            self._archive(role, "iter0", parent="warmup")
        self._evaluate_round(0)
        self.save("round_000")

    # ----- matchmaking -----------------------------------------------------------------------

    def opponent_params(self, role: str) -> dict:
        """The stacked pool members and draw probabilities a learner of `role` faces now
        (FSP, PFSP; under SP the opponent is the other learner, in the same rollout)."""
        other = "evader" if role == "pursuer" else "pursuer"
        pool = self.pools[other]
        probs = np.zeros(pool.capacity)
        if self.cfg.regime == "fsp":
            probs[: pool.size] = 1.0 / pool.size
        else:
            x, games = self.sides[role].win_rates.estimate()
            probs[: pool.size] = sampling_probs(x, games, self.cfg.league)
        return {
            "pool": pool.params,
            "probs": jnp.asarray(probs, jnp.float32),
            "share": jnp.float32(self.cfg.league.scripted_share),
        }

    def _archive(self, role: str, name: str, parent: str) -> None:
        """Add the current `role` policy to its pool; the other side's win rates follow."""
        pool, side = self.pools[role], self.sides[role]
        other = self.sides["evader" if role == "pursuer" else "pursuer"]
        if pool.next_eviction() is not None:
            other.win_rates.remove_member(pool.next_eviction())
        meta = {
            "name": name,
            "iteration": self.iteration,
            "frames": side.frames,
            "curriculum": {"progress": 1.0, "phase": "league", "regime": self.cfg.regime},
            "parent": parent,
        }
        pool.add(policy_params(self.train_state(role)), meta)
        other.win_rates.add_member()

    # ----- the loop --------------------------------------------------------------------------

    def values(self) -> Values:
        """League iterations run at the curriculum's end: nominal FOV, full randomization."""
        t, f32 = self.cfg.train, np.float32
        end = curriculum_end(t)
        return Values(
            obs_half_angle=f32(end["obs_half_angle"]),
            randomization=f32(end["randomization"]),
            opponent_speed=f32(1.0),
            smooth_weight=f32(t.env.reward.smooth),
            spawn_scale=f32(end["spawn_scale"]),
        )

    def step(self) -> dict:
        """One iteration of both learners; returns the logged row."""
        cur = self.values()
        if self.joint is not None:
            self.joint_carry, metrics = self.joint.iteration(self.joint_carry, cur)
            metrics = jax.device_get(metrics)
            row = {}
            for role in ROLES:
                row.update(self._record(role, metrics[role], self.joint.ppo))
            return row
        row = {}
        for role in ROLES:
            side = self.sides[role]
            side.carry, metrics = side.trainer.iteration(
                side.carry, cur, self.opponent_params(role)
            )
            row.update(self._record(role, jax.device_get(metrics), side.trainer.ppo))
        return row

    def _record(self, role: str, metrics: dict, ppo_cfg) -> dict:
        """Fold one iteration's metrics into the side's counters, win rates and plateau."""
        side = self.sides[role]
        if not all(np.isfinite(metrics[k]) for k in ("policy_loss", "value_loss")):
            raise FloatingPointError(f"{role} diverged in round {self.round + 1}")
        result = np.zeros((0,))  # SP keeps no win rates: its opponent is the other learner
        if "episodes_detail" in metrics:
            detail = metrics.pop("episodes_detail")
            done = np.asarray(detail["done"], bool)
            rates = np.clip(np.asarray(detail["in_fov_rate"])[done], 0.0, 1.0)
            opp = np.asarray(detail["opponent"])[done].astype(np.int64)
            result = outcome(rates, self.cfg.league, role)
            pooled = opp >= 0  # −1: an episode against the scripted opponent
            if pooled.any():
                side.win_rates.update(opp[pooled], result[pooled])
        n = ppo_cfg.num_envs * ppo_cfg.num_steps
        side.frames += n
        side.round_frames += n
        # The per-step outcome proxy is always available; episodes finish only now and then.
        fov = float(metrics["step_in_fov"])
        side.plateau.update(fov if role == "pursuer" else 1.0 - fov)
        row = {f"{role}/{k}": v for k, v in metrics.items()}
        row[f"{role}/round"] = self.round + 1
        row[f"{role}/frames"] = side.frames
        if result.size:  # omitted when no episode ended (never a NaN in the logs)
            row[f"{role}/episode_outcome"] = float(result.mean())
        if self.cfg.regime != "sp":
            x, _ = side.win_rates.estimate()
            row[f"{role}/pool_size"] = self.pools["evader" if role == "pursuer" else "pursuer"].size
            row[f"{role}/mean_win_rate"] = float(np.mean(x))
        return row

    def round_over(self) -> bool:
        """Both sides spent the round's frames, or both plateaued."""
        spent = all(s.round_frames >= self.cfg.round_frames for s in self.sides.values())
        flat = all(s.plateau.plateaued for s in self.sides.values())
        return spent or flat

    @property
    def done(self) -> bool:
        """Every round finished."""
        return bool(self.sides) and self.round >= self.cfg.rounds

    def train(self, on_iteration=None, max_iterations: int | None = None) -> None:
        """Warm up if needed, then play rounds until done (or `max_iterations` more)."""
        if not self.sides:
            self._warmup(on_iteration)
        count = 0
        with RunLogger(self.run_dir, self.iteration, self.cfg.train.tensorboard) as log:
            while not self.done and (max_iterations is None or count < max_iterations):
                row = self.step()
                self.iteration += 1
                count += 1
                log.log(self.iteration, row)
                if on_iteration is not None:
                    on_iteration(row)
                if self.round_over():
                    self.round += 1
                    for role in ROLES:
                        self._archive(role, f"iter{self.round}", parent=f"iter{self.round - 1}")
                        self.sides[role].round_frames = 0
                        self.sides[role].plateau.reset()
                    self._evaluate_round(self.round)
                    self.save(f"round_{self.round:03d}")
                elif self.iteration % self.cfg.checkpoint_every == 0:
                    self.save(f"iter_{self.iteration:08d}", keep=3)

    # ----- evaluation against the scripted opponents -----------------------------------------

    def _evaluate_round(self, r: int) -> None:
        """The newest pursuer vs the scripted evader and the newest evader vs the scripted
        pursuer (deterministic, nominal dynamics); appended to rounds.jsonl."""
        from agilepe.eval.match import play
        from agilepe.eval.table import summarize

        t = self.cfg.train
        env = self.env
        params = env.default_params().replace(randomization=np.float32(0.0))
        key = jax.random.PRNGKey(t.seed + 7)
        row: dict = {"round": r, "name": f"iter{r}", "iteration": self.iteration}
        for role in ROLES:
            policy = replace(self._policy(role), deterministic=True)
            mine = policy_params(self.train_state(role))
            spec = t.evader_opponent if role == "pursuer" else t.pursuer_opponent
            scripted = resolve(spec)
            if role == "pursuer":
                res = play(
                    env,
                    policy,
                    scripted,
                    key,
                    self.cfg.eval_episodes,
                    pursuer_params=mine,
                    env_params=params,
                )
            else:
                res = play(
                    env,
                    scripted,
                    policy,
                    key,
                    self.cfg.eval_episodes,
                    evader_params=mine,
                    env_params=params,
                )
            row[role] = {"opponent": spec, **summarize(res, env.cfg.sim.control_dt)}
        path = self.run_dir / ROUNDS_FILE
        kept = [x for x in read_rounds(self.run_dir) if x["round"] < r]
        atomic_write(path, "".join(json.dumps(x) + "\n" for x in [*kept, row]).encode())

    # ----- checkpoints -----------------------------------------------------------------------

    def save(self, name: str, keep: int | None = None) -> Path:
        """Both sides' carries, both pools, win rates, plateaus and progress."""
        tree = {**self._carries(), "pools": {role: p.params for role, p in self.pools.items()}}
        meta = {
            "format": FORMAT,
            "kind": "league",
            "round": self.round,
            "iteration": self.iteration,
            "config": to_dict(self.cfg),
            "pools": {role: p.members() for role, p in self.pools.items()},
            "sides": {
                role: {
                    "frames": s.frames,
                    "round_frames": s.round_frames,
                    "win_rates": s.win_rates.state_dict(),
                    "plateau": s.plateau.state_dict(),
                }
                for role, s in self.sides.items()
            },
        }
        return C.save(self.run_dir, name, tree, meta, keep=keep)

    def _carries(self) -> dict:
        """What continues from one iteration to the next: the joint carry, or one per side."""
        if self.joint is not None:
            return {"joint": self.joint_carry}
        return {role: s.carry for role, s in self.sides.items()}

    def _restore(self) -> None:
        _, meta = C.load(self.run_dir)
        if meta.get("kind") != "league" or meta.get("format") != FORMAT:
            raise C.CheckpointError(f"{self.run_dir}: not an `agilepe league` checkpoint")
        stored = from_dict(SelfPlayConfig, meta["config"])
        if stored != self.cfg:
            raise C.CheckpointError(f"{self.run_dir}: {CONFIG_FILE} differs from the checkpoint's")
        warm = TrainRun.resume(self.run_dir / "warmup")
        self._build({ln.role: ln.carry.train for ln in warm.learners})
        cap = self.cfg.league.pool_capacity
        like = {**self._carries(), "pools": {role: p.params for role, p in self.pools.items()}}
        tree, meta = C.load(self.run_dir, like=like)
        if self.joint is not None:
            self.joint_carry = tree["joint"]
        for role, s in self.sides.items():
            m = meta["sides"][role]
            if self.joint is None:
                s.carry = tree[role]
            s.frames, s.round_frames = m["frames"], m["round_frames"]
            s.win_rates = WinRates.from_state_dict(m["win_rates"], self.cfg.league)
            s.plateau = Plateau.from_state_dict(m["plateau"])
            self.pools[role] = Pool.restore(tree["pools"][role], meta["pools"][role], cap)
        self.round, self.iteration = meta["round"], meta["iteration"]


def read_rounds(run_dir: str | Path) -> list[dict]:
    """The per-round evaluations of a league (rounds.jsonl), oldest first."""
    path = Path(run_dir) / ROUNDS_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def load_pools(run_dir: str | Path) -> tuple[SelfPlayConfig, dict[str, tuple[LearnedPolicy, Pool]]]:
    """(config, {role: (deterministic policy, pool)}) of a league's latest checkpoint."""
    tree, meta = C.load(run_dir)
    if meta.get("kind") != "league":
        raise C.CheckpointError(f"{run_dir}: not an `agilepe league` run")
    cfg = from_dict(SelfPlayConfig, meta["config"])
    cap = cfg.league.pool_capacity
    out = {}
    for role in ROLES:
        raw = tree["pools"][role]
        params = params_from_state(raw["actor"], raw["obs_stats"])
        pool = Pool.restore(params, meta["pools"][role], cap)
        t = cfg.train
        out[role] = (LearnedPolicy(role, t.net, t.ppo, deterministic=True, label=role), pool)
    return cfg, out
