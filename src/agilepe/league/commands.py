"""`agilepe league`, `agilepe crosseval` and `agilepe report`: the league's command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import yaml

from agilepe.cli_support import (
    check_out_dir,
    check_run_dir,
    check_writable,
    refuse_existing,
    run_to_end,
)
from agilepe.cli_support import seed as seed_type
from agilepe.config import ConfigError, from_dict, override, split_assignment
from agilepe.rl.commands import default_devices, devices_text, devices_type, frames_text
from agilepe.rl.config_train import PRESETS_DIR, _merge, presets

MAX_EPISODES = 65_536
"""Most episodes per pair (every pair's arenas are in memory at once)."""
PAYOFF_FILES = ("payoff.json", "payoff.csv", "payoff.png")
"""What `crosseval` writes (`eval.crosseval.write_outputs`)."""


def load_league_config(preset: str, regime: str | None = None, sets: list[str] | None = None):
    """The league preset over the train preset of the same name, then overrides; validated."""
    from agilepe.league.config import SPLIT_ARENAS_ONLY_KEYS, SelfPlayConfig

    if preset not in presets():
        raise ConfigError(f"unknown preset {preset!r}: choose one of {', '.join(presets())}")
    train = yaml.safe_load((PRESETS_DIR / f"{preset}.yaml").read_text()) or {}
    league = yaml.safe_load((PRESETS_DIR / "league" / f"{preset}.yaml").read_text()) or {}
    data = _merge({"train": train}, league)
    if regime is not None:
        data["regime"] = regime
    final = data.get("regime")  # the last regime given wins
    for key, raw in map(split_assignment, sets or []):
        if key == "regime":
            final = raw.strip()
    if final == "sp":  # the presets' share, magnet and exploiter are for the split arenas only
        for name in SPLIT_ARENAS_ONLY_KEYS:
            data.get("league", {}).pop(name, None)
    cfg = from_dict(SelfPlayConfig, data)
    try:  # all at once: one override alone may be invalid until a later one lands
        cfg = override(cfg, sets or [])
    except ConfigError as e:
        if str(e).startswith("unknown field"):
            _hint_train_prefix(cfg, sets or [])
        raise
    for field in ("evader_opponent", "pursuer_opponent"):  # checked before anything is written
        spec = getattr(cfg.train, field)
        if not spec.startswith("scripted:"):
            raise ConfigError(
                f"train.{field} = {spec!r}: a league's warm-up and its per-round table play "
                "scripted opponents: name one as scripted:<name> (`agilepe list-opponents`)"
            )
    return cfg


def _hint_train_prefix(cfg, sets: list[str]) -> None:
    """Raise the 'give it under train.' error for the first item that is a train field given
    without its prefix; return if there is none."""
    for item in sets:
        key = item.split("=", 1)[0].strip()
        try:
            override(cfg, [item])
            continue
        except ConfigError as e:
            if not str(e).startswith("unknown field"):
                continue
        try:
            override(cfg, [f"train.{item}"])
        except ConfigError:
            continue
        raise ConfigError(
            f"unknown field {key}: a league's training fields are under train., "
            f"e.g. --set train.{item}"
        ) from None


def cmd_league(args: argparse.Namespace) -> int:
    """Warm up, then train SP / FSP / PFSP rounds; resumable; Ctrl-C or SIGTERM checkpoints."""
    from agilepe.league.report import report_markdown
    from agilepe.league.run import LeagueRun
    from agilepe.rl import checkpoint as C
    from agilepe.rl import devices as D

    if args.resume:
        given = [
            flag
            for flag, v in (
                ("--out", args.out),
                ("--preset", args.preset),
                ("--regime", args.regime),
                ("--set", args.set),
            )
            if v is not None
        ]
        if given:
            raise ConfigError(
                f"--resume continues the league with its stored config ({args.resume}/"
                f"league.yaml): {', '.join(given)} cannot change it. Drop "
                f"{'it' if len(given) == 1 else 'them'}, or start a new league with --out"
            )
        resume = D.process_dir(args.resume)  # several hosts: process I > 0 has its own copy
        check_run_dir(resume, "--resume", "league")
        run = LeagueRun.resume(resume, args.devices)
        if run.done:
            print(
                f"{run.run_dir} finished at iteration {run.iteration} ({run.round} rounds); "
                "nothing to train",
                file=sys.stderr,
            )
            print(report_markdown(run.run_dir))
            return 0
    else:
        if not args.out:
            raise ConfigError("--out runs/NAME is required")
        devices = default_devices(args.devices)  # recorded in league.yaml
        sets = [*(args.set or []), f"train.devices={devices}"]
        cfg = load_league_config(args.preset or "quick", args.regime, sets)
        out = D.process_dir(args.out)
        check_out_dir(out, "--out", "league")
        run = LeagueRun.create(cfg, out)
    code = run_to_end(
        lambda should_stop: run_league(run, quiet=args.quiet, should_stop=should_stop),
        lambda: run.done,
        # the league's own checkpoints start with its rounds; before them, the warm-up's
        lambda: (C.latest(run.run_dir) if run.sides else None) or C.latest(run.run_dir / "warmup"),
        f"agilepe league --resume {run.run_dir}",
    )
    if code is not None:
        return code
    print(report_markdown(run.run_dir))
    return 0


def run_league(run, quiet: bool = False, should_stop=None, console=None) -> None:
    """Train a league to its end under a progress bar (phase, iteration, training in-FOV)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cfg = run.cfg
    refine = cfg.train.refine
    print(
        f"{cfg.regime} league in {run.run_dir} on {devices_text(cfg.train.devices)}: warm-up, "
        f"then {cfg.rounds} rounds of up to "
        f"{cfg.round_frames / 1e6:g} M frames per role"
        + (f", then {refine.frames / 1e6:g} M of reward refinement" if refine.enabled else ""),
        file=sys.stderr,
    )
    console = console or Console(stderr=True, quiet=quiet)
    cols = (  # fits 80 columns, the total included
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width=16),
        TextColumn("{task.fields[frames]} frames  in-FOV {task.fields[fov]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    # Frames summed over both roles: the warm-up's budget, then every round's and the refinement's.
    total = 2 * (cfg.train.frames + cfg.rounds * cfg.round_frames)
    total += 2 * refine.frames * refine.enabled
    frames: dict[str, dict[str, int]] = {"warm-up": {}, "league": {}}
    with Progress(*cols, console=console) as bar:
        task = bar.add_task("warm-up", total=total, frames=f"0/{frames_text(total)}", fov="—")

        def tick(row: dict) -> None:
            league = bool(run.sides)
            latest = frames["league" if league else "warm-up"]
            latest.update(
                {r: row[f"{r}/frames"] for r in ("pursuer", "evader") if f"{r}/frames" in row}
            )
            done = 2 * cfg.train.frames + sum(latest.values()) if league else sum(latest.values())
            fov = row.get("pursuer/step_in_fov", row.get("evader/step_in_fov", float("nan")))
            phase = f"round {run.round + 1}/{cfg.rounds}" if league else "warm-up"
            phase = "refinement" if league and run.refining else phase
            bar.update(
                task,
                completed=min(done, total),
                description=phase,
                frames=f"{frames_text(min(done, total))}/{frames_text(total)}",
                fov=f"{fov:.3f}",
            )

        run.train(on_iteration=tick, should_stop=should_stop)
        if run.done:
            bar.update(task, completed=total)


def crosseval_league(run_dir, episodes: int, seed: int = 0, randomization: float = 0.0):
    """(config, env, pools, payoff) of a league's latest pools, with its scripted opponents as
    the extra row (the warm-up's scripted pursuer) and column (its scripted evader)."""
    from agilepe.env import PursuitEvasion
    from agilepe.eval.crosseval import payoff_matrix
    from agilepe.league.run import load_pools

    if not 1 <= episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes = {episodes}: must be in [1, {MAX_EPISODES}]")
    cfg, pools = load_pools(run_dir)
    env = PursuitEvasion(cfg.train.env)
    from agilepe.rl.devices import arena_mesh

    result = payoff_matrix(
        env,
        pools,
        episodes,
        seed,
        scripted_pursuer=cfg.train.pursuer_opponent,
        scripted_evader=cfg.train.evader_opponent,
        randomization=randomization,
        mesh=arena_mesh(0),  # every device JAX sees; results do not depend on the count
    )
    return cfg, env, pools, result


def cmd_crosseval(args: argparse.Namespace) -> int:
    """Every archived pursuer vs every archived evader (+ scripts): payoff JSON, CSV, PNG."""
    from agilepe.eval.crosseval import leavers_line, write_outputs

    check_run_dir(args.run, "crosseval", "league")
    if not 1 <= args.episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes = {args.episodes}: must be in [1, {MAX_EPISODES}]")
    out = Path(args.out or args.run)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a folder")
    refuse_existing([out / name for name in PAYOFF_FILES], "--out", args.force)
    check_writable(out, "--out")
    randomization = 1.0 if args.randomize else 0.0
    cfg, _, _, result = crosseval_league(args.run, args.episodes, args.seed, randomization)
    paths = write_outputs(result, out, f"{cfg.regime.upper()} cross-evaluation (pursuer in-FOV)")
    if args.json:
        print(json.dumps(result))
        return 0
    from agilepe.league.report import payoff_markdown

    print(payoff_markdown(result))
    n = result["nash"]
    print(
        f"\nmeta-game (learned block) Nash value {n['value']:.3f}; pursuer support "
        f"{', '.join(n['pursuer_support'])}; evader support {', '.join(n['evader_support'])}"
    )
    if (line := leavers_line(result)) is not None:
        print(line)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Print and write the per-iteration tables and the seed curves of league runs."""
    from agilepe.league.report import full_report

    runs = [check_run_dir(r, "report", "league") for r in args.runs]
    if args.out:
        out = Path(args.out)
    elif len(runs) == 1:
        out = runs[0]
    else:
        out = Path(os.path.commonpath([r.resolve() for r in runs]))
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a folder")
    check_writable(out, "--out")
    text, files = full_report(runs, out)
    print(text)
    print("\nwrote " + ", ".join(str(f) for f in files), file=sys.stderr)
    return 0


def add_commands(sub) -> None:
    """Register `league`, `crosseval` and `report`."""
    p = sub.add_parser(
        "league",
        help="bilateral self-play: warm-up, then SP / FSP / PFSP rounds",
        description="A warm-up (both roles against the scripted opponents), then rounds of "
        "SP, FSP or PFSP. Ctrl-C or SIGTERM checkpoints and exits; --resume continues.",
    )
    p.add_argument(
        "--regime", choices=("sp", "fsp", "pfsp"), help="opponent selection (default pfsp)"
    )
    p.add_argument("--preset", choices=presets(), help="base config (default quick)")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a field, e.g. --set rounds=3 --set train.env.sim.actuator.thrust_delay=0.05 "
        "(`agilepe config league` lists every field)",
    )
    p.add_argument(
        "--devices",
        type=devices_type,
        help="devices to split the arenas over (default: every device JAX sees; recorded as "
        "train.devices); with --resume it may change: checkpoints do not depend on it",
    )
    p.add_argument("--out", help="run directory to create (absent or empty), e.g. runs/NAME")
    p.add_argument("--resume", metavar="RUN", help="continue the league in this directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_league)

    p = sub.add_parser(
        "crosseval",
        help="payoff matrix of a league's pools (+ scripted)",
        description="Every archived pursuer against every archived evader, plus the scripted "
        "row and column: payoff.json, payoff.csv and payoff.png, and the meta-game's Nash value. "
        "Existing payoff files are never replaced without --force.",
    )
    p.add_argument("run", help="league run directory")
    p.add_argument("--episodes", type=int, default=64, help="episodes per pair (default 64)")
    p.add_argument(
        "--seed", type=seed_type, default=0, help="PRNG seed of the initial conditions (default 0)"
    )
    p.add_argument("--randomize", action="store_true", help="domain randomization on")
    p.add_argument("--out", help="output directory (default: the run directory)")
    p.add_argument("--force", action="store_true", help="replace existing payoff files")
    p.add_argument(
        "--json", action="store_true", help="print the payoff matrix and Nash value as JSON"
    )
    p.set_defaults(func=cmd_crosseval)

    p = sub.add_parser(
        "report", help="per-iteration tables vs the scripts; in-FOV curves across seeds"
    )
    p.add_argument("runs", nargs="+", help="league run directories (several seeds: mean, band)")
    p.add_argument(
        "--out",
        help="where report.md, curves.png and curves.json go, regenerated from the runs "
        "(default: the run, or the runs' common parent)",
    )
    p.set_defaults(func=cmd_report)
