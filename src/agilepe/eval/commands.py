"""`agilepe list-opponents` and `agilepe eval`: the command-line side of evaluation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from agilepe.config import ConfigError, load_yaml, override
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.scripted import REGISTRY, names, resolve


def env_from_args(args: argparse.Namespace) -> PursuitEvasion:
    """The environment of `--env-config` and `--set` overrides (defaults otherwise)."""
    cfg = (
        load_yaml(EnvConfig, args.env_config) if getattr(args, "env_config", None) else EnvConfig()
    )
    return PursuitEvasion(override(cfg, getattr(args, "set", None) or []))


def load_policy(spec: str, role: str, env: PursuitEvasion | None = None):
    """(policy, params) from a command-line name: `scripted:<name>[:omniscient]` or a run dir.

    A learned policy acts deterministically (its mean action). With `env`, its observation
    size must match the environment's.
    """
    if spec.startswith("scripted:"):
        policy = resolve(spec)
        if policy.role != role:
            raise ConfigError(f"{spec} is a scripted {policy.role}, but --{role} needs a {role}")
        return policy, None
    if Path(spec).is_dir():
        from agilepe.rl.run import load_learned

        policy, params, cfg = load_learned(spec, role, deterministic=True)
        if env is not None:
            trained = PursuitEvasion(cfg.env).obs_dim
            if trained != env.obs_dim:
                raise ConfigError(
                    f"{spec} was trained on {trained}-dim observations, this env gives "
                    f"{env.obs_dim}: use the run's env config (--env-config {spec}/config.yaml "
                    "does not apply; pass matching --set options)"
                )
        return policy, params
    raise ConfigError(
        f"--{role} {spec!r}: expected scripted:<name> (see `agilepe list-opponents`) or a run "
        "directory such as runs/NAME"
    )


def cmd_list_opponents(args: argparse.Namespace) -> int:
    """Print every scripted policy with its role and a one-line description."""
    rows = [(f"scripted:{k}", s.role, s.description) for k, s in REGISTRY.items()]
    if args.json:
        print(json.dumps([dict(zip(("name", "role", "description"), r)) for r in rows]))
        return 0
    width = max(len(r[0]) for r in rows)
    for name, role, desc in rows:
        print(f"{name:<{width}}  {role:<7}  {desc}")
    print("\nappend :omniscient to read the true opponent state instead of the own cone's view")
    return 0


def play_args(args: argparse.Namespace, env: PursuitEvasion, record: int = 0) -> dict:
    """The match the command line names: --pursuer vs --evader, --episodes, --seed, --randomize."""
    from agilepe.eval.match import play

    pursuer, p_params = load_policy(args.pursuer, "pursuer", env)
    evader, e_params = load_policy(args.evader, "evader", env)
    params = env.default_params().replace(randomization=np.float32(1.0 if args.randomize else 0.0))
    return play(
        env,
        pursuer,
        evader,
        jax.random.PRNGKey(args.seed),
        args.episodes,
        pursuer_params=p_params,
        evader_params=e_params,
        env_params=params,
        record=record,
    )


def cmd_eval(args: argparse.Namespace) -> int:
    """Play one pursuer against one evader, or (--table) every scripted pair."""
    from rich.console import Console
    from rich.progress import Progress

    from agilepe.eval.table import markdown, scripted_table, summarize

    if args.episodes < 1:
        raise ConfigError(f"--episodes = {args.episodes} must be ≥ 1")
    env = env_from_args(args)
    strength = np.float32(1.0 if args.randomize else 0.0)
    console = Console(stderr=True)
    if args.table:
        pairs = len(names("pursuer")) * len(names("evader"))
        with Progress(console=console, transient=True) as bar:
            task = bar.add_task("scripted league", total=pairs)

            def tick(label: str) -> None:
                bar.update(task, advance=1, description=label)

            rows = scripted_table(
                env, args.episodes, args.seed, progress=tick, randomization=strength
            )
        if args.json:
            print(json.dumps(rows))
        else:
            print(markdown(rows))
        return 0
    with console.status(f"{args.episodes} episodes: {args.pursuer} vs {args.evader}…"):
        r = play_args(args, env)
    row = {"pursuer": args.pursuer, "evader": args.evader, **summarize(r, env.cfg.sim.control_dt)}
    if args.json:
        print(json.dumps(row))
        return 0
    print(
        f"{args.pursuer} vs {args.evader}, {row['episodes']} episodes "
        f"({'randomized' if args.randomize else 'nominal'} dynamics):"
    )
    print(f"  in-FOV rate   {row['in_fov_rate']:.3f} ± {row['in_fov_ci95']:.3f} (95 % CI)")
    print(f"  capture       {100 * row['capture']:.1f} %")
    print(
        f"  out of bounds {100 * row['out_of_bounds']:.1f} % "
        f"(pursuer {100 * row['pursuer_oob']:.1f} %, evader {100 * row['evader_oob']:.1f} %)"
    )
    print(
        f"  mean distance {row['mean_distance']:.2f} m, smoothness {row['smoothness']:.4f}, "
        f"episode {row['mean_length_s']:.1f} s"
    )
    return 0


def write_replay(path: str | Path, env: PursuitEvasion, result: dict) -> Path:
    """PNG of the trajectories a `play(..., record=k)` result holds, one row per episode."""
    from agilepe.viz.replay import plot_replay

    r, titles = result, []
    for i in range(len(r["trajectory"]["lengths"])):
        end = "captured" if r["capture"][i] else "out of bounds" if r["out_of_bounds"][i] else ""
        secs = r["length"][i] * env.cfg.sim.control_dt
        titles.append(f"episode {i}: in-FOV {r['in_fov_rate'][i]:.2f}, {secs:.1f} s {end}".strip())
    t = result["trajectory"]
    return plot_replay(
        path,
        t["pos"],
        t["vel"],
        t["quat"],
        env.num_pursuers,
        arena=env.cfg.arena,
        obstacles=t["obstacles"],
        lengths=t["lengths"],
        fov_half_angle_deg=env.cfg.fov_half_angle,
        titles=titles,
    )


def cmd_replay(args: argparse.Namespace) -> int:
    """Play a few episodes and draw them (top and side views) into a PNG."""
    if not 1 <= args.episodes <= 16:
        raise ConfigError(f"--episodes = {args.episodes} must be in [1, 16] (one row each)")
    env = env_from_args(args)
    r = play_args(args, env, record=args.episodes)
    path = write_replay(args.out, env, r)
    print(f"{args.pursuer} (red) vs {args.evader} (blue): {args.episodes} episodes → {path}")
    return 0


def add_commands(sub) -> None:
    """Register `list-opponents` and `eval` on the `agilepe` sub-parser."""
    p = sub.add_parser("list-opponents", help="list the scripted pursuers and evaders")
    p.add_argument("--json", action="store_true", help="print as JSON")
    p.set_defaults(func=cmd_list_opponents)

    p = sub.add_parser("eval", help="evaluate a pursuer against an evader (or the scripted table)")
    p.add_argument(
        "--pursuer",
        default="scripted:pn",
        help="scripted:<name> or runs/NAME (default scripted:pn)",
    )
    p.add_argument(
        "--evader", default="scripted:flee", help="scripted:<name> or runs/NAME (default flee)"
    )
    p.add_argument("--episodes", type=int, default=512, help="episodes (one per arena)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the initial conditions")
    p.add_argument(
        "--randomize", action="store_true", help="domain randomization on (default nominal)"
    )
    p.add_argument(
        "--table", action="store_true", help="every scripted pursuer vs every scripted evader"
    )
    p.add_argument("--env-config", help="environment config YAML")
    p.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="override an env config field"
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("replay", help="draw a few episodes of a pursuer vs an evader into a PNG")
    p.add_argument("--pursuer", default="scripted:pn", help="scripted:<name> or runs/NAME")
    p.add_argument("--evader", default="scripted:flee", help="scripted:<name> or runs/NAME")
    p.add_argument("--episodes", type=int, default=3, help="episodes to draw (1 to 16)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the initial conditions")
    p.add_argument("--randomize", action="store_true", help="domain randomization on")
    p.add_argument("--out", default="replay.png", help="PNG path (default replay.png)")
    p.add_argument("--env-config", help="environment config YAML")
    p.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="override an env config field"
    )
    p.set_defaults(func=cmd_replay)
