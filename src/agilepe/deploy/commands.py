"""The deployment subcommands of `agilepe`: export, deploy, vehicle, deploy-demo, flightlog."""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from collections.abc import Callable

from agilepe.cli_support import check_out_file, integer, number, seed
from agilepe.config import ConfigError


class DeployError(RuntimeError):
    """A deployment command cannot do what was asked; its message says why."""


def _clean_errors(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Expected failures print one line and exit 2, never a traceback."""

    @functools.wraps(fn)
    def run(args: argparse.Namespace) -> int:
        from agilepe.deploy.export import ExportError
        from agilepe.rl.checkpoint import CheckpointError

        try:
            return fn(args)
        except (DeployError, ExportError, ConfigError, CheckpointError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return run


@_clean_errors
def cmd_export(args: argparse.Namespace) -> int:
    """Export a run's policy to ONNX and print what was written."""
    from agilepe.deploy.export import export_run
    from agilepe.deploy.policy import OnnxPolicy

    check_out_file(args.out, "--out", (".onnx",), args.force)  # before loading anything
    path = export_run(args.run, args.role, args.out, force=args.force)
    info = OnnxPolicy(path).info
    summary = {
        "path": str(path),
        "role": info.role,
        "obs_dim": info.obs_dim,
        "control_dt": info.control_dt,
        "source_run": info.source_run,
        "checkpoint": info.checkpoint,
        "config_hash": info.config_hash,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"wrote {path}: {info.role} policy from {info.source_run} ({info.checkpoint}), "
            f"{info.obs_dim}-dim observation, control period {info.control_dt * 1e3:g} ms, "
            f"config {info.config_hash[:12]}"
        )
    return 0


def _address(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise DeployError(f"{what} {text!r} must be HOST:PORT, e.g. 127.0.0.1:14540")
    return host, int(port)


@_clean_errors
def cmd_vehicle(args: argparse.Namespace) -> int:
    """Fly a simulated PX4 vehicle on MAVLink until stopped (or --duration)."""
    import signal

    from agilepe.deploy.vehicle import SimVehicle, VehicleConfig

    host, port = _address(args.udp, "--udp")
    mocap = [_address(m, "--mocap") for m in args.mocap or []]
    cfg = VehicleConfig(
        system_id=args.system_id,
        start=(args.start[0], args.start[1], 0.0),
        start_yaw=args.yaw,
        hover_thrust=args.hover_thrust,
        refuse_arming=args.refuse_arming,
    )
    vehicle = SimVehicle(cfg, f"udpout:{host}:{port}", mocap, actuator=not args.no_actuator)
    if args.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
        except (PermissionError, OSError) as e:
            print(f"warning: --priority not applied ({e})", file=sys.stderr)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    print(
        f"simulated PX4 vehicle {cfg.system_id}: MAVLink to {host}:{port}, mocap to "
        f"{', '.join(f'{h}:{p}' for h, p in mocap) or 'nowhere'}; Ctrl-C stops it",
        flush=True,
    )
    try:
        vehicle.run(args.duration, stop=lambda: stop["now"])
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()
    for t, what in vehicle.events:
        print(f"{t:8.2f} s  {what}")
    return 0


def _mocap_source(cfg, clock=None):
    from agilepe.deploy.mocap import MotionCaptureSource, UdpMocap

    m = cfg.mocap
    if m.source == "udp":
        return UdpMocap(m.host, m.port, clock=clock)
    if len(m.names) != len(m.bodies):
        raise DeployError("mocap.names must name the rigid body of every agent (mocap.bodies)")
    try:
        return MotionCaptureSource(m.system, m.host, dict(zip(m.names, m.bodies)), clock=clock)
    except RuntimeError as e:
        raise DeployError(str(e)) from None


@_clean_errors
def cmd_deploy(args: argparse.Namespace) -> int:
    """Fly an exported policy on a PX4 vehicle: the onboard runtime."""
    from agilepe.config import load_yaml, override
    from agilepe.deploy.flightlog import FlightLog, read_log, summarize
    from agilepe.deploy.mavlink import Px4Link
    from agilepe.deploy.runtime import FlightConfig, Runtime
    from agilepe.deploy.scripted import load_policy
    from agilepe.env import EnvConfig

    cfg = load_yaml(FlightConfig, args.config) if args.config else FlightConfig()
    cfg = override(cfg, args.set or [])
    env_cfg = load_yaml(EnvConfig, args.env_config) if args.env_config else None
    policy = load_policy(args.policy, env_cfg)
    mocap = _mocap_source(cfg)
    link = Px4Link(cfg.mavlink, target_system=cfg.target_system)
    info = policy.info
    meta = {"role": info.role, "source_run": info.source_run, "config_hash": info.config_hash,
            "control_dt": info.control_dt, "policy": args.policy}  # fmt: skip
    log = FlightLog(cfg.log, meta) if cfg.log else None
    runtime = Runtime(policy, cfg, mocap, link, log=log)
    print(
        f"{info.role} policy {args.policy} at {1 / info.control_dt:.1f} Hz; PX4 on {cfg.mavlink}; "
        "Ctrl-C lands, a second Ctrl-C disarms"
        + ("; keys h/l/k + Enter" if sys.stdin.isatty() else ""),
        flush=True,
    )
    try:
        runtime.run(max_seconds=args.max_seconds)
    finally:
        if log is not None:
            log.close()
        link.close()
        mocap.close()
    for e in runtime.safety.events:
        print(f"  {e.fault}: {e.response.name} ({e.detail})")
    print(f"flight ended in phase {runtime.phase}, response {runtime.safety.response.name}")
    if log is not None:
        summary = summarize(*read_log(cfg.log)[:2])
        print(json.dumps(summary) if args.json else f"log: {cfg.log} ({summary['ticks']} ticks)")
    return 0


@_clean_errors
def cmd_flightlog(args: argparse.Namespace) -> int:
    """Summarize and plot a flight log."""
    from pathlib import Path

    from agilepe.deploy.flightlog import plot_log, read_log, summarize

    if not Path(args.log).is_file():
        raise DeployError(f"{args.log}: no such flight log")
    try:
        ticks, events, meta = read_log(args.log)
    except Exception as e:
        raise DeployError(f"{args.log}: not a readable MCAP flight log ({e})") from None
    summary = {**summarize(ticks, events), "policy": meta}
    if ticks:
        out = args.out or str(Path(args.log).with_suffix(".png"))
        summary["plot"] = str(plot_log(ticks, events, out))
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:22s} {v}")
    return 0


@_clean_errors
def cmd_deploy_demo(args: argparse.Namespace) -> int:
    """Two simulated vehicles and two runtimes fly a match; compared with the pure simulator."""
    from agilepe.deploy.demo import demo

    result = demo(
        args.pursuer,
        args.evader,
        args.duration,
        args.out,
        lockstep=args.lockstep,
        seed=args.seed,
        priority=args.priority,
    )
    print(json.dumps(result) if args.json else _demo_text(result))
    return 0


def _demo_text(r: dict) -> str:
    lines = [
        f"policies: {r['policies']}",
        f"deployed ({r['mode']}): in-FOV rate {r['deployed_in_fov']:.3f} over {r['deployed_ticks']} "
        f"policy ticks; events {r['events'] or 'none'}",
        f"pure simulation:      in-FOV rate {r['sim_in_fov']:.3f} over {r['sim_ticks']} steps",
        f"compared over the first {r['compared_ticks']} ticks both flew",
        f"difference {r['difference']:.3f} (tolerance {r['tolerance']:.2f}): "
        + ("within" if r["within_tolerance"] else "OUTSIDE"),
        f"logs: {', '.join(r['logs'])} (agilepe flightlog LOG plots one)",
    ]
    return "\n".join(lines)


def add_commands(sub) -> None:
    """Register the deployment subcommands on the `agilepe` sub-parser."""
    p = sub.add_parser("export", help="export a trained policy to ONNX for the onboard runtime")
    p.add_argument("run", help="run directory (its latest checkpoint) or a .ckpt file")
    p.add_argument(
        "--role",
        default="pursuer",
        choices=["pursuer", "evader"],
        help="which policy (default pursuer)",
    )
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("deploy", help="fly an exported policy on a PX4 vehicle (onboard runtime)")
    p.add_argument(
        "--policy",
        required=True,
        help="ONNX file from `agilepe export`, scripted:<name>, or calibration[:KEY=VALUE,...] "
        "(the calibration manoeuvre for `agilepe calibrate`)",
    )
    p.add_argument("--env-config", help="env YAML a scripted policy observes (default env)")
    p.add_argument("--config", help="flight YAML (FlightConfig; fields not given keep defaults)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a field")
    p.add_argument(
        "--max-seconds",
        type=number(0.0, 1e9, " s"),
        default=None,
        help="stop the loop after this many seconds (default: when the flight ends)",
    )
    p.add_argument("--json", action="store_true", help="print the log summary as JSON")
    p.set_defaults(func=cmd_deploy)

    p = sub.add_parser(
        "vehicle", help="a simulated PX4 vehicle on MAVLink (the project's simulator)"
    )
    p.add_argument(
        "--udp",
        default="127.0.0.1:14540",
        help="where to send MAVLink (HOST:PORT; default 127.0.0.1:14540)",
    )
    p.add_argument("--mocap", action="append", metavar="HOST:PORT", help="send mocap poses there")
    p.add_argument(
        "--system-id",
        type=integer(1, 255),
        default=1,
        help="MAVLink system id = mocap body id (default 1)",
    )
    p.add_argument(
        "--start",
        type=number(-100.0, 100.0, " m"),
        nargs=2,
        default=(0.0, -1.5),
        metavar=("X", "Y"),
        help="power-up position on the floor (m, ENU; default 0 -1.5)",
    )
    p.add_argument(
        "--yaw",
        type=number(-10.0, 10.0, " rad"),
        default=1.5707963,
        help="heading at power-up (rad, ENU; default π/2)",
    )
    p.add_argument(
        "--hover-thrust",
        type=number(0.05, 0.95),
        default=0.45,
        help="true hover thrust (0..1; default 0.45)",
    )
    p.add_argument("--refuse-arming", action="store_true", help="fail the arming checks")
    p.add_argument("--no-actuator", action="store_true", help="actuator delays and lag off")
    p.add_argument(
        "--duration",
        type=number(0.01, 1e9, " s"),
        default=1e9,
        help="seconds to run (default: until stopped)",
    )
    p.add_argument(
        "--priority", type=integer(0, 99), default=0, help="SCHED_FIFO priority (0: normal)"
    )
    p.set_defaults(func=cmd_vehicle)

    p = sub.add_parser("deploy-demo", help="two vehicles, two runtimes, a match; vs pure sim")
    p.add_argument("--pursuer", help="pursuer ONNX or run dir (default: a fresh random policy)")
    p.add_argument(
        "--evader", help="evader ONNX, run dir or scripted:<name> (default: a fresh random policy)"
    )
    p.add_argument(
        "--duration",
        type=number(0.5, 3600.0, " s"),
        default=20.0,
        help="seconds of policy flight (default 20)",
    )
    p.add_argument(
        "--out",
        default="runs/deploy-demo",
        help="folder for policies and logs (default runs/deploy-demo)",
    )
    p.add_argument("--lockstep", action="store_true", help="one process on a simulated clock")
    p.add_argument("--seed", type=seed, default=0, help="seed of the fresh random policies")
    p.add_argument(
        "--priority",
        type=integer(0, 99),
        default=0,
        help="SCHED_FIFO priority of the four loops (real time)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_deploy_demo)

    p = sub.add_parser("flightlog", help="summarize and plot an MCAP flight log")
    p.add_argument("log", help="the .mcap file the runtime wrote")
    p.add_argument("--out", help="PNG path (default: beside the log)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_flightlog)
