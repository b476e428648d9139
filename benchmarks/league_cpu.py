"""SP, FSP and PFSP on the quick preset with the same frame budget, on the CPU.

    python benchmarks/league_cpu.py [--rounds 5] [--round-frames 3000000] [--sp-seeds 3]
                                    [--exploit-frames 6000000] [--exploit-seeds 1]
                                    [--out DIR] [--json]

Each regime runs `agilepe league` (warm-up, then `--rounds` rounds of at most `--round-frames`
frames per role; the round-end plateau rule is off so every regime spends the same budget of
learner samples per role). The warm-up depends only on the shared train config, so the first
regime's is copied to the others: every regime starts from the same iter0.
The script prints, per regime: the per-round table against the scripted opponents, the final
cross-evaluation matrix (learned pools plus the scripted row and column) with its Nash value,
and then the cross-regime match: each regime's final pursuer against every regime's final
evader. With `--sp-seeds N`, naive SP also runs seeds 1 … N−1 (each with its own warm-up) and
the script prints their training in-FOV curves across seeds and draws `sp_curves.png`. Last, the exploitability of the shared warm-up's policies and of every
regime's finals: for each, `--exploit-seeds` fresh best responses of the other role train for
`--exploit-frames` frames against it held fixed (as `agilepe exploit` does) and the highest
payoff they reach is its estimate (lower = harder to exploit). Runs are kept in `--out`
(default `runs/league_cpu`) and resumed if present.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from agilepe.env.roles import ROLES
from agilepe.env.roles import other as other_role
from agilepe.eval.crosseval import payoff_of_policies
from agilepe.league.commands import crosseval_league, load_league_config
from agilepe.league.exploit import RESULT_FILE, exploit_config, record
from agilepe.league.report import (
    curves_markdown,
    payoff_markdown,
    report_markdown,
    seed_curves,
    write_curves_png,
)
from agilepe.league.run import LeagueRun
from agilepe.rl.run import TrainRun

REGIMES = ("sp", "fsp", "pfsp")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--round-frames", type=int, default=3_000_000, help="per role per round")
    p.add_argument("--warmup-frames", type=int, default=10_000_000, help="per role")
    p.add_argument("--episodes", type=int, default=64, help="cross-evaluation episodes per pair")
    p.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=REGIMES)
    p.add_argument("--sp-seeds", type=int, default=3, help="naive SP seeds for the learning curves")
    p.add_argument(
        "--exploit-frames", type=int, default=6_000_000, help="per best response (0: none)"
    )
    p.add_argument("--exploit-seeds", type=int, default=1, help="best responses per target")
    p.add_argument("--exploit-episodes", type=int, default=256)
    p.add_argument("--out", default="runs/league_cpu")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    out = Path(args.out)
    results: dict = {}
    sets = [
        f"rounds={args.rounds}",
        f"round_frames={args.round_frames}",
        f"train.frames={args.warmup_frames}",
        "plateau_min_iterations=1000000000",
    ]
    for regime in args.regimes:
        path = out / regime
        start = time.perf_counter()
        if (path / "league.yaml").exists():
            run = LeagueRun.resume(path)
        else:
            run = LeagueRun.create(load_league_config("quick", regime, sets), path)
            _share_warmup(out, path)
        print(f"{regime}: training in {path}", file=sys.stderr, flush=True)
        run.train()
        seconds = time.perf_counter() - start
        _, env, pools, cross = crosseval_league(path, args.episodes)
        results[regime] = {
            "seconds_this_call": seconds,
            "frames_per_role": run.sides["pursuer"].frames,
            "report": report_markdown(path),
            "crosseval": cross,
            "env": env,
            "pools": pools,
        }
    curves_text, curve_runs = "", []
    if "sp" in args.regimes and args.sp_seeds > 1:
        curve_runs = [out / "sp"]
        for seed in range(1, args.sp_seeds):
            path = out / f"sp_seed{seed}"
            if (path / "league.yaml").exists():
                run = LeagueRun.resume(path)
            else:
                cfg = load_league_config("quick", "sp", [*sets, f"train.seed={seed}"])
                run = LeagueRun.create(cfg, path)
            print(f"sp seed {seed}: training in {path}", file=sys.stderr, flush=True)
            run.train()
            curve_runs.append(path)
        c = seed_curves(curve_runs)
        write_curves_png({"sp": c}, out / "sp_curves.png")
        curves_text = curves_markdown("sp", c)
        results["sp"]["seed_curves"] = c
    finals = []
    for regime, r in results.items():
        for role in ("pursuer", "evader"):
            policy, pool = r["pools"][role]
            finals.append((regime, role, policy, pool.member_params(pool.final_slot())))
    env = next(iter(results.values()))["env"]
    ps = [(f"{g} final", pol, prm) for g, role, pol, prm in finals if role == "pursuer"]
    es = [(f"{g} final", pol, prm) for g, role, pol, prm in finals if role == "evader"]
    match = payoff_of_policies(env, ps, es, args.episodes)
    exploits = exploitability(out, list(results), args) if args.exploit_frames > 0 else []
    if args.json:
        clean = {
            g: {k: v for k, v in r.items() if k not in ("env", "pools")} for g, r in results.items()
        }
        print(json.dumps({"regimes": clean, "cross_regime": match, "exploitability": exploits}))
        return
    for regime, r in results.items():
        n = r["crosseval"]["nash"]
        print(f"\n## {regime.upper()} ({r['frames_per_role'] / 1e6:.1f} M league frames per role)")
        print(r["report"])
        print(f"\ncross-evaluation ({args.episodes} episodes per pair):\n")
        print(payoff_markdown(r["crosseval"]))
        print(
            f"\nNash value {n['value']:.3f}; supports {n['pursuer_support']} / {n['evader_support']}"
        )
    print("\n## Cross-regime: final pursuers (rows) vs final evaders (columns)\n")
    print(payoff_markdown(match))
    if exploits:
        print(f"\n## Exploitability ({args.exploit_frames / 1e6:g} M frames per best response)\n")
        print(exploit_markdown(exploits))
    if curves_text:
        print(f"\n## Naive SP across seeds ({out / 'sp_curves.png'})\n")
        print(curves_text)
        for d in curve_runs[1:]:
            print(f"\n{d}:\n\n{report_markdown(d)}")


def exploitability(out: Path, regimes: list[str], args: argparse.Namespace) -> list[dict]:
    """Best responses against the warm-up's policies and every regime's finals, one row per
    target and role: the highest payoff over the exploiter seeds, and every seed's result."""
    targets = [("warm-up", out / regimes[0], "iter0")]
    targets += [(f"{g} final", out / g, None) for g in regimes]  # a league alone: its final
    rows = []
    for label, league, member in targets:
        for role in ROLES:
            target = f"{league}@{role}:{member}" if member else str(league)
            runs = [
                _best_response(out, label, target, role, seed, args)
                for seed in range(args.exploit_seeds)
            ]
            best = max(runs, key=lambda r: r["exploit_payoff"])
            rows.append({"target": label, "role": role, "best": best, "runs": runs})
    return rows


def _best_response(
    out: Path, label: str, target: str, target_role: str, seed: int, args: argparse.Namespace
) -> dict:
    """One exploiter of the other role against `target`: trained (or resumed), evaluated once."""
    path = out / "exploit" / f"{label.replace(' ', '_')}-{target_role}-s{seed}"
    if (path / RESULT_FILE).exists():
        return json.loads((path / RESULT_FILE).read_text())
    role = other_role(target_role)
    if (path / "config.yaml").exists():
        run = TrainRun.resume(path)
    else:
        run = TrainRun.create(exploit_config(target, role, args.exploit_frames, seed), path)
    print(f"exploiting {target} with a fresh {role} in {path}", file=sys.stderr, flush=True)
    run.train()
    return record(path, target, role, args.exploit_episodes, seed)


def exploit_markdown(rows: list[dict]) -> str:
    """Targets (rows) by role: the best payoff, every seed's, and the best one's exits."""
    by = {(r["target"], r["role"]): r for r in rows}
    lines = [
        "| target | pursuer, by an evader | evader, by a pursuer |",
        "| --- | ---: | ---: |",
    ]
    for label in dict.fromkeys(r["target"] for r in rows):
        cells = []
        for role in ROLES:
            row = by[label, role]
            b = row["best"]
            pay = ", ".join(f"{r['exploit_payoff']:.2f}" for r in row["runs"])
            cells.append(
                f"{b['exploit_payoff']:.2f} (of {pay}; P {100 * b['pursuer_oob']:.0f} % / "
                f"E {100 * b['evader_oob']:.0f} % out)"
            )
        lines.append(f"| {label} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def _share_warmup(out: Path, path: Path) -> None:
    """Start from another regime's finished warm-up: it depends only on the train config and
    seed, which all regimes share, so it is the same run (and the same iter0)."""
    for other in REGIMES:
        src = out / other / "warmup"
        if src != path / "warmup" and (src / "checkpoints").exists():
            done = TrainRun.resume(src).done
            if done:
                shutil.copytree(src, path / "warmup")
                return


if __name__ == "__main__":
    main()
