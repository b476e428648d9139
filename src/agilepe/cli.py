"""The `agilepe` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from agilepe import __version__
from agilepe.config import ConfigError, field_docs, load_yaml, override, to_dict


def _sim_config(args: argparse.Namespace):
    from agilepe.sim.config import SimConfig

    cfg = load_yaml(SimConfig, args.config) if args.config else SimConfig()
    return override(cfg, args.set or [])


def cmd_fly(args: argparse.Namespace) -> int:
    """Fly the scripted CTBR maneuvers and print what was measured."""
    from rich.console import Console
    from rich.table import Table

    from agilepe.sim import maneuvers

    cfg = _sim_config(args)
    console = Console()
    strength = 1.0 if args.randomize else 0.0
    with console.status("compiling and flying the scripted maneuvers…"):
        log = maneuvers.fly(cfg, duration=args.duration, seed=args.seed, strength=strength)
    rows = maneuvers.summary(log, cfg)
    if args.json:
        print(json.dumps({"rows": rows, "params": {k: v.tolist() for k, v in log.params.items()}}))
        return 0
    title = (
        f"AgilePE flight demo — {len(rows)} drones, {args.duration:g} s, "
        f"RK4 {cfg.substeps}×{cfg.sub_dt * 1e3:.1f} ms per {cfg.control_dt * 1e3:.0f} ms step, "
        f"{'randomized' if args.randomize else 'nominal'} dynamics"
    )
    table = Table(title=title)
    for col in ("maneuver", "max displacement", "final tilt", "yaw turned", "delay", "smoothing λ"):
        table.add_column(col, justify="right")
    for r in rows:
        fmt = lambda k, unit, scale=1.0, r=r: f"{r[k] * scale:.1f} {unit}" if k in r else "—"
        table.add_row(
            r["maneuver"],
            f"{r['max_displacement_m']:.2e} m",
            f"{r['final_tilt_deg']:.1f}°",
            f"{r['yaw_turned_deg']:.1f}°",
            fmt("measured_delay_s", "ms", 1e3),
            fmt("measured_smoothing_s", "ms", 1e3),
        )
    console.print(table)
    a = cfg.actuator
    hover = rows[0]
    console.print(
        f"configured delays: thrust {a.thrust_delay * 1e3:.1f} ms, rates {a.rate_delay * 1e3:.1f} ms "
        f"(resolved to whole {cfg.sub_dt * 1e3:.1f} ms sub-steps), smoothing λ = "
        f"{a.smoothing * 1e3:.1f} ms"
    )
    console.print(f"hover drift over {args.duration:g} s: {hover['max_displacement_m']:.2e} m")
    if args.randomize:
        p = log.params
        console.print(
            "sampled parameters: thrust delay "
            + ", ".join(f"{x * 1e3:.1f}" for x in p["thrust_delay_s"])
            + " ms; thrust gain "
            + ", ".join(f"{x:.3f}" for x in p["thrust_gain"])
        )
    return 0


def _print_config(cls, prefix: str = "") -> None:
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            print(f"{prefix}{f.name}:  # {docs.get(f.name, '')}")
            _print_config(type(default), prefix + "  ")
        else:
            rng = f.metadata.get("range")
            limits = f"  [{rng[0]}, {rng[1]}]" if rng else ""
            value = json.dumps(to_dict(default) if isinstance(default, tuple) else default)
            print(f"{prefix}{f.name}: {value}  # {docs.get(f.name, '')}{limits}")


def cmd_config(args: argparse.Namespace) -> int:
    """Show the configuration with documentation, or validate a YAML file."""
    from agilepe.sim.config import SimConfig

    if args.file:
        cfg = load_yaml(SimConfig, args.file)
        print(f"{args.file}: valid")
        print(json.dumps(to_dict(cfg), indent=2))
    else:
        _print_config(SimConfig)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `agilepe` command."""
    parser = argparse.ArgumentParser(
        prog="agilepe",
        description="AgilePE: agile quadrotor pursuit-evasion by self-play RL, in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"agilepe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def sim_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", help="simulator config YAML (fields not given keep defaults)")
        p.add_argument(
            "--set",
            action="append",
            metavar="FIELD=VALUE",
            help="override one config field, e.g. --set actuator.thrust_delay=0.05 (repeatable)",
        )

    p = sub.add_parser("fly", help="fly scripted CTBR maneuvers and print the measured response")
    sim_options(p)
    p.add_argument("--duration", type=float, default=3.0, help="flight time in seconds")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    p.add_argument("--randomize", action="store_true", help="domain randomization on")
    p.add_argument("--json", action="store_true", help="print the measurements as JSON")
    p.set_defaults(func=cmd_fly)

    p = sub.add_parser("config", help="show the documented defaults, or validate a YAML file")
    p.add_argument("file", nargs="?", help="YAML file to validate")
    p.set_defaults(func=cmd_config)

    from agilepe.demo import add_command as add_demo
    from agilepe.eval.commands import add_commands
    from agilepe.rl.commands import add_commands as add_train_commands

    add_demo(sub)
    from agilepe.league.commands import add_commands as add_league_commands

    add_commands(sub)
    add_train_commands(sub)
    add_league_commands(sub)
    from agilepe.deploy.commands import add_commands as add_deploy_commands

    add_deploy_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `agilepe` console command."""
    args = build_parser().parse_args(argv)
    if getattr(args, "duration", 1.0) <= 0:
        print("error: --duration must be > 0 seconds", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        from agilepe.rl.checkpoint import CheckpointError

        if isinstance(e, CheckpointError | FloatingPointError):
            print(f"error: {e}", file=sys.stderr)
            return 2 if isinstance(e, CheckpointError) else 1
        raise
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
