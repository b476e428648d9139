"""`agilepe demo` (what `make demo` runs): train a pursuer, evaluate it honestly, draw a replay.

Trains a pursuer against `scripted:flee` with the quick preset (a few minutes on a laptop CPU),
then evaluates it over 512 episodes (deterministic actions, nominal FOV and dynamics) beside the
best scripted pursuer on the same initial conditions, and writes a replay PNG. Run it again and
it continues an unfinished run, or re-evaluates a finished one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

from agilepe.rl import checkpoint as C


def cmd_demo(args: argparse.Namespace) -> int:
    """Train (or continue), evaluate beside the scripted pursuers, write a replay."""
    from agilepe.control.registry import names, resolve
    from agilepe.env import PursuitEvasion
    from agilepe.eval.commands import write_replay
    from agilepe.eval.match import play
    from agilepe.eval.table import summarize
    from agilepe.rl.commands import run_with_progress
    from agilepe.rl.config_train import load_config
    from agilepe.rl.run import TrainRun, load_learned

    out = Path(args.out)
    sets = ["role=pursuer", f"evader_opponent={args.opponent}", f"seed={args.seed}"]
    if args.frames is not None:
        sets.append(f"frames={args.frames}")
    sets += args.set or []
    if C.latest(out) is not None or (out / "config.yaml").exists():
        run = TrainRun.resume(out)
        state = "finished; re-evaluating" if run.done else "continuing"
        print(f"{out} already holds a run ({state})", file=sys.stderr)
    else:
        run = TrainRun.create(load_config("quick", None, sets), out)
        print(
            f"training a pursuer against {args.opponent} (quick preset) in {out}", file=sys.stderr
        )
    if not run.done:
        run_with_progress(run)
    cfg = run.cfg
    env = PursuitEvasion(cfg.env)
    params = env.default_params().replace(randomization=np.float32(0.0))
    key = jax.random.PRNGKey(args.seed + 1)
    opponent = resolve(cfg.evader_opponent)
    learned, p_params, _ = load_learned(out, "pursuer")
    rows = []
    print(f"evaluating over {args.episodes} episodes…", file=sys.stderr)
    for name, policy, pp in [("learned (" + str(out) + ")", learned, p_params)] + [
        (n, resolve(n), None) for n in names("pursuer")
    ]:
        r = play(env, policy, opponent, key, args.episodes, pursuer_params=pp, env_params=params)
        rows.append({"pursuer": name, **summarize(r, env.cfg.sim.control_dt)})
    replay = out / "replay.png"
    r = play(env, learned, opponent, key, 3, pursuer_params=p_params, env_params=params, record=3)
    write_replay(replay, env, r)
    if args.json:
        print(json.dumps({"run": str(out), "evader": cfg.evader_opponent, "rows": rows}))
        return 0
    print(
        f"\npursuers vs {cfg.evader_opponent}: {args.episodes} episodes each, deterministic, "
        "nominal FOV and dynamics, same initial conditions"
    )
    print(f"{'pursuer':<28} {'in-FOV rate':>16} {'capture':>8} {'out':>6} {'distance':>9}")
    for row in rows:
        print(
            f"{row['pursuer']:<28} {row['in_fov_rate']:>9.3f} ± {row['in_fov_ci95']:.3f} "
            f"{100 * row['capture']:>7.1f}% {100 * row['out_of_bounds']:>5.1f}% "
            f"{row['mean_distance']:>7.2f} m"
        )
    best = max(rows[1:], key=lambda x: x["in_fov_rate"])
    verdict = "beats" if rows[0]["in_fov_rate"] > best["in_fov_rate"] else "does not beat"
    print(
        f"\nthe learned pursuer {verdict} the best scripted one ({best['pursuer']}); "
        f"{run.learners[0].frames / 1e6:.1f} M training frames"
    )
    print(f"replay: {replay}   logs: {out}/metrics.jsonl, TensorBoard: {out}/tb")
    return 0


def add_command(sub) -> None:
    """Register `demo` on the `agilepe` sub-parser."""
    p = sub.add_parser("demo", help="train a pursuer (quick preset), evaluate it, draw a replay")
    p.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")
    p.add_argument("--opponent", default="scripted:flee", help="the scripted evader to train on")
    p.add_argument("--frames", type=int, help="first-stage frames (default: the quick preset's)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a train field")
    p.add_argument("--episodes", type=int, default=512, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    p.add_argument("--json", action="store_true", help="print the evaluation as JSON")
    p.set_defaults(func=cmd_demo)
