"""`agilepe train`: the command-line side of training (progress bar, resume, Ctrl-C)."""

from __future__ import annotations

import argparse
import sys
import time

from agilepe.config import ConfigError
from agilepe.rl.config_train import TrainConfig, load_config, presets


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The config of `--preset`, `--config`, `--role`, `--opponent`, `--frames`, `--set`."""
    sets = list(args.set or [])
    if args.role:
        sets.append(f"role={args.role}")
    if args.seed is not None:
        sets.append(f"seed={args.seed}")
    if args.frames is not None:
        sets.append(f"frames={args.frames}")
    if args.opponent:
        role = args.role or load_config(args.preset, args.config, sets).role
        if role == "both":
            raise ConfigError("--opponent names one opponent; with --role both use --set")
        field = "evader_opponent" if role == "pursuer" else "pursuer_opponent"
        sets.append(f"{field}={args.opponent}")
    return load_config(args.preset, args.config, sets)


def run_with_progress(run, quiet: bool = False) -> None:
    """Train `run` to the end with a rich progress bar (frames, frames/s, ETA, in-FOV rate)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True, quiet=quiet)
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("frames"),
        TextColumn("{task.fields[fps]:>7.0f} f/s"),
        TextColumn("in-FOV {task.fields[fov]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    start = time.perf_counter()
    first = run.frames_done()
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(
            "compiling", total=run.total_frames(), completed=first, fps=0.0, fov="—"
        )

        def tick(row: dict) -> None:
            ln = next(x for x in run.learners if f"{x.role}/stage" in row)
            fov = row[f"{ln.role}/step_in_fov"]
            elapsed = time.perf_counter() - start
            bar.update(
                task,
                completed=run.frames_done(),
                description=f"{ln.role} stage {row[f'{ln.role}/stage']}",
                fps=(run.frames_done() - first) / max(elapsed, 1e-9),
                fov=f"{fov:.3f}",
            )

        run.train(on_iteration=tick)


def cmd_train(args: argparse.Namespace) -> int:
    """Train a role (or both, alternating) against fixed opponents; resumable."""
    from agilepe.rl.run import TrainRun

    if args.resume:
        if args.out or args.preset != "quick" or args.config or args.set:
            raise ConfigError("--resume continues with the run's stored config: drop other options")
        run = TrainRun.resume(args.resume)
    else:
        if not args.out:
            raise ConfigError("--out runs/NAME is required (where logs and checkpoints go)")
        run = TrainRun.create(build_config(args), args.out)
    cfg = run.cfg
    if not args.quiet:
        roles = ", ".join(f"{r} vs {cfg.opponent_for(r)}" for r in cfg.roles)
        print(
            f"training {roles} in {run.run_dir} ({cfg.ppo.num_envs} arenas × {cfg.ppo.num_steps} "
            f"steps per iteration; from iteration {run.iteration})",
            file=sys.stderr,
        )
    try:
        run_with_progress(run, quiet=args.quiet)
    except KeyboardInterrupt:
        path = run.save(f"iter_{run.iteration:08d}", keep=cfg.keep_checkpoints)
        print(f"\ninterrupted: saved {path}; continue with --resume {run.run_dir}", file=sys.stderr)
        return 130
    for ln in run.learners:
        m = ln.last
        print(
            f"{ln.role}: {ln.frames} frames, in-FOV (training, last iteration) "
            f"{m.get(f'{ln.role}/step_in_fov', float('nan')):.3f}"
            + (", converged" if ln.converged else ""),
        )
    print(f"checkpoints in {run.run_dir}/checkpoints (stage1, final); logs in {run.run_dir}")
    return 0


def add_commands(sub) -> None:
    """Register `train` on the `agilepe` sub-parser."""
    p = sub.add_parser("train", help="train a pursuer or an evader against a fixed opponent")
    p.add_argument("--role", choices=("pursuer", "evader", "both"), help="learning role")
    p.add_argument(
        "--opponent", help="scripted:<name>[:omniscient] or a run directory (a frozen policy)"
    )
    p.add_argument(
        "--preset", default="quick", choices=presets(), help="base config (default quick)"
    )
    p.add_argument("--config", help="YAML file applied on top of the preset")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a field")
    p.add_argument("--frames", type=int, help="first-stage frames per role")
    p.add_argument("--seed", type=int, help="PRNG seed")
    p.add_argument("--out", help="run directory to create, e.g. runs/NAME")
    p.add_argument("--resume", metavar="RUN", help="continue the run in this directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
