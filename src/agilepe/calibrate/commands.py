"""The `agilepe calibrate` subcommand: a flight log in, a calibrated simulator config out."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from agilepe.calibrate.fit import FitOptions
from agilepe.calibrate.series import CalibrationError, Recording
from agilepe.cli_support import checked
from agilepe.config import SECTIONS, ConfigError, load_yaml
from agilepe.sim.config import SimConfig

DEFAULTS = FitOptions()


def read_recording(
    path: str | Path,
    hover_thrust: float | None = None,
    gravity: float = 9.81,
    start: float | None = None,
    end: float | None = None,
    thrust_stride: int | None = None,
) -> Recording:
    """A PX4 ULog (.ulg) or an `agilepe deploy` MCAP log, told apart by their first bytes;
    `thrust_stride` as `mcap.read_mcap`'s `stride` (an MCAP log's thrust stencil)."""
    from agilepe.calibrate import mcap, ulog

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such log file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head.startswith(ulog.MAGIC):
        return ulog.read_ulog(path, hover_thrust, gravity, start, end)
    if head.startswith(mcap.MAGIC):
        return mcap.read_mcap(path, gravity, start, end, thrust_stride)
    raise CalibrationError(
        f"{path}: neither a PX4 ULog (.ulg) nor an MCAP flight log (its first bytes are {head!r})"
    )


_positive = checked(float, lambda v: math.isfinite(v) and v > 0, "must be a positive number")
_share = checked(float, lambda v: 0.0 <= v <= 1.0, "must be in [0, 1]")
_time = checked(float, math.isfinite, "must be a finite number of seconds")
_count = checked(int, lambda v: 0 <= v <= 10_000, "must be in [0, 10000]")
_stride = checked(int, lambda v: 1 <= v <= 64, "must be in [1, 64]")


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Fit the actuator model to a flight log and write the simulator config."""
    from agilepe.calibrate.calibration import calibrate, plot, report, write_config
    from agilepe.cli_support import check_out_file

    out = check_out_file(args.out, "--out", (".yaml", ".yml"), args.force)
    fig = (
        check_out_file(args.plot, "--plot", (".png", ".pdf", ".svg"), args.force)
        if args.plot
        else None
    )
    if fig is not None and fig.resolve() == out.resolve():
        raise ConfigError("--plot and --out name the same file")
    if args.hover_thrust is not None and not 0.0 < args.hover_thrust < 1.0:
        raise ConfigError(f"--hover-thrust {args.hover_thrust:g}: must lie in (0, 1)")
    base = load_yaml(SimConfig, args.config, SECTIONS["sim"]) if args.config else SimConfig()
    opts = FitOptions(
        max_delay=args.max_delay,
        max_time_constant=args.max_time_constant,
        bootstrap=args.bootstrap,
        seed=args.seed,
        min_r2=args.min_r2,
        rate_limit=not args.no_rate_limit,
    )
    try:
        rec = read_recording(
            args.log, args.hover_thrust, base.gravity, args.start, args.end, args.thrust_stride
        )
        cal = calibrate(rec, base.sub_dt, opts)
        write_config(cal, out, base)
        if fig is not None:
            plot(cal, rec, opts, fig)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({**cal.as_dict(), "out": str(out), "plot": str(fig) if fig else None}))
    else:
        print("\n".join(report(cal)))
        print(
            f"\nwrote {out}"
            + (f" and {fig}" if fig else "")
            + f"; train with: agilepe train --config {out} …"
        )
    return 0


def add_command(sub) -> None:
    """Register `agilepe calibrate` on the `agilepe` sub-parser."""
    d = DEFAULTS
    p = sub.add_parser(
        "calibrate",
        help="fit the simulator's actuator model (delay, λ, gain, hover thrust) to a flight log",
        description="Fit the actuator model's per-channel delay, first-order time constant λ "
        "and gain (and the hover thrust, and a body rate's torque limit where the log shows "
        "one) by least squares to a logged command → response: a "
        "PX4 ULog (rate and thrust setpoints against gyro and accelerometer) or an `agilepe "
        "deploy` MCAP log (commands against mocap poses). Writes the simulator config that "
        "`agilepe train --config`, `fly --config` and `eval --env-config` take. README: "
        "Calibrating the actuator model.",
    )
    p.add_argument("log", metavar="LOG", help="a PX4 ULog (.ulg) or an agilepe MCAP flight log")
    p.add_argument("--out", required=True, help="simulator config to write (.yaml)")
    p.add_argument("--plot", help="figure of measured vs modelled response (.png, .pdf, .svg)")
    p.add_argument("--force", action="store_true", help="overwrite --out / --plot if they exist")
    p.add_argument(
        "--hover-thrust",
        type=float,
        default=None,
        help="hover thrust (PX4 normalized) to convert a ULog's thrust commands with (default: "
        "the log's MPC_THR_HOVER, else its hover_thrust_estimate, else fitted)",
    )
    p.add_argument("--start", type=_time, help="ignore the log before this time (s, log clock)")
    p.add_argument("--end", type=_time, help="ignore the log after this time (s, log clock)")
    p.add_argument(
        "--max-delay",
        type=_positive,
        default=d.max_delay,
        help=f"largest delay searched, s (default {d.max_delay:g})",
    )
    p.add_argument(
        "--max-time-constant",
        type=_positive,
        default=d.max_time_constant,
        help=f"largest λ searched, s (default {d.max_time_constant:g})",
    )
    p.add_argument(
        "--bootstrap",
        type=_count,
        default=d.bootstrap,
        help=f"bootstrap refits for the uncertainties (default {d.bootstrap})",
    )
    p.add_argument(
        "--thrust-stride",
        type=_stride,
        help="MCAP log: poses between the three of each thrust sample (default: the narrowest "
        "the pose noise allows)",
    )
    p.add_argument(
        "--min-r2",
        type=_share,
        default=d.min_r2,
        help=f"refuse a channel whose fit explains less of its variance (default {d.min_r2:g})",
    )
    p.add_argument("--seed", type=int, default=d.seed, help=f"bootstrap seed (default {d.seed})")
    p.add_argument(
        "--no-rate-limit",
        action="store_true",
        help="fit the body rates with delay and lag only, no slew (torque) limit",
    )
    p.add_argument(
        "--config",
        help="simulator config whose sub-step grid and gravity to use (default: the defaults)",
    )
    p.add_argument("--json", action="store_true", help="print every figure as JSON")
    p.set_defaults(func=cmd_calibrate)
