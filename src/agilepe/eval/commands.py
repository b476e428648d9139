"""`agilepe list-opponents` and `agilepe eval`: the command-line side of evaluation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from agilepe.cli_support import check_out_file
from agilepe.cli_support import seed as seed_type
from agilepe.config import SECTIONS, ConfigError, load_yaml, override, require_full_paths
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.scripted import POPULATIONS, SCRIPTS, TRAINING, names, resolve


def env_from_args(args: argparse.Namespace) -> PursuitEvasion:
    """The environment of `--env-config` and `--set` overrides (defaults otherwise).

    The file may be an env config, a run's config.yaml or a league.yaml (their `env`
    section is used); `--set` takes full tree paths (`train.env.sim.actuator.thrust_delay`).
    """
    path = getattr(args, "env_config", None)
    cfg = load_yaml(EnvConfig, path, SECTIONS["env"]) if path else EnvConfig()
    sets = require_full_paths(getattr(args, "set", None) or [], SECTIONS["env"], EnvConfig)
    return PursuitEvasion(override(cfg, sets, SECTIONS["env"]))


def load_policy(spec: str, role: str, env: PursuitEvasion | None = None):
    """(policy, params) from a command-line name (`rl.run.SPEC_HELP`): a scripted policy, a
    train run or one of its checkpoints, a league member.

    A learned policy acts deterministically (its mean action). With `env`, its observation
    size must match the environment's.
    """
    from agilepe.rl.run import load_spec

    policy, params, cfg = load_spec(spec, role, deterministic=True, flag=f"--{role}")
    if env is not None and cfg is not None:
        trained = PursuitEvasion(cfg.env).obs_dim
        if trained != env.obs_dim:
            raise ConfigError(
                f"--{role} {spec} was trained on {trained}-dim observations, this env gives "
                f"{env.obs_dim}: pass the run's env config (--env-config {spec}/config.yaml) "
                "or matching --set options"
            )
    return policy, params


def cmd_list_opponents(args: argparse.Namespace) -> int:
    """Print every scripted policy with its role and a one-line description."""
    only = {k: " (training only)" for k in TRAINING}
    rows = [(f"scripted:{k}", s.role, s.description + only.get(k, "")) for k, s in SCRIPTS.items()]
    if args.json:
        print(json.dumps([dict(zip(("name", "role", "description"), r)) for r in rows]))
        return 0
    width = max(len(r[0]) for r in rows)
    for name, role, desc in rows:
        print(f"{name:<{width}}  {role:<7}  {desc}")
    for name, members in POPULATIONS.items():
        role = resolve(name).role
        print(f"{name:<{width}}  {role:<7}  one member per arena and episode: {members}")
    print("\nappend :omniscient to read the true opponent state instead of the own cone's view")
    return 0


def play_args(args: argparse.Namespace, env: PursuitEvasion, record: int = 0) -> dict:
    """The match the command line names: --pursuer vs --evader, --episodes, --seed, --randomize."""
    strength = 1.0 if args.randomize else 0.0
    return play_specs(env, args.pursuer, args.evader, args.episodes, args.seed, strength, record)


def play_specs(
    env: PursuitEvasion,
    pursuer_spec: str,
    evader_spec: str,
    episodes: int,
    seed: int,
    randomization: float = 0.0,
    record: int = 0,
) -> dict:
    """Per-episode results of two named policies (`rl.run.SPEC_HELP`), deterministic actions."""
    from agilepe.eval.match import play

    pursuer, p_params = load_policy(pursuer_spec, "pursuer", env)
    evader, e_params = load_policy(evader_spec, "evader", env)
    params = env.default_params().replace(randomization=np.float32(randomization))
    return play(
        env,
        pursuer,
        evader,
        jax.random.PRNGKey(seed),
        episodes,
        pursuer_params=p_params,
        evader_params=e_params,
        env_params=params,
        record=record,
    )


MAX_EPISODES = 65_536
"""Most episodes of one match (one arena each, all in memory at once)."""


def print_table(rows: list[dict]) -> None:
    """The scripted league table for the terminal: two lines per cell, no Markdown."""
    from rich.console import Console
    from rich.table import Table

    ps = list(dict.fromkeys(r["pursuer"] for r in rows))
    es = list(dict.fromkeys(r["evader"] for r in rows))
    get = {(r["pursuer"], r["evader"]): r for r in rows}
    short = lambda s: s.removeprefix("scripted:")
    table = Table(
        title="pursuer in-FOV rate (mean ± 95 % CI); capture % / out-of-bounds %",
        show_lines=True,
    )
    table.add_column("pursuer \\ evader")
    for e in es:
        table.add_column(short(e), justify="right")
    for p in ps:
        cells = [
            f"{r['in_fov_rate']:.3f} ± {r['in_fov_ci95']:.3f}\n"
            f"{100 * r['capture']:.0f} / {100 * r['out_of_bounds']:.0f}"
            for r in (get[(p, e)] for e in es)
        ]
        table.add_row(short(p), *cells)
    Console().print(table)


def cmd_eval(args: argparse.Namespace) -> int:
    """Play one pursuer against one evader, or (--table) every scripted pair."""
    from rich.console import Console
    from rich.progress import Progress

    from agilepe.eval.table import markdown, scripted_table, summarize

    if not 1 <= args.episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes = {args.episodes}: must be in [1, {MAX_EPISODES}]")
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
        elif args.markdown:
            print(markdown(rows))
        else:
            print_table(rows)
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


REPLAY_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".svg": "svg", ".pdf": "pdf"}
"""Image formats `replay --out` writes, by the file's suffix."""


def write_replay(path: str | Path, env: PursuitEvasion, result: dict) -> Path:
    """An image of the trajectories a `play(..., record=k)` result holds, one row per episode;
    its format follows the suffix of `path` (`REPLAY_FORMATS`)."""
    from agilepe.viz.replay import replay_figure

    r, titles = result, []
    for i in range(len(r["trajectory"]["lengths"])):
        end = "captured" if r["capture"][i] else "out of bounds" if r["out_of_bounds"][i] else ""
        secs = r["length"][i] * env.cfg.sim.control_dt
        titles.append(f"episode {i}: in-FOV {r['in_fov_rate'][i]:.2f}, {secs:.1f} s {end}".strip())
    t = result["trajectory"]
    fig = replay_figure(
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format=REPLAY_FORMATS.get(path.suffix.lower(), "png"), dpi=100)
    return path


HTML_SUFFIXES = (".html", ".htm")


def write_replay_html(path: str | Path, env: PursuitEvasion, result: dict, title: str) -> Path:
    """The interactive replay (`agilepe.viz.html`) of a `play(..., record=k)` result."""
    from agilepe.eval.behaviour import recorded_visibility
    from agilepe.viz.html import recorded_episodes
    from agilepe.viz.html import write_replay_html as write_html

    dt = env.cfg.sim.control_dt
    episodes = recorded_episodes(result, recorded_visibility(result, env), env.num_pursuers, dt)
    return write_html(path, episodes, dt, env.cfg.arena, env.cfg.fov_half_angle, title)


def cmd_replay(args: argparse.Namespace) -> int:
    """Play a few episodes and draw them into an image (top and side views), an interactive
    HTML page (--html), or both."""
    if not 1 <= args.episodes <= 16:
        raise ConfigError(f"--episodes = {args.episodes}: must be in [1, 16] (one row each)")
    png = args.out if args.out is not None else None if args.html else "replay.png"
    out = check_out_file(png, "--out", tuple(REPLAY_FORMATS), args.force) if png else None
    page = check_out_file(args.html, "--html", HTML_SUFFIXES, args.force) if args.html else None
    env = env_from_args(args)
    r = play_args(args, env, record=args.episodes)
    who = f"{args.pursuer} (red) vs {args.evader} (blue): {args.episodes} episodes"
    if out is not None:
        print(f"{who} → {write_replay(out, env, r)}")
    if page is not None:
        path = write_replay_html(page, env, r, f"{args.pursuer} vs {args.evader}")
        print(f"{who} → {path} (interactive; opens offline in a browser)")
    return 0


def add_commands(sub) -> None:
    """Register `list-opponents`, `eval`, `replay` and `behaviours` on the `agilepe`
    sub-parser."""
    from agilepe.eval.behaviour_commands import add_command as add_behaviours
    from agilepe.rl.run import SPEC_HELP

    p = sub.add_parser("list-opponents", help="list the scripted pursuers and evaders")
    p.add_argument("--json", action="store_true", help="print as JSON")
    p.set_defaults(func=cmd_list_opponents)

    def match_options(p, episodes: str) -> None:
        p.add_argument(
            "--pursuer", default="scripted:pn", help=f"{SPEC_HELP} (default scripted:pn)"
        )
        p.add_argument(
            "--evader", default="scripted:flee", help="as --pursuer (default scripted:flee)"
        )
        p.add_argument("--episodes", type=int, help=episodes)
        p.add_argument(
            "--seed",
            type=seed_type,
            default=0,
            help="PRNG seed of the initial conditions (default 0)",
        )
        p.add_argument(
            "--randomize", action="store_true", help="domain randomization on (default nominal)"
        )
        p.add_argument(
            "--env-config",
            help="environment config YAML (an env config, or a run's config.yaml / league.yaml)",
        )
        p.add_argument(
            "--set",
            action="append",
            metavar="FIELD=VALUE",
            help="override an env field by its full path, e.g. --set "
            "train.env.sim.actuator.thrust_delay=0.05 (`agilepe config env` lists them)",
        )

    p = sub.add_parser("eval", help="evaluate a pursuer against an evader (or the scripted table)")
    match_options(p, f"episodes, one per arena, in [1, {MAX_EPISODES}] (default 512)")
    p.add_argument(
        "--table", action="store_true", help="every scripted pursuer vs every scripted evader"
    )
    p.add_argument(
        "--markdown", action="store_true", help="with --table: print it as Markdown (README)"
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_eval, episodes=512)

    p = sub.add_parser("replay", help="draw a few episodes of a pursuer vs an evader into an image")
    match_options(p, "episodes to draw, one row each, in [1, 16] (default 3)")
    p.add_argument(
        "--out",
        help=f"image file, {', '.join(REPLAY_FORMATS)} (default replay.png, or none when "
        "--html is given); never replaced without --force",
    )
    p.add_argument(
        "--html",
        metavar="PATH",
        help="also (or, without --out, only) write an interactive 3-D replay: one "
        "self-contained .html file, every episode selectable (default: none)",
    )
    p.add_argument("--force", action="store_true", help="replace existing --out / --html files")
    p.set_defaults(func=cmd_replay, episodes=3)

    add_behaviours(sub)
