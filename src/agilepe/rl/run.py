"""The outer training loop of `agilepe train`: stages, curriculum, logs, checkpoints, resume.

    run = TrainRun.create(cfg, "runs/NAME")      # or TrainRun.resume("runs/NAME")
    run.train()                                   # until every stage of every role is done

Each learning role has its own jitted :class:`Trainer` against its fixed opponent. Stage one
runs the online curriculum until its frame budget is spent or (after the curriculum ends) the
role's metric plateaus; with `role: both` the two roles alternate iterations, which is the
paper's warm-up. Stage two (reward refinement) warm-starts from stage one under full actuator
noise and ramps the smoothness weight up. The checkpoints `stage1` and `final` are kept.

Everything a resumed run needs is in the checkpoint: the whole training carry (parameters,
optimizer and normalizer state, arenas, opponent memory, PRNG key) and, in its metadata, the
iteration, each role's frames, stage, curriculum and plateau state, and the config. So a run
killed at any moment and resumed reaches the same parameters as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np

from agilepe.config import ConfigError, dump_yaml, from_dict, load_yaml, to_dict
from agilepe.env import PursuitEvasion
from agilepe.env.pursuit_evasion import ADDED_STATE
from agilepe.env.roles import other
from agilepe.policies import Policy, params_from_state, resolve
from agilepe.policies.pool import newest_main
from agilepe.rl import checkpoint as C
from agilepe.rl import devices as D
from agilepe.rl.config_train import TrainConfig
from agilepe.rl.curriculum import Curriculum, Plateau
from agilepe.rl.learner import IterationValues
from agilepe.rl.runlog import RunLogger
from agilepe.rl.train import Trainer

CONFIG_FILE = "config.yaml"
FORMAT = 1
"""Version of the checkpoint metadata layout written by this module."""


def metric_of(role: str, step_in_fov: float) -> float:
    """The number a role improves (higher is better): in-FOV rate, or 1 − it for an evader."""
    return step_in_fov if role == "pursuer" else 1.0 - step_in_fov


def load_learned(run_dir: str | Path, role: str, deterministic: bool = True) -> tuple:
    """(LearnedPolicy, params, TrainConfig) of `role` from a run's latest checkpoint (or from
    the checkpoint file `run_dir` names)."""
    tree, meta = C.load(run_dir)
    cfg = config_of(meta, run_dir)
    if role not in tree:
        have = ", ".join(sorted(tree)) or "none"
        raise ConfigError(f"{run_dir} holds no {role} (its learning roles: {have})")
    ts = tree[role]["train"]
    params = params_from_state(ts["actor_params"], ts["obs_stats"], cfg.env, str(run_dir))
    return cfg.policy(role, deterministic, label=str(run_dir)), params, cfg


SPEC_HELP = (
    "scripted:<name>[:omniscient], a train run RUN (its latest checkpoint), RUN@CHECKPOINT "
    "(e.g. RUN@stage1), a .ckpt file, a league LEAGUE (its newest member) or "
    "LEAGUE@ROLE:MEMBER (e.g. runs/L@pursuer:iter3)"
)
"""What a policy named on the command line can be (eval, replay, train --opponent)."""


def split_spec(spec: str) -> tuple[Path, str | None]:
    """(path, selector) of `PATH[@SELECTOR]`; a path that exists as written is never split."""
    if Path(spec).exists() or "@" not in spec:
        return Path(spec), None
    path, _, selector = spec.rpartition("@")
    return Path(path), selector


def _league_member(path: Path, role: str, selector: str | None, flag: str):
    """(params, TrainConfig, member name) of a league's archived member of `role`."""
    if C.latest(path) is None:
        raise ConfigError(
            f"{flag} {path}: the league has no archived members yet (its warm-up is still "
            f"running); name the warm-up's policy instead: {path / 'warmup'}"
        )
    tree, meta = C.load(path)
    if meta.get("kind") != "league" or "pools" not in meta:
        raise C.CheckpointError(f"{path}: not an `agilepe league` checkpoint")
    members = [m["name"] for m in meta["pools"][role]]
    name = selector
    if selector is not None and ":" in selector:
        want, name = selector.split(":", 1)
        if want != role:
            raise ConfigError(
                f"{flag} {path}@{selector}: names a {want}, but {flag} needs a {role}"
            )
    if name is None:
        name = newest_main(members)
    if name not in members:
        raise ConfigError(
            f"{flag} {path}@{selector}: no {role} member {name!r} in the league "
            f"(its {role}s: {', '.join(members)})"
        )
    try:
        cfg = from_dict(TrainConfig, meta["config"]["train"])
    except (ConfigError, KeyError) as e:
        raise C.CheckpointError(f"{path}: its stored config is not valid here: {e}") from None
    raw = tree["pools"][role]
    stacked = params_from_state(raw["actor"], raw["obs_stats"], cfg.env, str(path))
    slot = members.index(name)
    return jax.tree.map(lambda x: x[slot], stacked), cfg, name


def load_spec(spec: str, role: str, deterministic: bool = True, flag: str | None = None):
    """(policy, params, TrainConfig | None) of a command-line policy name (see `SPEC_HELP`).

    Scripted policies have no params and no TrainConfig. Every failure is a ConfigError (or
    CheckpointError) that names `flag` and what exists instead.
    """
    flag = flag or f"--{role}"
    if spec.startswith("scripted:"):
        policy = resolve(spec)
        if policy.role != role:
            raise ConfigError(
                f"{flag} {spec}: is a scripted {policy.role}, but {flag} needs a {role}"
            )
        return policy, None, None
    path, selector = split_spec(spec)
    if not path.exists():
        raise ConfigError(
            f"{flag} {path}: no such directory (expected {SPEC_HELP}; "
            "`agilepe list-opponents` lists the scripted ones)"
        )
    if path.is_file():
        if path.suffix != ".ckpt" or selector is not None:
            raise ConfigError(f"{flag} {spec}: a file, but not a checkpoint (.ckpt)")
        policy, params, cfg = load_learned(path, role, deterministic)
        return cfg.policy(role, deterministic, label=spec), params, cfg
    if (path / "league.yaml").is_file():
        params, cfg, name = _league_member(path, role, selector, flag)
        label = f"{path}@{role}:{name}"
        return cfg.policy(role, deterministic, label=label), params, cfg
    if not (path / CONFIG_FILE).is_file() and C.latest(path) is None:
        raise ConfigError(f"{flag} {path}: not a run directory (no {CONFIG_FILE}, no checkpoints)")
    target: Path = path
    if selector is not None:
        target = C.checkpoint_dir(path) / f"{selector.removesuffix('.ckpt')}.ckpt"
        if not target.is_file():
            have = ", ".join(p.stem for p in C.list_checkpoints(path)) or "none"
            raise ConfigError(f"{flag} {spec}: no checkpoint {selector!r} (the run has: {have})")
    elif C.latest(path) is None:
        raise ConfigError(f"{flag} {path}: the run has no checkpoint yet")
    policy, params, cfg = load_learned(target, role, deterministic)
    return cfg.policy(role, deterministic, label=spec), params, cfg


def config_of(meta: dict, where: Any) -> TrainConfig:
    """The TrainConfig stored in a checkpoint's metadata, with a clear error if unusable."""
    if meta.get("format") != FORMAT or "config" not in meta:
        raise C.CheckpointError(f"{where}: not an `agilepe train` checkpoint (format {FORMAT})")
    try:
        return from_dict(TrainConfig, meta["config"])
    except ConfigError as e:
        raise C.CheckpointError(f"{where}: its stored config is not valid here: {e}") from None


def with_devices(cfg: TrainConfig, devices: int | None, run_dir: Path) -> TrainConfig:
    """`cfg` with `devices` in place of its stored device count (written to config.yaml)."""
    from dataclasses import replace

    if devices is None or devices == cfg.devices:
        return cfg
    cfg = replace(cfg, devices=devices)  # validated again: num_envs must still split
    if D.is_primary():
        C.atomic_write(run_dir / CONFIG_FILE, yaml_text(cfg).encode())
    return cfg


def yaml_text(cfg: TrainConfig) -> str:
    """The YAML text `dump_yaml` writes for a config."""
    import yaml

    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def curriculum_end(cfg: TrainConfig) -> dict[str, float]:
    """Curriculum values once it has finished (progress 1): what stage two and the league use."""
    return Curriculum(cfg.curriculum, cfg.env.fov_half_angle).values_at(1.0)


def make_opponent(spec: str, role: str) -> tuple[Policy, Any]:
    """(policy, params) for an opponent spec (`SPEC_HELP`), acting stochastically."""
    field = "evader_opponent" if role == "evader" else "pursuer_opponent"
    policy, params, _ = load_spec(spec, role, deterministic=False, flag=field)
    return policy, params


@dataclass
class RoleRun:
    """One learning role: its trainer, carry, curriculum and progress (Python side)."""

    role: str
    trainer: Trainer
    carry: Any
    opp_params: Any
    curriculum: Curriculum
    plateau: Plateau
    stage: int = 1
    """1 (curriculum), 2 (refinement) or 3 (done)."""
    frames: int = 0
    """Frames trained in total."""
    stage_frames: int = 0
    """Frames trained in the current stage."""
    converged: bool = False
    last: dict = field(default_factory=dict)

    def meta(self) -> dict:
        """JSON-able progress for the checkpoint."""
        return {
            "stage": self.stage,
            "frames": self.frames,
            "stage_frames": self.stage_frames,
            "converged": self.converged,
            "curriculum": self.curriculum.state_dict(),
            "plateau": self.plateau.state_dict(),
        }


class TrainRun:
    """A training run in a directory: create or resume it, then `train()`."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, learners: list[RoleRun], iteration: int):
        self.cfg = cfg
        self.run_dir = run_dir
        self.learners = learners
        self.iteration = iteration
        self._saved: tuple[int, Path] | None = None
        """(iteration, path) of the newest checkpoint this object wrote."""

    # ----- construction --------------------------------------------------------------------

    @staticmethod
    def _learners(cfg: TrainConfig) -> list[RoleRun]:
        mesh = D.arena_mesh(cfg.devices)
        D.check_arenas(cfg.ppo.num_envs, mesh)
        env = PursuitEvasion(cfg.env)
        key = jax.random.PRNGKey(cfg.seed)
        out = []
        stage1 = math.ceil(cfg.frames / cfg.frames_per_iteration)
        stage2 = (
            math.ceil(cfg.refine.frames / cfg.frames_per_iteration) if cfg.refine.enabled else 0
        )
        for i, role in enumerate(cfg.roles):
            opponent, opp_params = make_opponent(cfg.opponent_for(role), other(role))
            trainer = Trainer(env, role, opponent, cfg.net, cfg.ppo, stage1 + stage2, mesh)
            carry = trainer.init(jax.random.fold_in(key, i))
            cur = Curriculum(cfg.curriculum, cfg.env.fov_half_angle)
            c = cfg.convergence
            plateau = Plateau(c.window, c.tolerance, c.min_iterations)
            out.append(RoleRun(role, trainer, carry, opp_params, cur, plateau))
        return out

    @classmethod
    def create(cls, cfg: TrainConfig, run_dir: str | Path) -> TrainRun:
        """A fresh run; refuses a directory that already holds one (nothing is overwritten)."""
        run_dir = Path(run_dir)
        if C.latest(run_dir) is not None or (run_dir / CONFIG_FILE).exists():
            raise ConfigError(
                f"{run_dir} already holds a run: continue it with --resume {run_dir}, "
                "or choose another --out"
            )
        learners = cls._learners(cfg)  # loads the opponents: a bad one fails before any write
        run_dir.mkdir(parents=True, exist_ok=True)
        dump_yaml(cfg, run_dir / CONFIG_FILE)
        return cls(cfg, run_dir, learners, 0)

    @classmethod
    def resume(cls, run_dir: str | Path, devices: int | None = None) -> TrainRun:
        """Continue a run from its latest checkpoint (or from scratch if it has none yet).

        `devices` replaces the stored `devices` (checkpoints do not depend on the device
        count); the new count is written to config.yaml and into the next checkpoints.
        """
        run_dir = Path(run_dir)
        path = C.latest(run_dir)
        if path is None:
            if not (run_dir / CONFIG_FILE).exists():
                raise ConfigError(f"--resume {run_dir}: no run there (no {CONFIG_FILE})")
            cfg = with_devices(load_yaml(TrainConfig, run_dir / CONFIG_FILE), devices, run_dir)
            return cls(cfg, run_dir, cls._learners(cfg), 0)
        _, meta = C.load(path)
        cfg = with_devices(config_of(meta, path), devices, run_dir)
        learners = cls._learners(cfg)
        like = {ln.role: ln.carry for ln in learners}
        tree, meta = C.load(path, like=like, added=ADDED_STATE)
        for ln in learners:
            m = meta["learners"][ln.role]
            ln.carry = ln.trainer.place(tree[ln.role])
            ln.stage, ln.frames, ln.stage_frames = m["stage"], m["frames"], m["stage_frames"]
            ln.converged = m["converged"]
            ln.curriculum = Curriculum.from_state_dict(
                cfg.curriculum, cfg.env.fov_half_angle, m["curriculum"]
            )
            ln.plateau = Plateau.from_state_dict(m["plateau"])
        run = cls(cfg, run_dir, learners, int(meta["iteration"]))
        D.check_same_everywhere(run.iteration, "iteration")  # several hosts: one state
        run._saved = (run.iteration, path)
        return run

    # ----- the loop ----------------------------------------------------------------------------

    def stage_budget(self, stage: int) -> int:
        """Frames of `stage` per role."""
        return self.cfg.frames if stage == 1 else self.cfg.refine.frames

    @property
    def done(self) -> bool:
        """Every role finished every stage."""
        return all(ln.stage == 3 for ln in self.learners)

    @property
    def phase(self) -> int:
        """The stage all roles are in: stage two starts when every role finished stage one."""
        return min(ln.stage for ln in self.learners)

    def values(self, ln: RoleRun) -> tuple[IterationValues, dict]:
        """The runtime values of a learner's next iteration (and their log form)."""
        cfg = self.cfg
        smooth = cfg.env.reward.smooth
        if ln.stage == 1:
            v = ln.curriculum.values()
        else:  # the curriculum's end, under the refinement's noise, with a smoothness ramp
            v = {**curriculum_end(cfg), "randomization": cfg.refine.randomization}
            r = cfg.refine
            t = min(ln.stage_frames / max(r.ramp_fraction * r.frames, 1.0), 1.0)
            smooth += t * (r.smooth_weight - smooth)
        log = {**v, "smooth_weight": smooth, "progress": ln.curriculum.progress}
        log["obs_half_angle_deg"] = math.degrees(v["obs_half_angle"])
        return IterationValues.create(v, smooth), log

    def step(self, ln: RoleRun) -> dict:
        """One iteration of one learner, then its stage bookkeeping; returns the logged row."""
        vals, cur_log = self.values(ln)
        t0 = time.perf_counter()
        carry, metrics = ln.trainer.iteration(ln.carry, vals, ln.opp_params)
        metrics = D.to_host(metrics)
        dt = time.perf_counter() - t0
        if not all(np.isfinite(metrics[k]) for k in ("policy_loss", "value_loss", "reward/total")):
            raise FloatingPointError(
                f"{ln.role} training diverged at iteration {self.iteration} (non-finite loss); "
                f"the last good checkpoint is {C.latest(self.run_dir)}"
            )
        ln.carry = carry
        n = self.cfg.frames_per_iteration
        ln.frames += n
        ln.stage_frames += n
        self.iteration += 1
        metric = metric_of(ln.role, float(metrics["step_in_fov"]))
        if ln.stage == 1:
            at_full = ln.curriculum.progress >= 1.0  # this iteration ran at the curriculum's end
            ln.curriculum.update(ln.stage_frames, metric)
            if at_full:
                ln.plateau.update(metric)
                if self.cfg.convergence.enabled and ln.plateau.plateaued:
                    ln.converged = True
        row = {f"{ln.role}/{k}": v for k, v in metrics.items()}
        row.update({f"{ln.role}/curriculum/{k}": v for k, v in cur_log.items()})
        row[f"{ln.role}/metric"] = metric
        row[f"{ln.role}/frames"] = ln.frames
        row[f"{ln.role}/stage"] = ln.stage
        row["fps"] = n / dt
        if ln.stage_frames >= self.stage_budget(ln.stage) or ln.converged and ln.stage == 1:
            ln.stage = 2 if ln.stage == 1 and self.cfg.refine.enabled else 3
            ln.stage_frames = 0
        ln.last = row
        return row

    def save(self, name: str, keep: int | None = None) -> Path:
        """Checkpoint every learner's carry and the run's progress under `name`."""
        meta = {
            "format": FORMAT,
            "iteration": self.iteration,
            "config": to_dict(self.cfg),
            "learners": {ln.role: ln.meta() for ln in self.learners},
        }
        tree = D.for_checkpoint({ln.role: ln.carry for ln in self.learners})
        path = C.save(self.run_dir, name, tree, meta, keep=keep)
        self._saved = (self.iteration, path)
        return path

    def train(
        self,
        max_iterations: int | None = None,
        on_iteration: Callable[[dict], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> None:
        """Iterate until done (or for `max_iterations` more iterations); logs and checkpoints.

        `should_stop` is polled after each round of iterations (one per learning role, with
        their checkpoints written); when it returns true the run checkpoints at once and
        returns, so a stop request (Ctrl-C, SIGTERM) loses nothing and resumes bit for bit.
        """
        cfg = self.cfg
        done_here = 0
        with RunLogger(self.run_dir, self.iteration, cfg.tensorboard) as log:
            while not self.done and (max_iterations is None or done_here < max_iterations):
                if should_stop is not None and should_stop():
                    self.checkpoint_now()
                    break
                phase = self.phase
                for ln in self.learners:
                    if ln.stage != phase:
                        continue  # waits for the other role to finish this stage
                    row = self.step(ln)
                    log.log(self.iteration, row)
                    done_here += 1
                    if on_iteration is not None:
                        on_iteration(row)
                    if self.iteration % cfg.checkpoint_every == 0:
                        self.save(f"iter_{self.iteration:08d}", keep=cfg.keep_checkpoints)
                if phase == 1 and self.phase > 1:
                    self.save("stage1")
                if self.done:
                    self.save("final")
            log.flush()

    def checkpoint_now(self) -> Path:
        """A periodic checkpoint of the current iteration, unless `latest` already holds it."""
        if self._saved is not None and self._saved[0] == self.iteration:
            return self._saved[1]
        return self.save(f"iter_{self.iteration:08d}", keep=self.cfg.keep_checkpoints)

    def set_stage_one_frames(self, frames: int) -> str:
        """Change the stage-one budget of a resumed run where that is safe; returns a note.

        Safe means: every role is still in stage one and has trained at most `frames`, and
        the learning rate is constant (a decaying schedule's horizon is fixed at the start).
        The new budget is written to config.yaml and into a checkpoint of the current
        iteration, so a later plain `--resume` keeps it.
        """
        old = self.cfg.frames
        if frames == old:
            return f"stage-one budget unchanged ({old} frames per role)"
        if self.done:
            raise ConfigError(
                f"--frames {frames}: the run finished at iteration {self.iteration}; "
                "its budget cannot change (start a new run)"
            )
        if any(ln.stage > 1 for ln in self.learners):
            raise ConfigError(
                f"--frames {frames}: stage one already ended (at {old} frames per role); "
                "the budget of a finished stage cannot change"
            )
        spent = max(ln.stage_frames for ln in self.learners)
        if frames < spent:
            raise ConfigError(
                f"--frames {frames}: the run has already trained {spent} frames of stage one; "
                f"--frames must be at least that (or drop it to keep {old})"
            )
        if self.cfg.ppo.lr_schedule != "constant":
            raise ConfigError(
                f"--frames {frames}: ppo.lr_schedule = {self.cfg.ppo.lr_schedule} decays the "
                f"learning rate over the stored budget ({old} frames); it cannot change on "
                "--resume (start a new run)"
            )
        from dataclasses import replace

        self.cfg = replace(self.cfg, frames=frames)
        C.atomic_write(self.run_dir / CONFIG_FILE, yaml_text(self.cfg).encode())
        if C.latest(self.run_dir) is not None:
            self.save(f"iter_{self.iteration:08d}", keep=self.cfg.keep_checkpoints)
        return f"stage-one budget changed from {old} to {frames} frames per role"

    def total_frames(self) -> int:
        """Frames of every stage of every role, if no role converges early."""
        per_role = self.cfg.frames + (self.cfg.refine.frames if self.cfg.refine.enabled else 0)
        return per_role * len(self.learners)

    def frames_done(self) -> int:
        """Frames trained so far, counting a converged role's skipped frames as done."""
        total = 0
        for ln in self.learners:
            s1, s2 = self.cfg.frames, self.cfg.refine.frames if self.cfg.refine.enabled else 0
            if ln.stage == 1:
                total += ln.stage_frames
            elif ln.stage == 2:
                total += s1 + ln.stage_frames
            else:
                total += s1 + s2
        return total
