"""`agilepe behaviours RUN|LEAGUE`: the paper's behaviours, measured, with the rules that find
them, and (--figure) the case-study figure."""

from __future__ import annotations

import argparse
import json
import math

from agilepe.cli_support import check_out_file
from agilepe.cli_support import seed as seed_type
from agilepe.config import ConfigError

MAX_EPISODES = 1024
"""Most episodes per pairing (every one is recorded in memory)."""
COLUMNS = (
    ("in-FOV", "in_fov_rate", "{:.2f}"),
    ("oob %", "out_of_bounds", "pct"),
    ("ep s", "duration_s", "{:.1f}"),
    ("rear %", "rear_fraction", "pct"),
    ("dash ×", "dash_ratio", "{:.2f}"),
    ("wait ×", "wait_ratio", "{:.2f}"),
    ("dist m", "distance_mean", "dist"),
    ("LOS rad/s", "los_rate", "{:.2f}"),
    ("dodge/s", "dodges_per_s", "{:.3f}"),
    ("rev/s", "reversals_per_s", "{:.3f}"),
    ("circ/min", "circlings_per_s", "min"),
    ("osc Hz (share)", "oscillation_hz", "osc"),
)
"""The printed table: (header, summary key, format)."""


def _cell(s: dict, key: str, fmt: str) -> str:
    x = s[key]
    if not math.isfinite(x):
        return "–"
    if fmt == "pct":
        return f"{100 * x:.0f}"
    if fmt == "dist":
        return f"{x:.2f} ± {s['distance_std']:.2f}"
    if fmt == "min":
        return f"{60 * x:.1f}"
    if fmt == "osc":
        return f"{x:.2f} ({100 * s['oscillation_power']:.0f} %)"
    return fmt.format(x)


def _short(spec: str) -> str:
    return spec.removeprefix("scripted:")


def markdown_table(rows: list[dict]) -> str:
    """The measured pairings as a Markdown table (the README's)."""
    head = ["pursuer", "evader", *(h for h, _, _ in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "| --- | --- |" + " ---: |" * len(COLUMNS)]
    for r in rows:
        cells = [_short(r["pursuer"]), _short(r["evader"])]
        cells += [_cell(r["summary"], k, f) for _, k, f in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _print_table(rows: list[dict], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("pursuer")
    table.add_column("evader")
    for h, _, _ in COLUMNS:
        table.add_column(h, justify="right")
    for r in rows:
        cells = [_cell(r["summary"], k, f) for _, k, f in COLUMNS]
        table.add_row(_short(r["pursuer"]), _short(r["evader"]), *cells)
    Console(width=160).print(table)


def _opponents(text: str | None) -> tuple[list[str] | None, list[str] | None]:
    """(scripted pursuers, scripted evaders) of --opponents, or (None, None) for all."""
    from agilepe.policies.scripted import REGISTRY

    if text is None:
        return None, None
    found: dict[str, list[str]] = {"pursuer": [], "evader": []}
    for name in (n.strip().removeprefix("scripted:") for n in text.split(",")):
        if name not in REGISTRY:
            raise ConfigError(
                f"--opponents: no scripted policy {name!r} (one of {', '.join(REGISTRY)})"
            )
        found[REGISTRY[name].role].append(f"scripted:{name}")
    return found["pursuer"], found["evader"]


def verdict_lines(verdicts: list[dict]) -> list[str]:
    """The behaviours found, one paragraph each: the rule, the paper's pairing's numbers, and
    the other pairings where it appears."""
    lines = []
    for v in verdicts:
        if not v["pairings"]:
            lines.append(f"- {v['name']}: not measured (no learned {v['role']})")
            continue
        first, rest = v["pairings"][0], v["pairings"][1:]
        mark = "APPEARS" if first["appears"] else "absent"
        vs = f"learned {v['role']} vs {_short(first['opponent'])}"
        lines.append(f"- {v['name']} ({vs}): {mark} — {first['numbers']}")
        also = [_short(p["opponent"]) for p in rest if p["appears"]]
        lines.append(f"    also against: {', '.join(also) if also else 'none'}; rule: {v['rule']}")
    return lines


def cmd_behaviours(args: argparse.Namespace) -> int:
    """Measure a run's final policies against every scripted opponent and each other."""
    from rich.console import Console

    from agilepe.eval.casestudy import CASES, case_episodes, final_policies, measure, pairings
    from agilepe.eval.tactics import verdicts

    if not 1 <= args.episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes = {args.episodes}: must be in [1, {MAX_EPISODES}]")
    pursuers, evaders = _opponents(args.opponents)
    figure = check_out_file(args.figure, "--figure", (".png",), args.force) if args.figure else None
    sides, env = final_policies(args.run, "RUN")
    pairs = pairings(sides, pursuers, evaders)
    if figure is not None and not any(pair in pairs for pair, _ in CASES):
        raise ConfigError("--figure: no case-study pairing among the measured ones")
    console = Console(stderr=True)
    strength = 1.0 if args.randomize else 0.0
    with console.status("") as status:
        rows = measure(
            env,
            sides,
            pairs,
            args.episodes,
            args.seed,
            strength,
            progress=lambda label: status.update(f"{args.episodes} episodes: {label}…"),
        )
    found = verdicts(rows)
    files = []
    if figure is not None:
        from agilepe.viz.casestudy import plot_casestudy

        cases = case_episodes(rows, env)
        dt = env.cfg.sim.control_dt
        files.append(str(plot_casestudy(figure, cases, dt, env.cfg.arena, env.cfg.fov_half_angle)))
    learned = {role: s.label for role, s in sides.items()}
    if args.json:
        keep = ("pursuer", "evader", "summary")
        out = {
            "run": str(args.run),
            "learned": learned,
            "episodes": args.episodes,
            "seed": args.seed,
            "randomization": strength,
            "pairings": [
                {**{k: r[k] for k in keep}, "episodes": r["behaviour"]["episodes"]} for r in rows
            ],
            "behaviours": found,
            "files": files,
        }
        print(json.dumps(out, default=float))
        return 0
    for role, label in learned.items():
        print(f"learned {role}: {label}")
    title = (
        f"{args.episodes} episodes per pairing, seed {args.seed}, "
        f"{'randomized' if args.randomize else 'nominal'} dynamics"
    )
    if args.markdown:
        print(f"\n{title}\n\n{markdown_table(rows)}")
    else:
        _print_table(rows, title)
    print("\nthe paper's behaviours (rules in agilepe.eval.tactics):")
    print("\n".join(verdict_lines(found)))
    print("not measured: baiting, counter-pursuit (no definition in the paper to measure)")
    if files:
        print(f"\ncase-study figure (median episode by in-FOV rate): {files[0]}")
    return 0


def add_command(sub) -> None:
    """Register `behaviours` on the `agilepe` sub-parser."""
    p = sub.add_parser(
        "behaviours",
        help="measure the paper's behaviours of a run's final policies",
        description="Play a train run's or a league's final policies against every scripted "
        "opponent of the other role and (a league, or a run of both roles) against each "
        "other; measure the behaviour metrics (agilepe.eval.behaviour: rear-hemisphere time "
        "and dash, standoff distance and line-of-sight rate, dodges, reversals, circling, "
        "lateral oscillation) and say which of the paper's behaviours appear, by the rules of "
        "agilepe.eval.tactics.",
    )
    p.add_argument("run", metavar="RUN|LEAGUE", help="a train run or league directory")
    p.add_argument(
        "--episodes",
        type=int,
        default=32,
        help=f"episodes per pairing, in [1, {MAX_EPISODES}] (default 32)",
    )
    p.add_argument(
        "--seed", type=seed_type, default=0, help="PRNG seed of the initial conditions (default 0)"
    )
    p.add_argument(
        "--opponents",
        metavar="NAMES",
        help="comma-separated scripted opponents to measure against, e.g. tracker,spin "
        "(default: every scripted pursuer and evader)",
    )
    p.add_argument(
        "--randomize", action="store_true", help="domain randomization on (default nominal)"
    )
    p.add_argument(
        "--figure",
        metavar="PATH",
        help="also write the case-study figure (.png): learned evader vs tracker, learned "
        "pursuer vs spin, learned vs learned, each its median episode (default: none)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --figure file")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.add_argument("--json", action="store_true", help="print everything measured as JSON")
    p.set_defaults(func=cmd_behaviours)
