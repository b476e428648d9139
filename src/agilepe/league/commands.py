"""`agilepe league`, `agilepe crosseval` and `agilepe report`: the league's command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from agilepe.config import ConfigError, from_dict, override
from agilepe.rl.config_train import PRESETS_DIR, _merge, presets


def load_league_config(preset: str, regime: str | None = None, sets: list[str] | None = None):
    """The league preset over the train preset of the same name, then overrides; validated."""
    from agilepe.league.run import SelfPlayConfig

    if preset not in presets():
        raise ConfigError(f"unknown preset {preset!r}: choose one of {', '.join(presets())}")
    train = yaml.safe_load((PRESETS_DIR / f"{preset}.yaml").read_text()) or {}
    league = yaml.safe_load((PRESETS_DIR / "league" / f"{preset}.yaml").read_text()) or {}
    data = _merge({"train": train}, league)
    if regime is not None:
        data["regime"] = regime
    return override(from_dict(SelfPlayConfig, data), sets or [])


def cmd_league(args: argparse.Namespace) -> int:
    """Warm up, then train SP / FSP / PFSP rounds; resumable."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from agilepe.league.run import LeagueRun

    if args.resume:
        run = LeagueRun.resume(args.resume)
    else:
        if not args.out:
            raise ConfigError("--out runs/NAME is required")
        run = LeagueRun.create(load_league_config(args.preset, args.regime, args.set), args.out)
    cfg = run.cfg
    print(
        f"{cfg.regime} league in {run.run_dir}: warm-up, then {cfg.rounds} rounds of up to "
        f"{cfg.round_frames / 1e6:g} M frames per role",
        file=sys.stderr,
    )
    console = Console(stderr=True, quiet=args.quiet)
    cols = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("iter {task.fields[it]}  in-FOV {task.fields[fov]}"),
        TimeElapsedColumn(),
    )
    with Progress(*cols, console=console) as bar:
        task = bar.add_task("warm-up", total=cfg.rounds, completed=run.round, it=0, fov="—")

        def tick(row: dict) -> None:
            fov = row.get("pursuer/step_in_fov", float("nan"))
            phase = f"round {run.round + 1}/{cfg.rounds}" if run.sides else "warm-up"
            bar.update(
                task, completed=run.round, description=phase, it=run.iteration, fov=f"{fov:.3f}"
            )

        run.train(on_iteration=tick)
        bar.update(task, completed=run.round)
    print(report_markdown(run.run_dir))
    return 0


def cmd_crosseval(args: argparse.Namespace) -> int:
    """Every archived pursuer vs every archived evader (+ scripts): payoff JSON, CSV, PNG."""
    from agilepe.env import PursuitEvasion
    from agilepe.eval.crosseval import payoff_matrix, write_outputs
    from agilepe.league.run import load_pools

    cfg, pools = load_pools(args.run)
    env = PursuitEvasion(cfg.train.env)
    result = payoff_matrix(
        env,
        pools,
        args.episodes,
        args.seed,
        scripted_pursuer=cfg.train.pursuer_opponent,
        scripted_evader=cfg.train.evader_opponent,
        randomization=1.0 if args.randomize else 0.0,
    )
    out = Path(args.out or args.run)
    paths = write_outputs(result, out, f"{cfg.regime.upper()} cross-evaluation (pursuer in-FOV)")
    if args.json:
        print(json.dumps(result))
        return 0
    print(payoff_markdown(result))
    n = result["nash"]
    print(
        f"\nmeta-game (learned block) Nash value {n['value']:.3f}; pursuer support "
        f"{', '.join(n['pursuer_support'])}; evader support {', '.join(n['evader_support'])}"
    )
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def payoff_markdown(result: dict) -> str:
    """The payoff matrix as a Markdown table."""
    lines = ["| pursuer \\ evader | " + " | ".join(result["cols"]) + " |"]
    lines.append("| --- |" + " ---: |" * len(result["cols"]))
    for name, row in zip(result["rows"], result["matrix"]):
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in row) + " |")
    return "\n".join(lines)


def report_markdown(run_dir: str | Path) -> str:
    """The paper's per-iteration table: pursuer k vs the scripted evader, evader k vs the
    scripted pursuer (the scripted pursuer's in-FOV rate), with the scripted pair as "Scr."."""
    from agilepe.league.run import read_rounds

    rounds = read_rounds(run_dir)
    if not rounds:
        raise ConfigError(f"{run_dir}: no rounds.jsonl yet (the warm-up has not finished)")
    p_opp, e_opp = rounds[0]["pursuer"]["opponent"], rounds[0]["evader"]["opponent"]
    head = "| Iter. | " + " | ".join(str(r["round"]) for r in rounds) + " |"
    sep = "| --- |" + " ---: |" * len(rounds)
    row_p = (
        f"| pursuer k vs {p_opp} | "
        + " | ".join(f"{r['pursuer']['in_fov_rate']:.2f}" for r in rounds)
        + " |"
    )
    row_e = (
        f"| {e_opp} vs evader k | "
        + " | ".join(f"{r['evader']['in_fov_rate']:.2f}" for r in rounds)
        + " |"
    )
    n = rounds[0]["pursuer"]["episodes"]
    return "\n".join(
        [
            f"In-FOV rate of the pursuer, {n} episodes per cell, deterministic, nominal dynamics "
            "(pursuer k: higher is better; evader k: lower is better).",
            "",
            head,
            sep,
            row_p,
            row_e,
        ]
    )


def cmd_report(args: argparse.Namespace) -> int:
    """Print and write (report.md) the per-iteration table of a league run."""
    text = report_markdown(args.run)
    out = Path(args.run) / "report.md"
    out.write_text(text + "\n")
    print(text)
    print(f"\nwrote {out}", file=sys.stderr)
    return 0


def add_commands(sub) -> None:
    """Register `league`, `crosseval` and `report`."""
    p = sub.add_parser("league", help="bilateral self-play: warm-up, then SP / FSP / PFSP rounds")
    p.add_argument("--regime", choices=("sp", "fsp", "pfsp"), help="opponent selection")
    p.add_argument("--preset", default="quick", choices=presets(), help="default quick")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a field")
    p.add_argument("--out", help="run directory, e.g. runs/NAME")
    p.add_argument("--resume", metavar="RUN", help="continue the league in this directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_league)

    p = sub.add_parser("crosseval", help="payoff matrix of a league's pools (+ scripted)")
    p.add_argument("run", help="league run directory")
    p.add_argument("--episodes", type=int, default=64, help="episodes per pair")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true", help="domain randomization on")
    p.add_argument("--out", help="output directory (default: the run directory)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_crosseval)

    p = sub.add_parser("report", help="the per-iteration table of a league vs the scripts")
    p.add_argument("run", help="league run directory")
    p.set_defaults(func=cmd_report)
