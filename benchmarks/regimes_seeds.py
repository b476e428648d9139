"""SP, FSP and PFSP over seeds: generalization and exploitability, per league and pooled.

    python benchmarks/regimes_seeds.py --gen g_pfsp0.json g_spfsp.json --exploit x/*.json
    python benchmarks/regimes_seeds.py --gen g.json --variant demo_soft=pfsp-soft --json

`--gen` takes `generalization.py --json` files, `--exploit` takes `agilepe exploit --json`
files; each league's regime and seed are read from its run directory's `league.yaml`. Per
league and member (`iter0`, the finals) at nominal dynamics it prints: the pursuer's mean
in-FOV rate over the registered evaders (both perceptions) and how many of them it holds at
least as well as the best scripted pursuer does; the evader's, as the scripted pursuers' mean
in-FOV rate against it (lower is better for it) and how many scripted pursuers it holds below
what the best scripted evader gets; the learned side's exits (mean and worst pairing, over
both dynamics and every opponent, outside ones included); `external:flank`; the best payoff
a fresh best response reached against it (each exploiter is a lower bound on the true best
response, so the best of several) and the most often one made it leave the arena. Then, per
regime and member, the mean ± standard deviation over seeds of each number (`--variant
demo_soft=pfsp-soft` keeps leagues of one regime but another config apart). A warm-up is the
regimes' shared start (regime `any`: from one seed every regime trains the same one), taken
from whichever file holds it.
"""

from __future__ import annotations

import argparse
import json
import operator
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml

SIDE = {"pursuer": "pursuer_oob", "evader": "evader_oob"}
"""The learned side's exit share in a generalization row."""
NUMBERS = ("vs_scripts", "at_best", "oob_mean", "oob_worst", "flank", "exploit", "exploit_oob")
"""Per-league figures, in the table's column order."""


def _read(path: str, keys: tuple[str, ...]) -> dict:
    """A JSON file that must hold `keys`, or an error naming the file."""
    try:
        d = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise SystemExit(
            f"{path}: not JSON ({e.msg}; is the run that writes it still going?)"
        ) from None
    missing = [k for k in keys if not isinstance(d, dict) or k not in d]
    if missing:
        raise SystemExit(f"{path}: no {missing[0]!r} (expected {', '.join(keys)})")
    return d


def league_of(run: str) -> tuple[str, int]:
    """(regime, seed) of a league run, from its league.yaml."""
    path = Path(run, "league.yaml")
    if not path.exists():
        raise SystemExit(f"{run}: no league.yaml here (the JSON names this run; is it moved?)")
    cfg = yaml.safe_load(path.read_text())
    try:
        return str(cfg["regime"]), int(cfg["train"]["seed"])
    except (KeyError, TypeError):
        raise SystemExit(f"{path}: no regime or train.seed (not a league config?)") from None


def best_scripts(gen: dict) -> tuple[dict, dict]:
    """Per registered evader the best scripted pursuer's in-FOV, per scripted pursuer the best
    (lowest) in-FOV a scripted evader holds it to; nominal dynamics."""
    pursue, evade = defaultdict(float), defaultdict(lambda: 1.0)
    for r in gen["scripted_pursuers"]:
        if r["dynamics"] != "nominal" or not r["member"].startswith("scripted:"):
            continue
        if r["opponent"].startswith("scripted:"):
            pursue[r["opponent"]] = max(pursue[r["opponent"]], r["in_fov_rate"])
            evade[r["member"]] = min(evade[r["member"]], r["in_fov_rate"])
    return dict(pursue), dict(evade)


def summarize(rows: list[dict], role: str, best: tuple[dict, dict]) -> dict:
    """One member's figures from its generalization rows (both dynamics)."""
    nominal = [r for r in rows if r["dynamics"] == "nominal"]
    registered = [r for r in nominal if r["opponent"].startswith("scripted:")]
    # A pursuer matches the best script at least; an evader must hold a pursuer below it.
    ref, good = (best[0], operator.ge) if role == "pursuer" else (best[1], operator.lt)
    at_best = [
        good(r["in_fov_rate"], ref[r["opponent"]]) for r in registered if r["opponent"] in ref
    ]
    exits = [100 * r[SIDE[role]] for r in rows]
    flank = [r["in_fov_rate"] for r in nominal if r["opponent"] == "external:flank"]
    return {
        "vs_scripts": float(np.mean([r["in_fov_rate"] for r in registered])),
        "at_best": f"{sum(at_best)}/{len(at_best)}",
        "oob_mean": float(np.mean(exits)),
        "oob_worst": float(np.max(exits)),
        "flank": flank[0] if flank else None,
    }


def collect(
    gen_files: list[str], exploit_files: list[str], variants: dict[str, str] | None = None
) -> list[dict]:
    """One row per (regime, seed, role, member); `variants` maps a substring of a run's path to
    the label its leagues go by instead of their regime (two configs of one regime)."""
    out, seen = [], set()
    payoffs = defaultdict(list)
    for f in exploit_files:
        d = _read(f, ("target", "exploit_payoff"))
        run, member = d["target"].rsplit("@", 1)
        target_out = d.get(f"{member.split(':')[0]}_oob", float("nan"))
        payoffs[(str(Path(run)), member)].append((d["exploit_payoff"], 100 * target_out))
    labels = {}  # run → (regime or variant label, seed), read once per run
    for f in gen_files:
        gen = _read(f, ("rows", "scripted_pursuers"))
        best = best_scripts(gen)
        groups = defaultdict(list)
        for r in gen["rows"]:
            groups[(r["run"], r["role"], r["member"])].append(r)
        for (run, role, member), rows in groups.items():
            if run not in labels:
                regime, seed = league_of(run)
                regime = next((v for k, v in (variants or {}).items() if k in run), regime)
                labels[run] = regime, seed
            regime, seed = labels[run]
            if member == "iter0":  # the warm-up does not depend on the regime that follows it
                regime = "any"
            key = (regime, seed, role, member)
            if key in seen:
                continue
            seen.add(key)
            x = payoffs.get((str(Path(run)), f"{role}:{member}"), [])
            out.append(
                {
                    "regime": regime,
                    "seed": seed,
                    "run": run,
                    "role": role,
                    "member": member,
                    **summarize(rows, role, best),
                    # Each exploiter is a lower bound on the best response: keep the best.
                    "exploit": max(p for p, _ in x) if x else None,
                    "exploit_oob": max(o for _, o in x) if x else None,
                    "exploit_runs": len(x),
                }
            )
    return sorted(out, key=lambda r: (r["role"], r["member"] != "iter0", r["regime"], r["seed"]))


def pooled(rows: list[dict]) -> list[dict]:
    """Per (role, member kind, regime): mean and std over seeds of each number."""
    groups = defaultdict(list)
    for r in rows:
        kind = "warm-up" if r["member"] == "iter0" else "final"
        groups[(r["role"], kind, r["regime"])].append(r)
    out = []
    for (role, kind, regime), rs in groups.items():
        row = {"role": role, "member": kind, "regime": regime, "seeds": [r["seed"] for r in rs]}
        for k in NUMBERS:
            if k == "at_best":
                row[k] = "+".join(r[k] for r in rs)
                continue
            v = [r[k] for r in rs if r[k] is not None]
            sd = float(np.std(v, ddof=1)) if len(v) > 1 else float("nan")
            row[k] = {"mean": float(np.mean(v)), "std": sd} if v else None
        out.append(row)
    return out


def _fmt(v, pct: bool = False) -> str:
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    if isinstance(v, dict):
        if np.isnan(v["std"]):  # one seed: no spread to give
            return _fmt(v["mean"], pct)
        return f"{v['mean']:.1f} ± {v['std']:.1f}" if pct else f"{v['mean']:.2f} ± {v['std']:.2f}"
    return f"{v:.1f}" if pct else f"{v:.2f}"


def markdown(rows: list[dict], pools: list[dict]) -> str:
    """The per-league table and the pooled one."""
    head = (
        "| role | member | regime | seed | vs scripts | at/below best script | exits mean % | "
        "worst % | `flank` | best exploiter's payoff | its exits % |\n| --- | --- | --- | ---: |"
        + " ---: |"
        * 7
    )
    lines = [head]
    for r in rows:
        cells = [_fmt(r[k], "oob" in k) for k in NUMBERS]
        lines.append(
            f"| {r['role']} | {r['member']} | {r['regime']} | {r['seed']} | "
            + " | ".join(cells)
            + " |"
        )
    lines += ["", head.replace("| seed |", "| seeds |")]
    for p in pools:
        cells = [_fmt(p[k], "oob" in k) for k in NUMBERS]
        seeds = ",".join(map(str, p["seeds"]))
        lines.append(
            f"| {p['role']} | {p['member']} | {p['regime']} | {seeds} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gen", nargs="+", required=True, help="generalization.py --json files")
    ap.add_argument("--exploit", nargs="*", default=[], help="agilepe exploit --json files")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="SUBSTRING=LABEL",
        help="runs whose path contains SUBSTRING go by LABEL instead of their regime",
    )
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    variants = {}
    for v in args.variant:
        key, sep, label = v.partition("=")
        if not (sep and key and label):
            ap.error(f"--variant {v!r}: expected SUBSTRING=LABEL, e.g. demo_soft=pfsp-soft")
        variants[key] = label
    for f in [*args.gen, *args.exploit]:
        if not Path(f).is_file():
            ap.error(f"{f}: no such file")
    rows = collect(args.gen, args.exploit, variants)
    pools = pooled(rows)
    print(json.dumps({"leagues": rows, "pooled": pools}) if args.json else markdown(rows, pools))
    return 0


if __name__ == "__main__":
    sys.exit(main())
