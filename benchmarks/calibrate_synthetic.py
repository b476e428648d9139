"""Actuator calibration on synthetic logs: recovered vs true parameters, with uncertainties.

Each parameter set flies the calibration excitation through the project's simulator (its
per-step gain noise on), is recorded as PX4 would record it (250 Hz gyro/accelerometer with
noise and bias, 0.3 ms timestamp jitter) or as `agilepe deploy` logs it (62.5 Hz mocap poses,
0.1 mm noise), and is calibrated; every figure is printed next to its truth, with the
block-bootstrap standard deviation and whether it is within the acceptance (delay ±1
sub-step, λ, gain and a body rate's slew limit ±5 %; no limit fitted where there is none).

    python benchmarks/calibrate_synthetic.py [--sets paper slow fast torque walk] [--seeds 0 1]
        [--duration 30] [--bootstrap 50] [--mcap] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from agilepe.calibrate import synthetic as S
from agilepe.calibrate.calibration import calibrate
from agilepe.calibrate.fit import FitOptions
from agilepe.calibrate.series import CHANNELS

SETS = {
    **S.PARAMETER_SETS,
    # The paper's in-episode latency walk (±30 % thrust, ±20 % rates around the centre) is
    # outside the fitted model (a fixed delay): this set shows what a fit makes of it.
    "walk": S.TrueActuator(delay_fluctuation=0.25),
}


def rows(name: str, true: S.TrueActuator, cal, cfg) -> list[dict]:
    """One row per fitted figure: truth, estimate, std, error, within acceptance."""
    out = []
    gains = (true.thrust_gain, *true.rate_gain)
    for i, c in enumerate(CHANNELS):
        f = cal.shared[c]
        delay = true.thrust_delay if c == "thrust" else true.rate_delay
        d_true = S.true_delay_steps(delay, cfg) * cfg.sub_dt
        for what, t, v, sd, ok in (
            ("delay_ms", d_true * 1e3, f.delay * 1e3, f.delay_std * 1e3,
             abs(f.delay - d_true) <= cfg.sub_dt + 1e-9),
            ("lambda_ms", true.smoothing[i] * 1e3, f.time_constant * 1e3,
             f.time_constant_std * 1e3, S.relative_error(f.time_constant, true.smoothing[i]) <= 0.05),
            ("gain", gains[i], f.gain, f.gain_std, S.relative_error(f.gain, gains[i]) <= 0.05),
        ):  # fmt: skip
            out.append({
                "set": name, "channel": c, "parameter": what, "true": t, "fitted": v,
                "std": sd, "error": v - t, "within": bool(ok),
                "rms_residual": f.rms_residual, "r2": f.r2,
            })  # fmt: skip
        if c == "thrust":
            continue
        lim = true.rate_accel_limit[i - 1]
        # A true limit is recovered within 5 %; where there is none, none may be fitted.
        ok = S.relative_error(f.accel_limit, lim) <= 0.05 if lim > 0 else f.accel_limit == 0.0
        out.append({
            "set": name, "channel": c, "parameter": "limit", "true": lim,
            "fitted": f.accel_limit, "std": f.accel_limit_std, "error": f.accel_limit - lim,
            "within": bool(ok), "rms_residual": f.rms_residual, "r2": f.r2,
        })  # fmt: skip
    return out


def coverage(every: list[dict]) -> dict:
    """How often the truth lies within 1 and 2 bootstrap std of the fit (λ, gain, limit)."""
    import numpy as np

    z = np.array(
        [abs(x["error"]) / x["std"] for x in every if x["parameter"] != "delay_ms" and x["std"] > 0]
    )
    if not len(z):
        return {"n": 0}
    return {
        "n": len(z),
        "within_1sd": float(np.mean(z <= 1)),
        "within_2sd": float(np.mean(z <= 2)),
        "max": float(z.max()),
    }


def run(name: str, seed: int, duration: float, opts: FitOptions, mcap: bool) -> dict:
    """Fly, record, calibrate one set; the rows and the timing."""
    true = SETS[name]
    t0 = time.perf_counter()
    log = S.synthetic_log(true, duration, seed=seed)
    t_fly = time.perf_counter() - t0
    rec = log.recording
    if mcap:
        from agilepe.calibrate.mcap import read_mcap
        from agilepe.deploy.flightlog import FlightLog

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "flight.mcap"
            out = FlightLog(path)
            for tick in S.mocap_ticks(log, hover=0.45, pose_noise=1e-4, seed=seed):
                out.write_tick(tick)
            out.close()
            rec = read_mcap(path)
    t0 = time.perf_counter()
    cal = calibrate(rec, log.cfg.sub_dt, opts)
    t_fit = time.perf_counter() - t0
    return {
        "set": name,
        "seed": seed,
        "log": "mcap" if mcap else "px4",
        "true": asdict(true),
        "fly_s": t_fly,
        "fit_s": t_fit,
        "rows": rows(name, true, cal, log.cfg),
        "notes": [n for n in cal.notes if not n.startswith("TrueActuator")],
    }


def main() -> None:
    """Parse arguments, calibrate every set and seed, print a table or JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", nargs="+", choices=list(SETS), default=list(SETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of flight per log")
    ap.add_argument("--bootstrap", type=int, default=50, help="bootstrap refits per fit")
    ap.add_argument("--mcap", action="store_true", help="record as MCAP mocap poses instead")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    opts = FitOptions(bootstrap=args.bootstrap)
    runs = [run(n, s, args.duration, opts, args.mcap) for n in args.sets for s in args.seeds]
    if args.json:
        every = [x for r in runs for x in r["rows"]]
        summary = {"duration_s": args.duration, "bootstrap": args.bootstrap, "runs": runs}
        print(json.dumps({**summary, "coverage": coverage(every)}))
        return
    for r in runs:
        print(f"\n{r['set']} (seed {r['seed']}, {args.duration:g} s {r['log']} log; fly "
              f"{r['fly_s']:.1f} s, fit {r['fit_s']:.1f} s)")  # fmt: skip
        print(
            f"{'channel':8s} {'parameter':10s} {'true':>9s} {'fitted ± std':>18s} {'error':>8s}  ok"
        )
        for x in r["rows"]:
            print(
                f"{x['channel']:8s} {x['parameter']:10s} {x['true']:9.4g} "
                f"{x['fitted']:9.4g} ± {x['std']:<6.2g} {x['error']:+8.3g}  "
                f"{'yes' if x['within'] else 'NO'}"
            )
        for n in r["notes"]:
            print(f"note: {n}")
    every = [x for r in runs for x in r["rows"]]
    print(f"\n{sum(x['within'] for x in every)} of {len(every)} figures within acceptance")
    z = coverage(every)
    if z["n"]:
        print(
            f"λ, gain and limit: {z['within_1sd']:.0%} of errors within 1 std, {z['within_2sd']:.0%} "
            f"within 2 (a calibrated std: 68 %, 95 %); largest |error|/std {z['max']:.2f}"
        )


if __name__ == "__main__":
    main()
