"""Training frames/s against the number of devices the arenas are split over (`rl.devices`).

    python benchmarks/scaling.py [--preset quick] [--devices 1 2 4 8] [--iterations 5] [--json]
    python benchmarks/scaling.py --host-devices 2    # CPU: force 2 host devices first

For each device count k it times whole jitted iterations (after compilation) of a pursuer
against scripted:flee with the preset's arenas split over the first k devices: strong scaling,
the same total arenas on every row (`--weak` multiplies them by k instead). It also reports
each count's speed-up over one device and its parallel efficiency.

On a CPU, `--host-devices N` sets `--xla_force_host_platform_device_count=N` before JAX starts:
those devices share the same cores, so the rows measure the cost of the partitioned program
(collectives, gathers), not a speed-up. On a machine with several GPUs, leave it out: the
rows then use real devices.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _force_host_devices(argv: list[str]) -> None:
    """Apply --host-devices before JAX is imported (XLA reads the flag once, at start-up)."""
    if "--host-devices" in argv:
        n = argv[argv.index("--host-devices") + 1]
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}"


_force_host_devices(sys.argv)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from agilepe.env import PursuitEvasion  # noqa: E402
from agilepe.policies.scripted import resolve  # noqa: E402
from agilepe.rl import devices as D  # noqa: E402
from agilepe.rl.config_train import load_config  # noqa: E402
from agilepe.rl.learner import IterationValues  # noqa: E402
from agilepe.rl.train import Trainer  # noqa: E402


def measure(preset: str, devices: int, iterations: int, weak: bool) -> dict:
    """Frames/s of `iterations` timed iterations of `preset` on `devices` devices."""
    sets = []
    if weak:
        base = load_config(preset).ppo.num_envs
        sets.append(f"ppo.num_envs={base * devices}")
    cfg = load_config(preset, None, sets)
    env = PursuitEvasion(cfg.env)
    mesh = D.arena_mesh(devices)
    trainer = Trainer(env, "pursuer", resolve("scripted:flee"), cfg.net, cfg.ppo, 1000, mesh)
    carry = trainer.init(jax.random.PRNGKey(0))
    f = jnp.float32
    cur = IterationValues(f(jnp.pi), f(1.0), f(1.0), f(cfg.env.reward.smooth), f(1.0))
    t0 = time.perf_counter()
    carry, m = trainer.iteration(carry, cur)
    jax.block_until_ready((carry, m))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(iterations):
        carry, m = trainer.iteration(carry, cur)
    jax.block_until_ready((carry, m))
    per_it = (time.perf_counter() - t0) / iterations
    return {
        "devices": devices,
        "num_envs": cfg.ppo.num_envs,
        "num_steps": cfg.ppo.num_steps,
        "seconds_per_iteration": per_it,
        "frames_per_second": cfg.frames_per_iteration / per_it,
        "compile_seconds": compile_s,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="quick")
    p.add_argument(
        "--devices", type=int, nargs="+", help="device counts (default: 1, 2, 4, … up to all)"
    )
    p.add_argument("--iterations", type=int, default=5, help="timed iterations per count")
    p.add_argument("--weak", action="store_true", help="arenas × k on k devices (weak scaling)")
    p.add_argument("--host-devices", type=int, help="CPU: force this many host devices")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args()
    have = D.available()
    counts = args.devices or [k for k in (1, 2, 4, 8, 16, 32, 64) if k <= have]
    rows = [measure(args.preset, k, args.iterations, args.weak) for k in counts]
    base = rows[0]["frames_per_second"] / rows[0]["devices"]
    for r in rows:
        r["speedup"] = r["frames_per_second"] / rows[0]["frames_per_second"]
        r["efficiency"] = r["frames_per_second"] / (base * r["devices"])
    kind = jax.devices()[0]
    out = {
        "device": str(kind),
        "platform": kind.platform,
        "forced_host_devices": args.host_devices,
        "cpu_cores": os.cpu_count(),
        "preset": args.preset,
        "scaling": "weak" if args.weak else "strong",
        "rows": rows,
    }
    if args.json:
        print(json.dumps(out))
        return
    shared = (
        f" ({args.host_devices} forced host devices on {os.cpu_count()} cores: overhead, "
        "not speed-up)"
        if args.host_devices
        else ""
    )
    print(f"{out['scaling']} scaling of `{args.preset}` on {kind.platform}{shared}")
    print(
        f"{'devices':>7} {'arenas×steps':>13} {'s/iter':>8} {'frames/s':>10} "
        f"{'speed-up':>9} {'efficiency':>10} {'compile s':>9}"
    )
    for r in rows:
        print(
            f"{r['devices']:>7} {r['num_envs']:>7}×{r['num_steps']:<5} "
            f"{r['seconds_per_iteration']:>8.3f} {r['frames_per_second']:>10.0f} "
            f"{r['speedup']:>9.2f} {100 * r['efficiency']:>9.0f}% {r['compile_seconds']:>9.1f}"
        )
    print("target on GPUs: >= 1 M training frames/s")


if __name__ == "__main__":
    main()
