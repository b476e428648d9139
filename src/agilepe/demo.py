"""`agilepe demo` (what `make demo` runs): a short PFSP league, its report and payoff heatmap.

On the quick preset with a small budget (`DEMO_SETS`; 10 to 20 minutes on a 2-core CPU, README):
a warm-up of both roles against the scripted opponents under the online curriculum, then a few
PFSP rounds. It then prints the per-iteration table against the scripted opponents (the
paper's Table), cross-evaluates every archived pursuer against every archived evader plus the
scripted row and column (the paper's payoff figure, with the meta-game's Nash value), and draws
a replay of the final pursuer against the final evader (an image and an interactive HTML page)
and the case-study figure (`CASE_EPISODES` episodes per pairing). Run it again and it continues
an unfinished league, or re-evaluates a finished one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

from agilepe.cli_support import GracefulStop, check_out_dir, check_writable
from agilepe.cli_support import seed as seed_type
from agilepe.config import ConfigError

DEMO_SETS = [
    "regime=pfsp",
    "rounds=3",
    "round_frames=1000000",
    "plateau_min_iterations=60",
    "train.frames=6000000",
    "eval_episodes=128",
]
"""The demo's budget over the quick league preset: a warm-up of up to 6 M frames per role (the
preset's 4 M-frame curriculum), then 3 PFSP rounds of 0.5 to 1 M frames per role."""
CASE_EPISODES = 3
"""Episodes per pairing of the replays and the case-study figure (each pairing compiles one
match, about 6 s on a 2-core CPU; the episodes themselves are cheap)."""


def write_case_studies(out: Path, env, pools: dict, result: dict, seed: int) -> list[Path]:
    """The final pursuer vs the final evader (`result`, recorded) as an HTML replay, and the
    paper's three case studies as one figure; returns their paths."""
    from agilepe.eval.casestudy import CASES, LEARNED, Side, case_episodes, measure, measured
    from agilepe.eval.commands import write_replay_html
    from agilepe.viz.casestudy import plot_casestudy

    sides = {}
    for role, (policy, pool) in pools.items():
        sides[role] = Side(policy, pool.member_params(pool.final_slot()), f"final {role}")
    scripted = [pair for pair, _ in CASES if pair != (LEARNED, LEARNED)]
    rows = measure(env, sides, scripted, CASE_EPISODES, seed)
    rows.append(measured((LEARNED, LEARNED), result, env))
    cases = case_episodes(rows, env)
    dt, cfg = env.cfg.sim.control_dt, env.cfg
    figure = plot_casestudy(out / "casestudy.png", cases, dt, cfg.arena, cfg.fov_half_angle)
    page = write_replay_html(out / "replay.html", env, result, "final pursuer vs final evader")
    return [figure, page]


def cmd_demo(args: argparse.Namespace) -> int:
    """Train (or continue) the demo league, then report, cross-evaluate and draw a replay."""
    from agilepe.eval.commands import write_replay
    from agilepe.eval.crosseval import leavers_line, write_outputs
    from agilepe.eval.match import play
    from agilepe.league.commands import (
        MAX_EPISODES,
        crosseval_league,
        load_league_config,
        run_league,
    )
    from agilepe.league.report import payoff_markdown, report_markdown
    from agilepe.league.run import CONFIG_FILE, LeagueRun

    if not 1 <= args.episodes <= MAX_EPISODES:  # checked before the training it would follow
        raise ConfigError(f"--episodes = {args.episodes}: must be in [1, {MAX_EPISODES}]")
    out = Path(args.out)
    if out.is_dir() and (out / CONFIG_FILE).exists():
        if args.set:
            raise ConfigError(
                f"--set: {out} already holds a league, which continues with its stored config; "
                "drop --set or choose another --out"
            )
        check_writable(out, "--out")
        run = LeagueRun.resume(out)
        state = "finished; re-evaluating" if run.done else "continuing"
        print(f"{out} already holds a league ({state})", file=sys.stderr)
    else:
        sets = [*DEMO_SETS, f"train.seed={args.seed}", *(args.set or [])]
        cfg = load_league_config("quick", None, sets)
        check_out_dir(out, "--out", "league")
        run = LeagueRun.create(cfg, out)
    if not run.done:
        with GracefulStop() as stop:
            run_league(run, quiet=args.quiet, should_stop=lambda: stop.requested)
        if stop.requested and not run.done:
            print(
                f"{stop.name}: the league is checkpointed; run the same command again to "
                "continue it",
                file=sys.stderr,
            )
            return stop.exit_code
    report = report_markdown(out)
    print(f"cross-evaluating over {args.episodes} episodes per pair…", file=sys.stderr)
    cfg, env, pools, cross = crosseval_league(out, args.episodes, args.seed)
    title = f"{cfg.regime.upper()} demo league: pursuer in-FOV rate"
    files = write_outputs(cross, out, title)
    (pp, ppool), (ep, epool) = pools["pursuer"], pools["evader"]
    params = env.default_params().replace(randomization=np.float32(0.0))
    replay = out / "replay.png"
    r = play(
        env,
        pp,
        ep,
        jax.random.PRNGKey(args.seed + 1),
        CASE_EPISODES,
        pursuer_params=ppool.member_params(ppool.final_slot()),
        evader_params=epool.member_params(epool.final_slot()),
        env_params=params,
        record=CASE_EPISODES,
    )
    write_replay(replay, env, r)
    figure, page = write_case_studies(out, env, pools, r, args.seed + 1)
    (out / "report.md").write_text(report + "\n")
    if args.json:
        files = {"casestudy": str(figure), "replay_html": str(page)}
        print(json.dumps({"run": str(out), "rounds": cfg.rounds, "crosseval": cross, **files}))
        return 0
    n = cross["nash"]
    frames = run.sides["pursuer"].frames
    print(
        f"\n# {cfg.regime.upper()} league in {out}: {cfg.rounds} rounds, "
        f"{frames / 1e6:.1f} M league frames per role after the warm-up\n"
    )
    print(report)
    print(
        f"\ncross-evaluation, {args.episodes} episodes per pair (rows: pursuers; columns: "
        "evaders; cell: the pursuer's in-FOV rate):\n"
    )
    print(payoff_markdown(cross))
    print(
        f"\nmeta-game Nash value {n['value']:.3f} (pursuer support "
        f"{', '.join(n['pursuer_support'])}; evader support {', '.join(n['evader_support'])})"
    )
    if (line := leavers_line(cross)) is not None:
        print(line)
    print(f"\nheatmap: {files[-1]}   replay: {replay}   report: {out}/report.md")
    print(f"case studies: {figure}   interactive 3-D replay: {page}")
    print(f"logs: {out}/metrics.jsonl, TensorBoard: {out}/tb")
    return 0


def add_command(sub) -> None:
    """Register `demo` on the `agilepe` sub-parser."""
    p = sub.add_parser("demo", help="a short PFSP league (quick preset): report, payoff heatmap")
    p.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a league field (full tree paths, e.g. train.frames=2000000; "
        "`agilepe config league`)",
    )
    p.add_argument(
        "--episodes", type=int, default=32, help="cross-evaluation episodes per pair (default 32)"
    )
    p.add_argument("--seed", type=seed_type, default=0, help="PRNG seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the cross-evaluation as JSON")
    p.set_defaults(func=cmd_demo)
