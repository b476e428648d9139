"""Learning from scratch against scripted opponents, on a wall-clock budget.

    python benchmarks/learn_vs_scripted.py [--minutes 15] [--task pursuer|evader|both] [--json]

(a) a pursuer against scripted:flee, (b) an evader against scripted:pn, both perception-limited,
each trained from scratch with the quick preset for `--minutes` of wall clock (compilation and
the periodic evaluations included). The first stage runs with its online curriculum (FOV
annealed from 180° to nominal, randomization and opponent speed ramped up over the first
`--anneal-frames`); the plateau rule is off, so the whole budget trains. The script prints the
in-FOV curve over time (training rate, plus a 128-episode deterministic evaluation every
`--eval-every` seconds) and a final 512-episode evaluation: deterministic actions, nominal FOV,
nominal dynamics. Targets: (a) beats the best scripted pursuer against flee; (b) holds PN below
the best scripted evader against PN. The scripted references are measured here too, on the
same initial conditions.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from agilepe.env import PursuitEvasion
from agilepe.eval.match import play
from agilepe.eval.table import summarize
from agilepe.policies.scripted import names, resolve
from agilepe.rl.config_train import load_config
from agilepe.rl.run import TrainRun, load_learned

TASKS = {
    "pursuer": ("evader_opponent", "scripted:flee"),
    "evader": ("pursuer_opponent", "scripted:pn"),
}


def evaluate(env, role, learned, params, opponent, episodes, seed=1234):
    """summarize() of the learned policy of `role` against `opponent`, nominal dynamics."""
    p = env.default_params().replace(randomization=np.float32(0.0))
    key = jax.random.PRNGKey(seed)
    if role == "pursuer":
        r = play(env, learned, opponent, key, episodes, pursuer_params=params, env_params=p)
    else:
        r = play(env, opponent, learned, key, episodes, evader_params=params, env_params=p)
    return summarize(r, env.cfg.sim.control_dt)


def scripted_reference(env, role, opponent_name, episodes, seed=1234):
    """The best scripted policy of `role` against the opponent: (name, in-FOV rate)."""
    p = env.default_params().replace(randomization=np.float32(0.0))
    opp = resolve(opponent_name)
    best = None
    for name in names(role):
        mine = resolve(name)
        pair = (mine, opp) if role == "pursuer" else (opp, mine)
        rate = summarize(
            play(env, *pair, jax.random.PRNGKey(seed), episodes, env_params=p),
            env.cfg.sim.control_dt,
        )
        score = rate["in_fov_rate"] if role == "pursuer" else -rate["in_fov_rate"]
        if best is None or score > best[2]:
            best = (name, rate["in_fov_rate"], score)
    return best[0], best[1]


def run_task(role, args, out_dir: Path) -> dict:
    """Train one role for the budget; the curve and the final evaluation."""
    field, opponent = TASKS[role]
    sets = [
        f"role={role}",
        f"{field}={opponent}",
        f"frames={10**12}",
        "convergence.enabled=false",
        "refine.enabled=false",
        f"curriculum.anneal_frames={args.anneal_frames}",
        f"checkpoint_every={10**6}",
        f"seed={args.seed}",
        *args.set,
    ]
    cfg = load_config("quick", None, sets)
    run = TrainRun.create(cfg, out_dir / role)
    env = PursuitEvasion(cfg.env)
    policy_opp = resolve(opponent)
    budget = args.minutes * 60.0
    start = time.perf_counter()
    curve, next_eval = [], args.eval_every
    while time.perf_counter() - start < budget:
        run.train(max_iterations=10)
        row = run.learners[0].last
        t = time.perf_counter() - start
        point = {"seconds": round(t, 1), "frames": run.learners[0].frames}
        point["train_in_fov"] = round(float(row[f"{role}/step_in_fov"]), 4)
        if t >= next_eval:
            run.save("probe")
            pol, params, _ = load_learned(run.run_dir, role)
            point["eval_in_fov"] = round(
                evaluate(env, role, pol, params, policy_opp, 128)["in_fov_rate"], 4
            )
            next_eval += args.eval_every
            if not args.json:
                print(
                    f"  {role} {t:6.0f} s  {point['frames'] / 1e6:6.1f} M frames  train in-FOV "
                    f"{point['train_in_fov']:.3f}  eval in-FOV {point['eval_in_fov']:.3f}",
                    file=sys.stderr,
                    flush=True,
                )
        curve.append(point)
    run.save("final")
    pol, params, _ = load_learned(run.run_dir, role)
    final = evaluate(env, role, pol, params, policy_opp, 512)
    ref_name, ref_rate = scripted_reference(env, role, opponent, 512)
    beats = (
        final["in_fov_rate"] > ref_rate if role == "pursuer" else final["in_fov_rate"] < ref_rate
    )
    return {
        "role": role,
        "opponent": opponent,
        "minutes": args.minutes,
        "frames": run.learners[0].frames,
        "curve": curve,
        "final": final,
        "best_scripted": {"name": ref_name, "in_fov_rate": ref_rate},
        "target_met": bool(beats),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=15.0, help="wall clock per task")
    p.add_argument("--task", choices=("pursuer", "evader", "both"), default="both")
    p.add_argument("--anneal-frames", type=int, default=15_000_000, help="curriculum length")
    p.add_argument("--eval-every", type=float, default=180.0, help="seconds between probes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], help="extra config override")
    p.add_argument("--keep", help="keep the runs in this directory (default: a temp dir)")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args()
    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="agilepe-learn-"))
    tasks = ("pursuer", "evader") if args.task == "both" else (args.task,)
    results = []
    try:
        for role in tasks:
            if not args.json:
                print(
                    f"({'a' if role == 'pursuer' else 'b'}) {role} vs {TASKS[role][1]}, "
                    f"{args.minutes:g} min from scratch",
                    file=sys.stderr,
                )
            results.append(run_task(role, args, out))
    finally:
        if not args.keep:
            shutil.rmtree(out, ignore_errors=True)
    if args.json:
        print(json.dumps(results))
        return
    for r in results:
        f, ref = r["final"], r["best_scripted"]
        want = ">" if r["role"] == "pursuer" else "<"
        print(
            f"\n{r['role']} vs {r['opponent']}: {r['frames'] / 1e6:.1f} M frames in {r['minutes']:g} min"
        )
        print("  seconds  frames(M)  train in-FOV  eval in-FOV")
        for pt in r["curve"]:
            if "eval_in_fov" in pt:
                print(
                    f"  {pt['seconds']:7.0f}  {pt['frames'] / 1e6:9.1f}  {pt['train_in_fov']:12.3f}  {pt['eval_in_fov']:11.3f}"
                )
        print(
            f"  final (512 episodes, deterministic, nominal): in-FOV {f['in_fov_rate']:.3f} ± "
            f"{f['in_fov_ci95']:.3f}, capture {100 * f['capture']:.1f} %, out of bounds "
            f"{100 * f['out_of_bounds']:.1f} %"
        )
        print(
            f"  best scripted {r['role']}: {ref['name']} at {ref['in_fov_rate']:.3f}; target "
            f"in-FOV {want} {ref['in_fov_rate']:.3f}: {'met' if r['target_met'] else 'NOT met'}"
        )


if __name__ == "__main__":
    main()
