"""Issue 20 (b): calibrate the kinematic model to the MuJoCo rotor-level plant, then compare.

The protocol, in three steps:

1. fly the calibration excitation (`agilepe.calibrate.synthetic.excitation`: rate doublets per
   axis, thrust steps around hover) on the plant, recording its body rates and the specific
   force along body z; calibrate (`agilepe.calibrate.calibration.calibrate` on
   `series.from_arrays`), print every figure with its uncertainty, write the config;
2. train one policy with the default simulator and one with the calibrated config
   (`agilepe train … --config plant.yaml`), same preset, seeds and budget;
3. evaluate both in the simulator and in the plant: the transfer gap is the difference of the
   in-FOV rates; the calibrated config should shrink it.

Step 1 needs a plant adapter that flies CTBR commands, which the plant's package is to
provide as `agilepe.transfer.fly_ctbr(commands, control_dt, seed) -> (t, rates, thrust)`:
commands (K, 4) [T m/s², ωx, ωy, ωz rad/s, FLU] held for `control_dt` each; t (N,) seconds;
rates (N, 3) rad/s FLU; thrust (N,) m/s² (specific force along body z). Until it exists this
script reports "not yet run" and why; steps 2 and 3 are training runs, printed as commands
rather than started (minutes to hours each).

    python benchmarks/calibrate_plant.py [--duration 60] [--out plant.yaml] [--json]
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from agilepe.calibrate import synthetic
from agilepe.calibrate.calibration import calibrate, report, write_config
from agilepe.calibrate.fit import FitOptions
from agilepe.calibrate.series import from_arrays
from agilepe.sim.config import SimConfig

STEPS_2_3 = [
    "agilepe train --role pursuer --opponent scripted:flee --preset quick --seed S "
    "--out runs/default_S",
    "agilepe train --role pursuer --opponent scripted:flee --preset quick --seed S "
    "--config {out} --out runs/calibrated_S",
    "evaluate both runs in the simulator (agilepe eval) and in the plant (the sim-to-sim "
    "harness of agilepe.transfer); gap = in-FOV rate in the simulator − in the plant",
]


def plant_adapter():
    """`agilepe.transfer.fly_ctbr`, or the reason it is not available."""
    try:
        transfer = importlib.import_module("agilepe.transfer")
    except ImportError as e:
        return None, f"agilepe.transfer (the MuJoCo plant, branch sim2sim) is not here ({e})"
    fly = getattr(transfer, "fly_ctbr", None)
    if fly is None:
        return None, "agilepe.transfer has no fly_ctbr(commands, control_dt, seed) adapter yet"
    return fly, ""


def main() -> int:
    """Run step 1 on the plant if it is available; say what was and was not run."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of excitation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="plant.yaml", help="calibrated config to write")
    ap.add_argument("--bootstrap", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    fly, why = plant_adapter()
    steps = [s.format(out=args.out) for s in STEPS_2_3]
    if fly is None:
        result = {"status": "not yet run", "reason": why, "steps_2_3": steps}
        print(json.dumps(result) if args.json else f"not yet run: {why}")
        return 0
    cfg = SimConfig()
    commands = synthetic.excitation(args.duration, cfg.control_dt, args.seed, cfg.gravity)
    t, rates, thrust = fly(commands, cfg.control_dt, args.seed)
    command_t = [k * cfg.control_dt for k in range(len(commands))]
    rec = from_arrays("MuJoCo plant", command_t, commands, t, rates, thrust)
    cal = calibrate(rec, cfg.sub_dt, FitOptions(bootstrap=args.bootstrap, seed=args.seed))
    write_config(cal, args.out)
    if args.json:
        print(json.dumps({"status": "step 1 run", **cal.as_dict(), "steps_2_3": steps}))
    else:
        print("\n".join(report(cal)))
        print(f"\nwrote {args.out}; steps 2 and 3 (not run here):")
        print("\n".join(f"  {s}" for s in steps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
