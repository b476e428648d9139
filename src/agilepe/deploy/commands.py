"""The deployment subcommands of `agilepe`: export (more are registered as they land)."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable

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


def add_commands(sub) -> None:
    """Register the deployment subcommands on the `agilepe` sub-parser."""
    p = sub.add_parser("export", help="export a trained policy to ONNX for the onboard runtime")
    p.add_argument("run", help="run directory (its latest checkpoint) or a .ckpt file")
    p.add_argument("--role", default="pursuer", choices=["pursuer", "evader"], help="which policy")
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_export)
