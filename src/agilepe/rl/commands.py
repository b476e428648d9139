"""`agilepe train`: the command-line side of training (progress bar, resume, Ctrl-C, SIGTERM)."""

from __future__ import annotations

import argparse
import sys
import time

from agilepe.cli_support import check_out_dir, check_run_dir, integer, run_to_end
from agilepe.cli_support import seed as seed_type
from agilepe.config import SECTIONS, ConfigError, require_full_paths
from agilepe.rl.config_train import TrainConfig, load_config, presets

DEFAULT_PRESET = "quick"
MAX_DEVICES = 65_536
"""Largest `--devices` (the bound of `train.devices`)."""

devices_type = integer(0, MAX_DEVICES)
"""argparse type of --devices: 0 (every device) or a count."""


def devices_text(devices: int) -> str:
    """How many devices a run splits its arenas over, and of which kind, for the start line."""
    from agilepe.rl import devices as D

    n = D.resolve_count(devices)
    import jax

    hosts = f" on {jax.process_count()} hosts" if jax.process_count() > 1 else ""
    return f"{n} {jax.devices()[0].platform} device{'s' if n > 1 else ''}{hosts}"


def default_devices(given: int | None) -> int:
    """What a new run records as train.devices: `--devices`, else every device JAX sees."""
    from agilepe.rl import devices as D

    return D.available() if given is None else given


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The config of `--preset`, `--config`, `--role`, `--opponent`, `--frames`, `--set`."""
    sets = require_full_paths(list(args.set or []), SECTIONS["train"], TrainConfig)
    if args.role:
        sets.append(f"role={args.role}")
    if args.seed is not None:
        sets.append(f"seed={args.seed}")
    if args.frames is not None:
        sets.append(f"frames={args.frames}")
    if getattr(args, "devices", None) is not None:
        sets.append(f"devices={args.devices}")
    if getattr(args, "refine_frames", None) is not None:
        if args.refine_frames == 0:
            sets.append("refine.enabled=false")
        else:
            sets += ["refine.enabled=true", f"refine.frames={args.refine_frames}"]
    preset = args.preset or DEFAULT_PRESET
    if args.opponent:
        role = args.role or load_config(preset, args.config, sets).role
        if role == "both":
            raise ConfigError("--opponent names one opponent; with --role both use --set")
        field = "evader_opponent" if role == "pursuer" else "pursuer_opponent"
        sets.append(f"{field}={args.opponent}")
    return load_config(preset, args.config, sets)


def frames_text(n: float) -> str:
    """A frame count for people: 2 230 000 → "2.23 M", 51 200 → "51.2 k"."""
    if n >= 1e6:
        return f"{n / 1e6:.3g} M"
    if n >= 1e3:
        return f"{n / 1e3:.3g} k"
    return f"{n:.0f}"


def budget_text(cfg: TrainConfig) -> str:
    """What `--frames` means, said once at the start: the total budget per role and its parts."""
    refine = cfg.refine.frames if cfg.refine.enabled else 0
    parts = f"{cfg.frames:,} stage one (--frames)"
    if refine:
        parts += f" + {refine:,} refinement (--refine-frames)"
    total = cfg.frames + refine
    return f"budget per role: {parts} = {total:,} frames (stage one may end early at a plateau)"


class Rate:
    """Frames per second after compilation: counted from each learner's first iteration."""

    def __init__(self, roles: int) -> None:
        self.roles = roles
        self.seen: set[str] = set()
        self.t0: float | None = None
        self.f0 = 0

    def update(self, role: str, frames_done: int) -> float | None:
        """The rate so far, or None while some learner has not finished its first iteration."""
        now = time.perf_counter()
        if self.t0 is None:
            self.seen.add(role)
            if len(self.seen) == self.roles:
                self.t0, self.f0 = now, frames_done
            return None
        return (frames_done - self.f0) / max(now - self.t0, 1e-9)


def progress_columns():
    """Columns of the training bar; they fit in 80 columns (frames in k / M, short labels)."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return (
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width=16),
        TextColumn("{task.fields[frames]}"),
        TextColumn("{task.fields[fps]}"),
        TextColumn("in-FOV {task.fields[fov]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )


def run_with_progress(run, quiet: bool = False, should_stop=None, console=None) -> None:
    """Train `run` to the end with a progress bar (frames, frames/s, ETA, in-FOV rate)."""
    from rich.console import Console
    from rich.progress import Progress

    console = console or Console(stderr=True, quiet=quiet)
    total = run.total_frames()
    rate = Rate(len(run.learners))
    with Progress(*progress_columns(), console=console, transient=False) as bar:
        task = bar.add_task(
            "compiling",
            total=total,
            completed=run.frames_done(),
            frames=f"{frames_text(run.frames_done())}/{frames_text(total)}",
            fps="— f/s",
            fov="—",
        )

        def tick(row: dict) -> None:
            ln = next(x for x in run.learners if f"{x.role}/stage" in row)
            done = run.frames_done()
            fps = rate.update(ln.role, done)
            bar.update(
                task,
                completed=done,
                description=f"{ln.role} s{row[f'{ln.role}/stage']}",
                frames=f"{frames_text(done)}/{frames_text(total)}",
                fps="— f/s" if fps is None else f"{frames_text(fps)} f/s",
                fov=f"{row[f'{ln.role}/step_in_fov']:.3f}",
            )

        run.train(on_iteration=tick, should_stop=should_stop)


RESUME_FIXED = (
    ("--out", "out"),
    ("--preset", "preset"),
    ("--config", "config"),
    ("--set", "set"),
    ("--role", "role"),
    ("--seed", "seed"),
    ("--opponent", "opponent"),
    ("--refine-frames", "refine_frames"),
)
"""Options a resumed run cannot take: its stored config decides them."""


def _resume(args: argparse.Namespace):
    """The run `--resume` names, ready to continue; None (after saying so) if it finished."""
    from agilepe.rl import checkpoint as C
    from agilepe.rl.run import TrainRun

    given = [flag for flag, name in RESUME_FIXED if getattr(args, name, None) is not None]
    if given:
        raise ConfigError(
            f"--resume continues the run with its stored config ({args.resume}/config.yaml): "
            f"{', '.join(given)} cannot change it. Drop {'it' if len(given) == 1 else 'them'} "
            "(only --frames, the stage-one budget, may change on resume), or start a new run "
            "with --out"
        )
    from agilepe.rl import devices as D

    path = check_run_dir(D.process_dir(args.resume), "--resume", "train")
    latest = C.latest(path)
    if latest is not None:  # a finished run is told so without building its trainers
        _, meta = C.load(latest)
        learners = meta.get("learners") or {}
        if learners and all(m.get("stage") == 3 for m in learners.values()):
            it = meta.get("iteration")
            if args.frames is not None:
                raise ConfigError(
                    f"--frames {args.frames}: {path} finished at iteration {it}; "
                    "its budget cannot change (start a new run)"
                )
            frames = ", ".join(f"{r} {m['frames']:,} frames" for r, m in learners.items())
            print(
                f"{path} finished at iteration {it} ({frames}); nothing to train. "
                f"Evaluate it with `agilepe eval --{next(iter(learners))} {path}`",
                file=sys.stderr,
            )
            return None
    run = TrainRun.resume(path, args.devices)
    if args.frames is not None:
        note = run.set_stage_one_frames(args.frames)
        print(f"--frames {args.frames}: {note}", file=sys.stderr)
    return run


def _summary(run) -> None:
    for ln in run.learners:
        fov = ln.last.get(f"{ln.role}/step_in_fov")
        tail = "" if fov is None else f", in-FOV (training, last iteration) {fov:.3f}"
        print(f"{ln.role}: {ln.frames} frames{tail}" + (", converged" if ln.converged else ""))
    print(f"checkpoints in {run.run_dir}/checkpoints (stage1, final); logs in {run.run_dir}")


def train_to_end(run, quiet: bool, resume: str) -> int | None:
    """Train `run` with the progress bar; None once done, else (after Ctrl-C or SIGTERM, having
    said how to continue with the command `resume`) the exit code."""
    from agilepe.rl import checkpoint as C

    return run_to_end(
        lambda should_stop: run_with_progress(run, quiet=quiet, should_stop=should_stop),
        lambda: run.done,
        lambda: C.latest(run.run_dir),
        resume,
        lambda: f" (iteration {run.iteration})",
    )


def cmd_train(args: argparse.Namespace) -> int:
    """Train a role (or both, alternating) against fixed opponents; resumable."""
    from agilepe.rl.run import TrainRun, load_spec

    if args.resume:
        run = _resume(args)
        if run is None:  # finished
            return 0
    else:
        if not args.out:
            raise ConfigError("--out runs/NAME is required (where logs and checkpoints go)")
        if args.devices is None:  # recorded: the run's config says what it ran on
            args.devices = default_devices(None)
        cfg = build_config(args)
        if args.opponent:  # named as the user typed it, before anything is written
            role = "evader" if cfg.role == "pursuer" else "pursuer"
            load_spec(args.opponent, role, deterministic=False, flag="--opponent")
        from agilepe.rl import devices as D

        out = D.process_dir(args.out)  # several hosts: process I > 0 keeps OUT.process-I
        check_out_dir(out, "--out", "train")
        run = TrainRun.create(cfg, out)
    cfg = run.cfg
    if not args.quiet:
        roles = ", ".join(f"{r} vs {cfg.opponent_for(r)}" for r in cfg.roles)
        print(
            f"training {roles} in {run.run_dir} ({cfg.ppo.num_envs} arenas × {cfg.ppo.num_steps} "
            f"steps per iteration on {devices_text(cfg.devices)}; from iteration "
            f"{run.iteration})\n{budget_text(cfg)}",
            file=sys.stderr,
        )
    code = train_to_end(run, args.quiet, f"agilepe train --resume {run.run_dir}")
    if code is not None:
        return code
    _summary(run)
    return 0


def add_commands(sub) -> None:
    """Register `train` on the `agilepe` sub-parser."""
    from agilepe.rl.run import SPEC_HELP

    p = sub.add_parser(
        "train",
        help="train a pursuer or an evader against a fixed opponent",
        description="Train one role (or both, alternating) against fixed opponents. A run has "
        "two stages per role: stage one (the curriculum; --frames) and the reward refinement "
        "(--refine-frames); the total budget is printed at the start. Ctrl-C or SIGTERM "
        "checkpoints and exits; --resume continues.",
    )
    p.add_argument("--role", choices=("pursuer", "evader", "both"), help="learning role")
    p.add_argument("--opponent", help=f"the fixed opponent: {SPEC_HELP}")
    p.add_argument("--preset", choices=presets(), help=f"base config (default {DEFAULT_PRESET})")
    p.add_argument("--config", help="YAML file applied on top of the preset")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a field by its full path, e.g. --set train.env.sim.actuator.thrust_delay"
        "=0.05 (`agilepe config train` lists every field)",
    )
    p.add_argument(
        "--frames",
        type=int,
        help="stage-one frames per role (the curriculum stage; sets `frames`); with --resume "
        "it may change a run still in stage one",
    )
    p.add_argument(
        "--refine-frames",
        type=int,
        help="refinement-stage frames per role (sets refine.frames; 0 turns the stage off)",
    )
    p.add_argument("--seed", type=seed_type, help="PRNG seed")
    p.add_argument(
        "--devices",
        type=devices_type,
        help="devices to split the arenas over (default: every device JAX sees; recorded as "
        "train.devices); with --resume it may change: checkpoints do not depend on it",
    )
    p.add_argument("--out", help="run directory to create (absent or empty), e.g. runs/NAME")
    p.add_argument("--resume", metavar="RUN", help="continue the run in this directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
