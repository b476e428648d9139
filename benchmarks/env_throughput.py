"""Environment throughput: arena-steps per second, 1 vs 1, random actions.

Full pipeline per step: command map, actuator model, domain randomization, RK4, visibility
(cone + occlusion), observation with history, every reward term, termination and auto-reset.
A jitted `lax.scan` of K `batch_step`s over N arenas, the random actions drawn beforehand;
median and best of timed repeats (compilation excluded).

    python benchmarks/env_throughput.py [--sizes 256 2048 16384] [--obstacles 0 4] [--json]
    python benchmarks/env_throughput.py --set pose_latency=0.008 velocity_latency=0.025
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from agilepe.config import ConfigError, override
from agilepe.env import EnvConfig, PursuitEvasion, batch_reset, batch_step


def measure(n: int, obstacles: int, steps: int, repeats: int, sets: Sequence[str] = ()) -> dict:
    """Time `repeats` runs of `steps` steps of `n` arenas with `obstacles` cylinders each,
    the env config changed by `sets` (FIELD=VALUE)."""
    env = PursuitEvasion(override(EnvConfig(num_obstacles=obstacles), list(sets)))
    _, state = batch_reset(env, jax.random.PRNGKey(0), n)

    @jax.jit
    def run(state, key):
        def body(carry, k):
            state, done_count = carry
            ka, ks = jax.random.split(k)
            actions = jax.random.uniform(ka, (n, env.num_agents, 4), minval=-1.0, maxval=1.0)
            obs, state, rew, done, _ = batch_step(env, ks, state, actions)
            return (state, done_count + jnp.sum(done)), jnp.sum(obs[:, 0, 0]) + jnp.sum(rew)

        (state, dones), check = jax.lax.scan(body, (state, 0), jax.random.split(key, steps))
        return state, dones, jnp.sum(check)

    key = jax.random.PRNGKey(1)
    state, dones, check = jax.block_until_ready(run(state, key))
    times, finite = [], bool(jnp.isfinite(check))
    for r in range(repeats):
        t0 = time.perf_counter()
        state, d, check = jax.block_until_ready(run(state, jax.random.PRNGKey(2 + r)))
        times.append(time.perf_counter() - t0)
        finite &= bool(jnp.isfinite(check))
        dones += d
    rates = [n * steps / t for t in times]
    return {
        "arenas": n,
        "obstacles": obstacles,
        "steps": steps,
        "median_steps_per_s": statistics.median(rates),
        "best_steps_per_s": max(rates),
        "episodes_finished": int(dones),
        "finite": finite,
    }


def main() -> None:
    """Parse arguments, run the sweep, print a table or JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 2048, 16384])
    ap.add_argument("--obstacles", type=int, nargs="+", default=[0, 4])
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--set", nargs="+", default=[], metavar="FIELD=VALUE", help="env config overrides"
    )
    args = ap.parse_args()
    try:
        override(EnvConfig(), args.set)
    except ConfigError as e:
        ap.error(f"--set: {e}")
    rows = []
    for k in args.obstacles:
        for n in args.sizes:
            steps = args.steps or max(20, min(400, 1_000_000 // n))
            rows.append(measure(n, k, steps, args.repeats, args.set))
    info = {
        "benchmark": "env_throughput",
        "backend": jax.default_backend(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "set": args.set,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return
    print(f"env throughput (1v1, random actions) on {info['backend']} ({info['cpu_count']} CPUs)")
    print(
        f"{'arenas':>7} {'obstacles':>9} {'steps':>6} {'median M steps/s':>17} {'best':>7} {'episodes':>9}"
    )
    for r in rows:
        print(
            f"{r['arenas']:>7} {r['obstacles']:>9} {r['steps']:>6} {r['median_steps_per_s'] / 1e6:>17.3f} "
            f"{r['best_steps_per_s'] / 1e6:>7.3f} {r['episodes_finished']:>9}"
        )


if __name__ == "__main__":
    main()
