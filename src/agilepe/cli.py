"""The `agilepe` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import threading

import yaml

from agilepe import __version__, cli_support
from agilepe.cli_support import seed as seed_type
from agilepe.config import (
    SECTIONS,
    ConfigError,
    field_docs,
    from_dict,
    load_yaml,
    override,
    range_text,
    read_yaml,
    require_full_paths,
    to_dict,
)

FLY_DURATION = (0.1, 60.0)
"""Allowed `fly --duration` in seconds (the maneuvers need a few control steps; one Python
step per 16 ms)."""


def _sim_config(args: argparse.Namespace):
    from agilepe.sim.config import SimConfig

    cfg = load_yaml(SimConfig, args.config, SECTIONS["sim"]) if args.config else SimConfig()
    sets = require_full_paths(args.set or [], SECTIONS["sim"], SimConfig)
    return override(cfg, sets, SECTIONS["sim"])


def cmd_fly(args: argparse.Namespace) -> int:
    """Fly the scripted CTBR maneuvers and print what was measured."""
    from rich.console import Console
    from rich.table import Table

    from agilepe.sim import maneuvers

    lo, hi = FLY_DURATION
    if not (math.isfinite(args.duration) and lo <= args.duration <= hi):
        raise ConfigError(f"--duration = {args.duration:g}: must be in [{lo:g}, {hi:g}] seconds")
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
    lams = "/".join(f"{x * 1e3:.1f}" for x in a.smoothing_per_channel)
    smoothing = f"{a.smoothing * 1e3:.1f} ms" if not a.channel_smoothing else f"{lams} ms (T/x/y/z)"
    console.print(
        f"configured delays: thrust {a.thrust_delay * 1e3:.1f} ms, rates {a.rate_delay * 1e3:.1f} ms "
        f"(resolved to whole {cfg.sub_dt * 1e3:.1f} ms sub-steps), smoothing λ = {smoothing}"
    )
    if any(a.rate_accel_limit):
        limits = "/".join(f"{x:g}" if x else "none" for x in a.rate_accel_limit)
        console.print(f"body-rate acceleration limit (x/y/z): {limits} rad/s²")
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


def _tree_classes() -> dict[str, type]:
    """The config class of each section of the one tree (`config.SECTIONS`)."""
    from agilepe.env.config import EnvConfig
    from agilepe.league.config import SelfPlayConfig
    from agilepe.rl.config_train import TrainConfig
    from agilepe.sim.config import SimConfig

    return {"league": SelfPlayConfig, "train": TrainConfig, "env": EnvConfig, "sim": SimConfig}


SECTION_USERS = {
    "league": "agilepe league, agilepe demo",
    "train": "agilepe train; a run's config.yaml",
    "env": "agilepe eval, agilepe replay",
    "sim": "agilepe fly",
}


def _print_config(cfg, prefix: str) -> None:
    """Every field of `cfg` as `full.path: value  # doc  range`, one per line."""
    docs = field_docs(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            print(f"# {path}: {docs.get(f.name, '')}")
            _print_config(value, path + ".")
            continue
        rng = f.metadata.get("range")
        limits = f"  {range_text(*rng)}" if rng else ""
        if "choices" in f.metadata:
            limits = "  one of " + ", ".join(f.metadata["choices"])
        shown = json.dumps(to_dict(value) if isinstance(value, tuple) else value)
        print(f"{path}: {shown}  # {docs.get(f.name, '')}{limits}")


def _detect(data: dict) -> str:
    """The smallest section of the tree whose config holds every top-level key of `data`."""
    classes = _tree_classes()
    for name in ("sim", "env", "train", "league"):
        if set(data) <= {f.name for f in dataclasses.fields(classes[name])}:
            return name
    from_dict(classes["league"], data)  # raises the unknown-field error of the whole tree
    return "league"


def _section_config(name: str, preset: str | None, sets: list[str]):
    """The values a command of section `name` starts from (its preset, else the defaults),
    with `sets` applied as that command applies them."""
    sets = require_full_paths(sets, SECTIONS[name], _tree_classes()[name])
    if name == "train":
        from agilepe.rl.config_train import load_config

        return load_config(preset or "quick", None, sets)
    if name == "league":
        from agilepe.league.commands import load_league_config

        return load_league_config(preset or "quick", None, sets)
    if preset:
        raise ConfigError(f"--preset applies to train and league configs, not to {name}")
    return override(_tree_classes()[name](), sets, SECTIONS[name])


def cmd_config(args: argparse.Namespace) -> int:
    """Show any config of the tree (with --set applied), or validate a YAML file."""
    what = args.what
    classes = _tree_classes()
    if what is None or what in classes:
        if what is None and (args.set or args.preset):
            raise ConfigError("--set and --preset need a section: agilepe config train --set …")
        names = [what] if what else ["league"]
        for name in names:
            section = SECTIONS[name]
            if what is None:  # the whole tree: the dataclass defaults, no preset
                cfg = _tree_classes()["league"]()
            else:
                cfg = _section_config(name, args.preset, args.set or [])
            if args.yaml:
                print(yaml.safe_dump(to_dict(cfg), sort_keys=False), end="")
                continue
            print(f"# {name} config, used by {SECTION_USERS[name]}; every line is a --set path")
            if what is None:
                print(
                    "# the whole tree with its defaults; `agilepe config train` (or league, env, "
                    "sim) shows what that command starts from, its preset included"
                )
            prefix = ".".join(section) + "." if section else ""
            _print_config(cfg, prefix)
        return 0
    data = read_yaml(what)
    name = _detect(data)
    section = SECTIONS[name]
    try:
        cfg = from_dict(classes[name], data)
    except ConfigError as e:
        raise ConfigError(f"{what}: {e}") from None
    cfg = override(cfg, require_full_paths(args.set or [], section, classes[name]), section)
    print(f"{what}: valid {name} config ({SECTION_USERS[name]})")
    print(json.dumps(to_dict(cfg), indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `agilepe` command."""
    parser = argparse.ArgumentParser(
        prog="agilepe",
        description="AgilePE: agile quadrotor pursuit-evasion by self-play RL, in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"agilepe {__version__}")
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not use the persistent compilation cache (also: AGILEPE_COMPILE_CACHE=0; "
        "AGILEPE_COMPILE_CACHE=DIR moves it from ~/.cache/agilepe/jax)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def sim_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--config",
            help="simulator config YAML (fields not given keep defaults); a run's config.yaml "
            "or a league.yaml gives its simulator section",
        )
        p.add_argument(
            "--set",
            action="append",
            metavar="FIELD=VALUE",
            help="override one field by its full path, e.g. --set "
            "train.env.sim.actuator.thrust_delay=0.05 (repeatable; `agilepe config sim`)",
        )

    p = sub.add_parser("fly", help="fly scripted CTBR maneuvers and print the measured response")
    sim_options(p)
    lo, hi = FLY_DURATION
    p.add_argument(
        "--duration",
        type=float,
        default=3.0,
        help=f"flight time in seconds, in [{lo:g}, {hi:g}] (default 3)",
    )
    p.add_argument("--seed", type=seed_type, default=0, help="PRNG seed (default 0)")
    p.add_argument("--randomize", action="store_true", help="domain randomization on")
    p.add_argument("--json", action="store_true", help="print the measurements as JSON")
    p.set_defaults(func=cmd_fly)

    p = sub.add_parser(
        "config",
        help="show any config (league, train, env, sim) with its --set paths, or validate a file",
        description="Every field of the one config tree, one line each: its full path (what "
        "--set takes, for every command), value, documentation and allowed range. "
        "`agilepe config train` shows what `agilepe train` starts from (the quick preset); "
        "`agilepe config FILE` validates a file of any section (a run's config.yaml, a "
        "league.yaml, a preset, an env or simulator config).",
    )
    p.add_argument(
        "what",
        nargs="?",
        metavar="SECTION|FILE",
        help="league, train, env or sim; or a YAML file to validate (default: the whole tree)",
    )
    p.add_argument(
        "--preset", help="with train or league: the preset to start from (default quick)"
    )
    p.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="override a field, then show it"
    )
    p.add_argument("--yaml", action="store_true", help="print the values as a YAML file")
    p.set_defaults(func=cmd_config)

    from agilepe.demo import add_command as add_demo
    from agilepe.eval.commands import add_commands
    from agilepe.rl.commands import add_commands as add_train_commands

    add_demo(sub)
    from agilepe.league.commands import add_commands as add_league_commands

    add_commands(sub)
    add_train_commands(sub)
    add_league_commands(sub)
    from agilepe.league.exploit import add_command as add_exploit

    add_exploit(sub)
    from agilepe.deploy.commands import add_commands as add_deploy_commands

    add_deploy_commands(sub)
    from agilepe.calibrate.commands import add_command as add_calibrate

    add_calibrate(sub)
    return parser


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left of stdout nowhere, so exit stays silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a training loop: stop like Ctrl-C (a message, exit 143)."""


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_raised: list[int] = []
"""Stop signals raised as exceptions wherever the program was (a half-done import may then fail
in odd ways: whatever follows one is reported as the interruption it is)."""


def _on_signal(signum, frame) -> None:
    _raised.append(signum)
    cli_support.RECEIVED.append(signum)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


def _parser_without_signals() -> argparse.ArgumentParser:
    """Build the parser (it imports JAX and the commands) with Ctrl-C and SIGTERM held back,
    so that a signal lands after the imports, never inside one."""
    mask = getattr(signal, "pthread_sigmask", None)
    if mask is None or threading.current_thread() is not threading.main_thread():
        return build_parser()
    mask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        return build_parser()
    finally:
        mask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # a held-back signal is delivered here


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `agilepe` console command: every expected failure is a message."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, _on_signal) for s in _STOP_SIGNALS}
    _raised.clear()
    cli_support.RECEIVED.clear()
    try:
        code = _main(argv)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if argv is None and cli_support.RECEIVED and code in (130, 143):
        # A signal that cut JAX's start-up short can leave its C++ state half-built, and the
        # interpreter's teardown then crashes (seen: SIGSEGV after the message). A command-line
        # run (argv from sys.argv) has said all it has to say: leave without the teardown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv: list[str] | None) -> int:
    try:
        args = _parser_without_signals().parse_args(argv)
        if not args.no_compile_cache:
            from agilepe.cli_support import enable_compilation_cache

            enable_compilation_cache()
        from agilepe.rl.devices import initialize_from_env

        initialize_from_env()  # several hosts: before the first JAX computation
        code = args.func(args)
        sys.stdout.flush()
        return code
    except BrokenPipeError:  # output piped into `head` and the like
        _quiet_stdout()
        return 0
    except KeyboardInterrupt as e:
        term = isinstance(e, Terminated)
        print(f"\ninterrupted{' (SIGTERM)' if term else ''}", file=sys.stderr)
        return 143 if term else 130
    except Exception as e:
        if _raised:  # a signal cut an import or a computation short; it caused this
            term = _raised[0] == signal.SIGTERM
            print(f"\ninterrupted{' (SIGTERM)' if term else ''}", file=sys.stderr)
            return 143 if term else 130
        from agilepe.rl.checkpoint import CheckpointError

        if isinstance(e, ConfigError | CheckpointError):
            print(f"error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, FloatingPointError):
            print(f"error: {e}", file=sys.stderr)
            return 1
        if isinstance(e, OSError):  # a disk or permission problem while writing results
            where = f": {e.filename}" if e.filename else ""
            print(f"error: {e.strerror or e}{where}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
