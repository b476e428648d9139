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
   - pfsp: members drawn in proportion to f(x) of the learner's win rate x against each
           (`LeagueConfig.priority`): by default the paper's initial win rate, measured by a
           batched evaluation when the round starts and held for the round
           (`league.win_rate: initial`), or a running rate of training episodes (`running`).
   Each arena redraws its opponent when its episode ends. A round ends when both learners'
   mean outcome plateaus (windowed rule of `rl.curriculum.Plateau`) or after `round_frames`
   frames per role; then both current policies join their pools (warm-started onward: each
   round continues from the previous weights), and each is evaluated against the scripted
   opponent of the other role (`rounds.jsonl`, the paper's per-iteration table).
   With `league.exploiter` (FSP, PFSP), a role's main exploiter trains on its own arenas
   against the other role's current learner only, and joins its pool as `exploitN` too.
3. Refinement (`train.refine`, on by default): the paper's second reward stage, applied to the
   final policies as the last stage of the league: the same strategy for `train.refine.frames`
   frames per role, the smoothness weight ramped up to `refine.smooth_weight` under
   `refine.randomization`. The refined policies join the pools as "refined" (the ones to
   deploy) and are evaluated like a round. Only the finals are refined: the paper deploys
   them, and archived opponents need no smoothness, so per-round refinement would only cost.

The two arrangements are the strategies of :mod:`agilepe.league.strategy`; this loop, the
pools, win rates, plateaus, evaluation and checkpoints are the same for every regime.

A frozen opponent's samples never enter a learner's batch: each learner's `Trainer` batches
its own role's agents only. Frames are counted per role (the samples in that role's batches):
one SP frame feeds both learners, so at equal frames per role SP simulates half as much.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import jax
import numpy as np

from agilepe.config import ConfigError, dump_yaml, from_dict, load_yaml, to_dict
from agilepe.env import PursuitEvasion
from agilepe.env.pursuit_evasion import ADDED_STATE
from agilepe.env.roles import ROLES, Role, other
from agilepe.eval.match import play
from agilepe.eval.table import summarize
from agilepe.league.config import SelfPlayConfig, warmup_config
from agilepe.league.matchmaking import WinRates, outcome
from agilepe.league.pool import Pool
from agilepe.league.strategy import Strategy, strategy_for
from agilepe.policies import LearnedPolicy, params_from_state, policy_params, resolve
from agilepe.rl import checkpoint as C
from agilepe.rl import devices as D
from agilepe.rl.checkpoint import atomic_write
from agilepe.rl.curriculum import Curriculum, Plateau
from agilepe.rl.learner import IterationValues
from agilepe.rl.run import TrainRun, curriculum_end
from agilepe.rl.runlog import RunLogger

CONFIG_FILE = "league.yaml"
ROUNDS_FILE = "rounds.jsonl"
FORMAT = 1


@dataclass
class Side:
    """One learning role's league bookkeeping (its trainer lives in the strategy)."""

    role: Role
    win_rates: WinRates
    """Its record against each member of the other role's pool."""
    plateau: Plateau
    frames: int = 0
    round_frames: int = 0
    exploiter_frames: int = 0
    """Frames of the role's main exploiter (`league.exploiter`), if it has one."""
    exploiter_curriculum: Curriculum | None = None
    """A fresh exploiter's own curriculum (`league.exploiter_init: fresh`), else None."""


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
        self.strategy: Strategy = strategy_for(cfg, self.env)
        self.devices: int | None = None
        """A device count that replaced the stored one on resume (the warm-up follows it)."""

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
    def resume(cls, run_dir: str | Path, devices: int | None = None) -> LeagueRun:
        """Continue a league from its latest checkpoint (or its warm-up); `devices` replaces
        the stored `train.devices` (checkpoints do not depend on the device count)."""
        run_dir = Path(run_dir)
        if not (run_dir / CONFIG_FILE).exists():
            raise ConfigError(f"--resume {run_dir}: no league there (no {CONFIG_FILE})")
        cfg = load_yaml(SelfPlayConfig, run_dir / CONFIG_FILE)
        if devices is not None and devices != cfg.train.devices:
            cfg = _with_devices(cfg, devices)
            if D.is_primary():
                dump_yaml(cfg, run_dir / CONFIG_FILE)
        run = cls(cfg, run_dir)
        run.devices = devices
        if C.latest(run_dir) is not None:
            run._restore()
        return run

    def _build(self, warm_trains: dict) -> None:
        """The strategy's trainers warm-started from the warm-up, fresh sides, seeded pools."""
        self.strategy.build(jax.random.PRNGKey(self.cfg.train.seed + 1), warm_trains)
        for role in ROLES:
            p = Plateau(
                self.cfg.plateau_window, self.cfg.plateau_tolerance, self.cfg.plateau_min_iterations
            )
            self.sides[role] = Side(role, WinRates(self.cfg.league, role), p)
            if self._fresh_exploiter(role):
                self.sides[role].exploiter_curriculum = self._curriculum()
        cap = self.cfg.league.pool_capacity
        for role in ROLES:
            self.pools[role] = Pool.create(policy_params(self.train_state(role)), cap)

    def _fresh_exploiter(self, role: Role) -> bool:
        """`role` has a main exploiter that starts from fresh networks."""
        league = self.cfg.league
        return role in league.exploiter_roles() and league.exploiter_init == "fresh"

    def _curriculum(self, state: dict | None = None) -> Curriculum:
        """The train config's curriculum at its start (or continued from `state`)."""
        t = self.cfg.train
        if state is None:
            return Curriculum(t.curriculum, t.env.fov_half_angle)
        return Curriculum.from_state_dict(t.curriculum, t.env.fov_half_angle, state)

    def train_state(self, role: Role):
        """The current TrainState of `role`'s learner."""
        return self.strategy.train_state(role)

    def _warmup(self, on_iteration=None, should_stop=None) -> None:
        """Run (or finish) the warm-up, then seed both pools with its policies."""
        wdir = self.run_dir / "warmup"
        if C.latest(wdir) is None and not (wdir / "config.yaml").exists():
            warm = TrainRun.create(warmup_config(self.cfg), wdir)
        else:
            warm = TrainRun.resume(wdir, self.devices)
        if not warm.done:
            warm.train(on_iteration=on_iteration, should_stop=should_stop)
            if not warm.done:  # stopped: the warm-up checkpointed itself
                return
        self._build({ln.role: ln.carry.train for ln in warm.learners})
        for role in ROLES:
            self._archive(role, "iter0", parent="warmup")
        self._evaluate_round(0)
        self.strategy.start_round(self.pools, 1)
        self.save("round_000")

    def _archive(self, role: Role, name: str, parent: str | None, exploiter: bool = False) -> None:
        """Add the current `role` policy (or its main exploiter's) to its pool; the other
        side's win rates follow."""
        pool, side = self.pools[role], self.sides[role]
        opp = self.sides[other(role)]
        if pool.next_eviction() is not None:
            opp.win_rates.remove_member(pool.next_eviction())
        meta = {
            "name": name,
            "iteration": self.iteration,
            "frames": side.exploiter_frames if exploiter else side.frames,
            "curriculum": {"progress": 1.0, "phase": "league", "regime": self.cfg.regime},
            "parent": parent,
        }
        ts = self.strategy.exploiter_state(role) if exploiter else self.train_state(role)
        pool.add(policy_params(ts), meta)
        opp.win_rates.add_member()

    def _archive_exploiters(self, r: int | None = None) -> None:
        """Each main exploiter joins its role's pool as `exploitN` (N: the round just ended, or
        `r`)."""
        r, league = self.round if r is None else r, self.cfg.league
        first = "warmup" if league.exploiter_init == "warmup" else None  # None: from nothing
        for role in league.exploiter_roles():
            parent = f"exploit{r - 1}" if r > 1 else first
            self._archive(role, f"exploit{r}", parent, exploiter=True)

    # ----- the loop --------------------------------------------------------------------------

    @property
    def refining(self) -> bool:
        """The rounds are over and the final policies are in the reward refinement."""
        return self.cfg.train.refine.enabled and self.round == self.cfg.rounds

    def values(self) -> IterationValues:
        """League iterations run at the curriculum's end: nominal FOV, full randomization; the
        refinement ramps the smoothness weight up under its own randomization strength."""
        t = self.cfg.train
        v = {**curriculum_end(t), "opponent_speed": 1.0}
        if self.cfg.league.pinned_share >= 0.0:
            v["pinned_share"] = self.cfg.league.pinned_share
        smooth = t.env.reward.smooth
        if self.refining:
            r = t.refine
            done = min(s.round_frames for s in self.sides.values())
            ramp = min(done / max(r.ramp_fraction * r.frames, 1.0), 1.0)
            smooth += ramp * (r.smooth_weight - smooth)
            v["randomization"] = r.randomization
        return IterationValues.create(v, smooth)

    def step(self) -> dict:
        """One iteration of both learners; returns the logged row."""
        rates = {role: s.win_rates for role, s in self.sides.items()}
        values = self.values()
        metrics = self.strategy.step(values, self.pools, rates)
        row = {}
        for role in ROLES:
            row.update(self._record(role, metrics[role]))
        if not self.refining or self.cfg.league.exploiter_refine:
            ex = {r: self._exploiter_values(r, values) for r in self.cfg.league.exploiter_roles()}
            for role, m in self.strategy.exploiter_step(ex).items():
                row.update(self._record_exploiter(role, m))
        return row

    def _exploiter_values(self, role: Role, values: IterationValues) -> IterationValues:
        """A main exploiter's runtime values: the rounds' own, or its curriculum's (fresh)."""
        cur = self.sides[role].exploiter_curriculum
        if cur is None:
            return values
        return IterationValues.create(cur.values(), self.cfg.train.env.reward.smooth)

    def _record_exploiter(self, role: Role, metrics: dict) -> dict:
        """One iteration of `role`'s main exploiter: its frames and logged row."""
        if not all(np.isfinite(metrics[k]) for k in ("policy_loss", "value_loss")):
            raise FloatingPointError(f"the {role} exploiter diverged in round {self.round + 1}")
        side = self.sides[role]
        side.exploiter_frames += self.strategy.frames_per_iteration
        row = {f"{role}_exploiter/{k}": v for k, v in metrics.items()}
        row[f"{role}_exploiter/frames"] = side.exploiter_frames
        cur = side.exploiter_curriculum
        if cur is not None:
            fov = float(metrics["step_in_fov"])
            cur.update(side.exploiter_frames, fov if role == "pursuer" else 1.0 - fov)
            row[f"{role}_exploiter/curriculum_progress"] = cur.progress
        return row

    def _record(self, role: Role, metrics: dict) -> dict:
        """Fold one iteration's metrics into the side's counters, win rates and plateau."""
        side = self.sides[role]
        if not all(np.isfinite(metrics[k]) for k in ("policy_loss", "value_loss")):
            raise FloatingPointError(f"{role} diverged in round {self.round + 1}")
        result = np.zeros((0,))  # no per-episode detail: the opponent has no pool members
        if "episodes_detail" in metrics:
            detail = metrics.pop("episodes_detail")
            done = np.asarray(detail["done"], bool)
            rates = np.clip(np.asarray(detail["in_fov_rate"])[done], 0.0, 1.0)
            opp = np.asarray(detail["opponent"])[done].astype(np.int64)
            result = outcome(rates, self.cfg.league, role)
            pooled = opp >= 0  # −1: an episode against the scripted opponent
            if pooled.any():
                side.win_rates.update(opp[pooled], result[pooled])
        n = self.strategy.frames_per_iteration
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
        row.update(self.strategy.log_fields(role, self.pools, side.win_rates))
        return row

    def _refinement_midpoint(self) -> bool:
        """The iteration just run took the refinement past half its frames, and the exploiters
        go on training through it (`league.exploiter_refine`): they join their pools now."""
        league = self.cfg.league
        if not (self.refining and league.exploiter_refine and league.exploiter_roles()):
            return False
        half = self.cfg.train.refine.frames / 2
        done = min(s.round_frames for s in self.sides.values())
        return done - self.strategy.frames_per_iteration < half <= done

    def round_over(self) -> bool:
        """Both sides spent the round's frames, or both plateaued (the refinement runs its
        whole budget)."""
        if self.refining:
            budget = self.cfg.train.refine.frames
            return all(s.round_frames >= budget for s in self.sides.values())
        spent = all(s.round_frames >= self.cfg.round_frames for s in self.sides.values())
        flat = all(s.plateau.plateaued for s in self.sides.values())
        return spent or flat

    @property
    def stages(self) -> int:
        """Rounds, plus one for the refinement of the final policies."""
        return self.cfg.rounds + int(self.cfg.train.refine.enabled)

    @property
    def done(self) -> bool:
        """Every round (and the refinement) finished."""
        return bool(self.sides) and self.round >= self.stages

    def member_name(self, r: int) -> str:
        """The pool name of the policies archived at the end of round `r` (0: the warm-up)."""
        return "refined" if r > self.cfg.rounds else f"iter{r}"

    def train(self, on_iteration=None, max_iterations: int | None = None, should_stop=None) -> None:
        """Warm up if needed, then play rounds until done (or `max_iterations` more, or until
        `should_stop()` is true: then it checkpoints first)."""
        if not self.sides:
            self._warmup(on_iteration, should_stop)
            if not self.sides:
                return
        count = 0
        with RunLogger(self.run_dir, self.iteration, self.cfg.train.tensorboard) as log:
            while not self.done and (max_iterations is None or count < max_iterations):
                if should_stop is not None and should_stop():
                    self.save(f"iter_{self.iteration:08d}", keep=3)
                    break
                row = self.step()
                self.iteration += 1
                count += 1
                log.log(self.iteration, row)
                if on_iteration is not None:
                    on_iteration(row)
                if self._refinement_midpoint():
                    self._archive_exploiters(self.cfg.rounds + 1)
                    self.strategy.start_round(self.pools, self.round + 1)
                if self.round_over():
                    self.round += 1
                    name, parent = self.member_name(self.round), self.member_name(self.round - 1)
                    for role in ROLES:
                        self._archive(role, name, parent=parent)
                        self.sides[role].round_frames = 0
                        self.sides[role].plateau.reset()
                    if self.round <= self.cfg.rounds:
                        self._archive_exploiters()
                    self._evaluate_round(self.round)
                    if not self.done:
                        self.strategy.start_round(self.pools, self.round + 1)
                    self.save(f"round_{self.round:03d}")
                elif self.iteration % self.cfg.checkpoint_every == 0:
                    self.save(f"iter_{self.iteration:08d}", keep=3)

    # ----- evaluation against the scripted opponents -----------------------------------------

    def _evaluate_round(self, r: int) -> None:
        """The newest pursuer vs the scripted evader and the newest evader vs the scripted
        pursuer (deterministic, nominal dynamics; round 0 also the scripted pair, on the same
        initial conditions); appended to rounds.jsonl."""
        t = self.cfg.train
        env = self.env
        params = env.default_params().replace(randomization=np.float32(0.0))
        key = jax.random.PRNGKey(t.seed + 7)
        row: dict = {"round": r, "name": self.member_name(r), "iteration": self.iteration}
        for role in ROLES:
            policy = t.policy(role, deterministic=True, label=role)
            mine = policy_params(self.train_state(role))
            spec = t.opponent_for(role)
            scripted = resolve(spec)
            players = {role: (policy, mine), other(role): (scripted, None)}
            res = play(
                env,
                players["pursuer"][0],
                players["evader"][0],
                key,
                self.cfg.eval_episodes,
                pursuer_params=players["pursuer"][1],
                evader_params=players["evader"][1],
                env_params=params,
                mesh=self.strategy.mesh,
            )
            row[role] = {"opponent": spec, **summarize(res, env.cfg.sim.control_dt)}
            row[role]["frames"] = self.sides[role].frames
        if r == 0:  # the baseline column of the paper's tables: script against script
            res = play(
                env,
                resolve(t.pursuer_opponent),
                resolve(t.evader_opponent),
                key,
                self.cfg.eval_episodes,
                env_params=params,
                mesh=self.strategy.mesh,
            )
            row["scripted"] = summarize(res, env.cfg.sim.control_dt)
        path = self.run_dir / ROUNDS_FILE
        kept = [x for x in read_rounds(self.run_dir) if x["round"] < r]
        atomic_write(path, "".join(json.dumps(x) + "\n" for x in [*kept, row]).encode())

    # ----- checkpoints -----------------------------------------------------------------------

    def save(self, name: str, keep: int | None = None) -> Path:
        """The strategy's carries, both pools, win rates, plateaus and progress."""
        tree = {**self.strategy.carries(), "pools": {r: p.params for r, p in self.pools.items()}}
        tree = D.for_checkpoint(tree)
        meta = {
            "format": FORMAT,
            "kind": "league",
            "round": self.round,
            "iteration": self.iteration,
            "config": to_dict(self.cfg),
            "pools": {role: p.members() for role, p in self.pools.items()},
            "strategy": self.strategy.state_dict(),
            "sides": {
                role: {
                    "frames": s.frames,
                    "round_frames": s.round_frames,
                    "exploiter_frames": s.exploiter_frames,
                    "exploiter_curriculum": (
                        None
                        if s.exploiter_curriculum is None
                        else s.exploiter_curriculum.state_dict()
                    ),
                    "win_rates": s.win_rates.state_dict(),
                    "plateau": s.plateau.state_dict(),
                }
                for role, s in self.sides.items()
            },
        }
        return C.save(self.run_dir, name, tree, meta, keep=keep)

    def _restore(self) -> None:
        _, meta = C.load(self.run_dir)
        if meta.get("kind") != "league" or meta.get("format") != FORMAT:
            raise C.CheckpointError(f"{self.run_dir}: not an `agilepe league` checkpoint")
        stored = from_dict(SelfPlayConfig, meta["config"])
        if _with_devices(stored, self.cfg.train.devices) != self.cfg:  # the count may change
            raise C.CheckpointError(f"{self.run_dir}: {CONFIG_FILE} differs from the checkpoint's")
        warm = TrainRun.resume(self.run_dir / "warmup", self.devices)
        self._build({ln.role: ln.carry.train for ln in warm.learners})
        cap = self.cfg.league.pool_capacity
        pools = {role: p.params for role, p in self.pools.items()}
        like = {**self.strategy.carries(), "pools": pools}
        tree, meta = C.load(self.run_dir, like=like, added=ADDED_STATE)
        self.strategy.restore(tree)
        self.strategy.load_state_dict(meta.get("strategy", {}))
        for role, s in self.sides.items():
            m = meta["sides"][role]
            s.frames, s.round_frames = m["frames"], m["round_frames"]
            s.exploiter_frames = m.get("exploiter_frames", 0)
            if m.get("exploiter_curriculum") is not None:
                s.exploiter_curriculum = self._curriculum(m["exploiter_curriculum"])
            s.win_rates = WinRates.from_state_dict(m["win_rates"], self.cfg.league)
            s.plateau = Plateau.from_state_dict(m["plateau"])
            self.pools[role] = Pool.restore(tree["pools"][role], meta["pools"][role], cap)
        self.round, self.iteration = meta["round"], meta["iteration"]
        D.check_same_everywhere(self.iteration, "league iteration")


def _with_devices(cfg: SelfPlayConfig, devices: int) -> SelfPlayConfig:
    """`cfg` with `train.devices` replaced (validated: the arenas must still split)."""
    return replace(cfg, train=replace(cfg.train, devices=devices))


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
        params = params_from_state(raw["actor"], raw["obs_stats"], cfg.train.env, str(run_dir))
        pool = Pool.restore(params, meta["pools"][role], cap)
        out[role] = (cfg.train.policy(role, deterministic=True, label=role), pool)
    return cfg, out
