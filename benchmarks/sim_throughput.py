"""Simulator throughput: drone control-steps per second (10 RK4 sub-steps + actuator each).

Runs a jitted `lax.scan` of K control steps over N drones with the full pipeline (command
map, actuator delay/smoothing/gains, domain-randomized parameters, RK4) and reports the
median and best of several timed repeats after a warm-up (compilation excluded).

    python benchmarks/sim_throughput.py [--sizes 1 256 4096 32768] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from agilepe import sim
from agilepe.sim import quaternion as Q
from agilepe.sim.config import ActuatorConfig, SimConfig


def measure(n: int, steps: int, repeats: int, cfg: SimConfig) -> dict:
    """Time `repeats` runs of `steps` control steps for `n` drones; return rates."""
    key = jax.random.PRNGKey(0)
    state = sim.reset(key, cfg, jnp.full((n, 3), 1.5), Q.identity((n,)))
    actions = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (steps, n, 4))

    @jax.jit
    def run(state, actions):
        return jax.lax.scan(lambda s, a: (sim.step(s, a, cfg), None), state, actions)[0]

    state = jax.block_until_ready(run(state, actions))  # compile + warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(run(state, actions))
        times.append(time.perf_counter() - t0)
    rates = [n * steps / t for t in times]
    return {
        "drones": n,
        "steps": steps,
        "median_steps_per_s": statistics.median(rates),
        "best_steps_per_s": max(rates),
        "finite": bool(jnp.all(jnp.isfinite(state.pos))),
    }


def main() -> None:
    """Parse arguments, run the sweep, print a table or JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 256, 4096, 32768])
    ap.add_argument("--steps", type=int, default=None, help="control steps per timed run")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-actuator", action="store_true", help="kinematics only (for comparison)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    cfg = SimConfig(actuator=ActuatorConfig(enabled=not args.no_actuator))
    rows = []
    for n in args.sizes:
        # Enough work per timed run that dispatch overhead does not dominate.
        steps = args.steps or max(20, min(2000, 2_000_000 // max(n, 1)))
        rows.append(measure(n, steps, args.repeats, cfg))
    info = {
        "benchmark": "sim_throughput",
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "jax": jax.__version__,
        "actuator": not args.no_actuator,
        "randomization": cfg.randomization.enabled,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return
    print(
        f"sim throughput on {info['backend']} ({info['cpu_count']} CPUs), jax {info['jax']}, "
        f"actuator {'on' if info['actuator'] else 'off'}, randomization on"
    )
    print(f"{'drones':>8} {'steps':>6} {'median M steps/s':>17} {'best M steps/s':>15}")
    for r in rows:
        print(
            f"{r['drones']:>8} {r['steps']:>6} {r['median_steps_per_s'] / 1e6:>17.3f} "
            f"{r['best_steps_per_s'] / 1e6:>15.3f}"
        )


if __name__ == "__main__":
    main()
