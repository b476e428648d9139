"""End-to-end training throughput (rollout + GAE + update) and its fraction of matmul peak.

    python benchmarks/train_throughput.py [--presets quick paper] [--iterations 10] [--json]
    python benchmarks/train_throughput.py --presets quick --set ppo.symmetry_coef=1.0

For each preset it times whole jitted iterations (after compilation) of a pursuer against
scripted:flee and reports frames/s. It counts the multiply-adds of every network pass in an
iteration (rollout: actor, critic on the state, critic on the next state; update: forward
plus backward ≈ 3× forward of actor and critic, for epochs × batch samples) and divides the
achieved rate by the machine's float32 matmul peak, which it measures itself (the best of
square jnp.dot products up to 4096). The simulator's own arithmetic is not matmul work and
is not counted, so the fraction is what the networks get out of the whole iteration's time.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from agilepe.env import PursuitEvasion
from agilepe.policies.scripted import resolve
from agilepe.rl.config_train import load_config
from agilepe.rl.learner import IterationValues
from agilepe.rl.train import Trainer


def matmul_peak(sizes=(512, 1024, 2048, 4096), repeats: int = 5) -> dict:
    """Best measured float32 FLOP/s of an n×n by n×n product (2n³ FLOPs)."""
    best = {"flops": 0.0, "n": 0}
    f = jax.jit(jnp.dot)
    for n in sizes:
        a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
        b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
        f(a, b).block_until_ready()
        for _ in range(repeats):
            t0 = time.perf_counter()
            f(a, b).block_until_ready()
            rate = 2.0 * n**3 / (time.perf_counter() - t0)
            if rate > best["flops"]:
                best = {"flops": rate, "n": n}
    return best


def mlp_flops(sizes: list[int]) -> int:
    """FLOPs of one forward pass of one sample through Dense layers of these widths."""
    return sum(2 * a * b for a, b in zip(sizes, sizes[1:]))


def iteration_flops(env, cfg) -> float:
    """Network FLOPs of one training iteration (rollout passes plus the update)."""
    net, ppo = cfg.net, cfg.ppo
    actor = mlp_flops([env.obs_dim, *net.actor_hidden, 4])
    critic = mlp_flops([env.global_state_dim, *net.critic_hidden, 1])
    samples = ppo.num_envs * ppo.num_steps * env.num_pursuers
    rollout = samples * (actor + 2 * critic)
    update = ppo.epochs * samples * 3 * (actor + critic)
    return float(rollout + update)


def measure(preset: str, iterations: int, peak: float, sets: list[str] | None = None) -> dict:
    """Frames/s and matmul fraction of `iterations` timed iterations of a preset."""
    cfg = load_config(preset, sets=sets)
    env = PursuitEvasion(cfg.env)
    trainer = Trainer(env, "pursuer", resolve("scripted:flee"), cfg.net, cfg.ppo, 1000)
    carry = trainer.init(jax.random.PRNGKey(0))
    f = jnp.float32
    cur = IterationValues(f(jnp.pi), f(1.0), f(1.0), f(cfg.env.reward.smooth), f(1.0))
    t0 = time.perf_counter()
    carry, m = trainer.iteration(carry, cur)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(iterations):
        carry, m = trainer.iteration(carry, cur)
    jax.block_until_ready(m)
    per_it = (time.perf_counter() - t0) / iterations
    frames = cfg.frames_per_iteration
    flops = iteration_flops(env, cfg)
    return {
        "preset": preset,
        "num_envs": cfg.ppo.num_envs,
        "num_steps": cfg.ppo.num_steps,
        "hidden": list(cfg.net.actor_hidden),
        "seconds_per_iteration": per_it,
        "frames_per_second": frames / per_it,
        "compile_seconds": compile_s,
        "network_gflop_per_iteration": flops / 1e9,
        "matmul_fraction_of_peak": flops / per_it / peak,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=["quick", "paper"])
    p.add_argument("--iterations", type=int, default=10, help="timed iterations per preset")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides, each preset"
    )
    args = p.parse_args()
    peak = matmul_peak()
    rows = [measure(name, args.iterations, peak["flops"], args.set) for name in args.presets]
    out = {
        "device": str(jax.devices()[0]),
        "matmul_peak_gflops": peak["flops"] / 1e9,
        "peak_at_n": peak["n"],
        "presets": rows,
        "overrides": args.set,
    }
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"device {out['device']}: float32 matmul peak {out['matmul_peak_gflops']:.1f} GFLOP/s "
        f"(n = {peak['n']})"
    )
    print(
        f"{'preset':<8} {'arenas×steps':>13} {'hidden':>11} {'s/iter':>8} {'frames/s':>10} "
        f"{'net GFLOP/it':>13} {'of peak':>8}"
    )
    for r in rows:
        print(
            f"{r['preset']:<8} {r['num_envs']:>7}×{r['num_steps']:<5} "
            f"{'×'.join(map(str, r['hidden'])):>11} {r['seconds_per_iteration']:>8.3f} "
            f"{r['frames_per_second']:>10.0f} {r['network_gflop_per_iteration']:>13.2f} "
            f"{100 * r['matmul_fraction_of_peak']:>7.1f}%"
        )
    print("target: >= 35 % of peak over a whole iteration")


if __name__ == "__main__":
    main()
