"""Sim-to-sim transfer over seeds: several `sim2sim.py --json` files per variant, pooled.

    python benchmarks/sim2sim_seeds.py full=s0.json,s1.json,s2.json abl=a0.json,a1.json,a2.json
    python benchmarks/sim2sim_seeds.py full=s0.json,s1.json --json pooled.json

Each file is one seed's run of `benchmarks/sim2sim.py` (the same matches and episode count in
every file of a variant). Per variant, learned role and opponent it prints: the seeds' own
gaps (training nominal − MuJoCo of the learned side's score), their mean ± standard deviation
over seeds, the gap paired over every episode of every seed (mean ± 95 % CI), and the learned
side's exits pooled over the seeds, in MuJoCo and in the training simulator, with the Wilson
95 % upper bound: the number the issue's "≤ 2 %" needs, since one seed's 50 episodes only
bound a rate of 0 below 7 %.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict

import numpy as np

from agilepe.eval.stats import mean_ci, wilson

SIGN = {"pursuer": 1.0, "evader": -1.0}
"""A learned side's score is in-FOV for the pursuer and 1 − in-FOV for the evader."""


def _opponent(match: dict, role: str) -> str:
    """The other side of a match, as the learned side meets it ("learned" for a league member)."""
    spec = match["evader"] if role == "pursuer" else match["pursuer"]
    return spec if spec.startswith("scripted:") else "learned"


def pool(variants: dict[str, list[dict]]) -> list[dict]:
    """One row per (variant, learned role, opponent): per-seed gaps and pooled rates."""
    rows = []
    for variant, runs in variants.items():
        cells = defaultdict(list)
        for run in runs:  # one file per seed
            for m in run["matches"]:
                for role in m["learned"]:
                    cells[(role, _opponent(m, role))].append(m)
        for (role, opp), matches in cells.items():
            gaps, paired, train_fov, mj_fov = [], [], [], []
            mj_out = train_out = episodes = 0
            for m in matches:
                t = np.asarray(m["per_episode"]["training_sim"]["in_fov_rate"], float)
                j = np.asarray(m["per_episode"]["mujoco"]["in_fov_rate"], float)
                d = SIGN[role] * (t - j)
                gaps.append(float(d.mean()))
                paired.extend(d.tolist())
                train_fov.append(float(t.mean()))
                mj_fov.append(float(j.mean()))
                mj_out += int(np.sum(m["per_episode"]["mujoco"][f"{role}_oob"]))
                train_out += int(np.sum(m["per_episode"]["training_sim"][f"{role}_oob"]))
                episodes += len(j)
            g_mean, g_ci = mean_ci(paired)
            rows.append(
                {
                    "variant": variant,
                    "role": role,
                    "opponent": opp,
                    "seeds": len(matches),
                    "episodes": episodes,
                    "training_in_fov": train_fov,
                    "mujoco_in_fov": mj_fov,
                    "gap_per_seed": gaps,
                    "gap_seed_mean": float(np.mean(gaps)),
                    "gap_seed_std": float(np.std(gaps, ddof=1)) if len(gaps) > 1 else float("nan"),
                    "gap_pooled": {"mean": g_mean, "ci": g_ci},
                    "mujoco_oob": _rate(mj_out, episodes),
                    "training_oob": _rate(train_out, episodes),
                }
            )
    return rows


def _rate(k: int, n: int) -> dict:
    rate, low, high = wilson(k, n)
    return {"count": k, "episodes": n, "rate": rate, "low": low, "high": high}


def markdown(rows: list[dict]) -> str:
    """The pooled table: one line per (variant, role, opponent)."""
    head = (
        "| variant | learned side vs | seeds | gap per seed | gap, mean ± std over seeds "
        "| gap, pooled ± 95 % CI | MuJoCo exits (≤ 95 % bound) | training exits |\n"
        "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: |\n"
    )
    lines = []
    for r in rows:
        per_seed = " / ".join(f"{g:+.3f}" for g in r["gap_per_seed"])
        mj, tr = r["mujoco_oob"], r["training_oob"]
        std = "–" if r["seeds"] < 2 else f"{r['gap_seed_std']:.3f}"  # one seed has no spread
        lines.append(
            f"| {r['variant']} | {r['role']} vs {r['opponent']} | {r['seeds']} | {per_seed} "
            f"| {r['gap_seed_mean']:+.3f} ± {std} "
            f"| {r['gap_pooled']['mean']:+.3f} ± {r['gap_pooled']['ci']:.3f} "
            f"| {mj['count']} / {mj['episodes']} (≤ {100 * mj['high']:.1f} %) "
            f"| {tr['count']} / {tr['episodes']} |"
        )
    return head + "\n".join(lines)


def parse_variant(arg: str) -> tuple[str, list[str]]:
    """NAME=FILE[,FILE…] → (NAME, files); ValueError naming the argument otherwise."""
    name, sep, files = arg.partition("=")
    paths = [f for f in files.split(",") if f]
    if not sep or not name or not paths:
        raise ValueError(f"{arg!r}: expected NAME=FILE[,FILE…], e.g. full=s0.json,s1.json")
    return name, paths


def main(argv: list[str] | None = None) -> int:
    """Read the files, print the pooled table (and write --json)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variants", nargs="+", metavar="NAME=FILE[,FILE…]")
    ap.add_argument("--json", help="write the pooled rows here")
    args = ap.parse_args(argv)
    variants = {}
    try:
        for arg in args.variants:
            name, paths = parse_variant(arg)
            variants[name] = []
            for p in paths:
                with open(p) as f:
                    run = json.load(f)
                if "matches" not in run:
                    raise ValueError(f"{p}: not a `sim2sim.py --json` file (no 'matches')")
                variants[name].append(run)
    except (OSError, ValueError) as exc:
        print(f"sim2sim_seeds: {exc}", file=sys.stderr)
        return 2
    rows = pool(variants)
    print(markdown(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
