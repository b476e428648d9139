"""Issue 20 (b): calibrate the kinematic model to the MuJoCo rotor-level plant, then compare.

The protocol, in three steps:

1. fly the calibration excitation (`agilepe.calibrate.synthetic.excitation`: rate doublets per
   axis, thrust steps around hover) on the plant with `agilepe.transfer.fly_ctbr` (its PX4-style
   rate loop and motors, the link latency included), recording its body rates and rotor thrust;
   calibrate (`agilepe.calibrate.calibration.calibrate` on `series.from_arrays`), print every
   figure with its uncertainty next to the plant's own step responses, write the config;
2. (`--train`) train one pursuer with the default simulator and one with the calibrated config
   (`agilepe train … --config plant.yaml`), same preset, seed and budget;
3. (`--train`) fly both in the training simulator and in the plant (`benchmarks/sim2sim.py`,
   same starts): the transfer gap is training − MuJoCo in-FOV rate, per episode; the table
   shows it before (default) and after (calibrated), and their difference.

The yaw channel: this airframe's yaw authority is small (reaction torque only, about
8.5 rad/s² at hover), so the stock excitation's yaw doublets (up to 2 rad/s held 32–128 ms)
ask for more than the plant can follow; its response is then a ramp, not a delayed first-order
lag, and the fit refuses it (λ at the search limit). By default the yaw command here comes from
a slower excitation (`--yaw-hold 4`: each command held 4 control steps) at half amplitude
(`--yaw-scale 0.5`); `--yaw-hold 1 --yaw-scale 1` flies the stock excitation.

    python benchmarks/calibrate_plant.py [--duration 60] [--out plant.yaml] [--json F]
    python benchmarks/calibrate_plant.py --train --frames 3000000 --episodes 32 \
        --train-seeds 0 1 2 --runs runs/calplant [--reuse]  # steps 2–3: trainings + sim2sim
    python benchmarks/calibrate_plant.py --command-latency 0.02 --plant-set \
        airframe.body_mass=0.78 airframe.motor_tau_up=0.025 ...   # an unlike vehicle

`--train-set KEY=VALUE …` passes overrides to both trainings (`agilepe train --set`), e.g.
`train.env.sim.randomization.enabled=false`: a policy trained on the randomized defaults may
already cover the plant, and without randomization the nominal model alone is compared.

`--plant-set` / `--command-latency` calibrate to (and fly the sim-to-sim runs on) a vehicle
unlike the nominal one; the commands still go out through the nominal airframe's hover
thrust, as the runtime sends them, so its mass error shows in the fitted thrust gain.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from agilepe.calibrate import synthetic
from agilepe.calibrate.calibration import Calibration, calibrate, report, write_config
from agilepe.calibrate.fit import FitOptions
from agilepe.calibrate.series import from_arrays
from agilepe.config import to_dict
from agilepe.sim.config import ActuatorConfig, SimConfig

CHANNEL_STEPS = (
    ("thrust", 0.5 * 9.81),
    ("thrust", -0.5 * 9.81),
    ("roll", 1.0),
    ("roll", 3.0),
    ("pitch", 1.0),
    ("yaw", 1.0),
    ("yaw", 3.0),
)
"""The plant's step responses the fit is compared with (`benchmarks/plant_response.py`'s)."""


def plant_adapter():
    """`agilepe.transfer.fly_ctbr`, or the reason it is not available."""
    try:
        transfer = importlib.import_module("agilepe.transfer")
    except ImportError as e:
        return None, f"agilepe.transfer (the MuJoCo plant) is not importable ({e})"
    fly = getattr(transfer, "fly_ctbr", None)
    if fly is None:
        return None, "agilepe.transfer has no fly_ctbr(commands, control_dt, seed) adapter"
    if importlib.util.find_spec("mujoco") is None:
        return None, "mujoco is not installed (pip install agilepe[transfer])"
    return fly, ""


def step1(args, fly) -> tuple[Calibration, dict]:
    """Fly the excitation on the plant, calibrate, write the config; the fit and the steps."""
    from agilepe.transfer.params import PlantConfig

    cfg = SimConfig()
    plant = args.plant
    # T (m/s²) goes to PX4's normalized thrust through the nominal airframe's hover thrust, as
    # the runtime sends it (the plant's exact one unless --plant-set changed the vehicle): the
    # fitted thrust gain is relative to it, and the report gives the hover thrust it implies.
    hover = PlantConfig().airframe.hover_thrust(cfg.gravity)
    t0 = time.perf_counter()
    if args.via_runtime:
        from agilepe.calibrate.commands import read_recording
        from agilepe.transfer.ctbr import fly_calibration

        log = Path(args.out).with_suffix(".mcap")
        o = f"seed={args.seed},yaw_hold={args.yaw_hold},yaw_scale={args.yaw_scale}"
        end = fly_calibration(log, args.duration, f"calibration:{o}", plant, args.seed, hover)
        if end["events"]:
            raise RuntimeError(f"the calibration flight was cut short: {end['events']}")
        flown = time.perf_counter() - t0
        rec = read_recording(log)
    else:
        commands = synthetic.excitation(
            args.duration, cfg.control_dt, args.seed, cfg.gravity, args.yaw_hold, args.yaw_scale
        )
        t, rates, thrust = fly(commands, cfg.control_dt, args.seed, cfg=plant, hover_thrust=hover)
        flown = time.perf_counter() - t0
        command_t = np.arange(len(commands)) * cfg.control_dt
        how = "the nominal airframe's map" if args.plant_set else "the plant's exact map"
        rec = from_arrays("MuJoCo plant", command_t, commands, t, rates, thrust, hover, how)
    opts = FitOptions(bootstrap=args.bootstrap, seed=args.seed)
    cal = calibrate(rec, cfg.sub_dt, opts)
    write_config(cal, args.out)
    extra = {
        "plant": {"set": args.plant_set, "command_latency": plant.command_latency},
        "excitation": {
            "via_runtime": args.via_runtime,
            "duration": args.duration,
            "seed": args.seed,
            "yaw_hold": args.yaw_hold,
            "yaw_scale": args.yaw_scale,
        },
        "flight_seconds": flown,
        "fit_seconds": time.perf_counter() - t0 - flown,
        "steps": step_comparison(cal, plant),
    }
    return cal, extra


def model_step(delay: float, lam: float, limit: float, size: float) -> tuple[float, float]:
    """(time to 10 %, 10 → 90 % rise) of a step of `size` through delay + first-order lag λ
    whose slope is capped at `limit` (0: none), integrated at 0.1 ms."""
    if limit <= 0.0:
        return delay + lam * math.log(1 / 0.9), lam * math.log(9.0)
    dt, o, t, marks = 1e-4, 0.0, 0.0, {}
    target = abs(size)
    while 0.9 not in marks:
        rate = limit if lam <= 0 else min((target - o) / lam, limit)
        o, t = min(o + rate * dt, target), t + dt
        for share in (0.1, 0.9):
            if share not in marks and o >= share * target:
                marks[share] = t
    return delay + marks[0.1], marks[0.9] - marks[0.1]


def step_comparison(cal: Calibration, plant_cfg) -> list[dict]:
    """The plant's step responses (its delay to 10 % incl. the link, rise) against the fit's."""
    from agilepe.transfer.mujoco_plant import MujocoPlant
    from agilepe.transfer.response import plant_step, step_metrics

    plant = MujocoPlant(plant_cfg)
    rows = []
    for channel, size in CHANNEL_STEPS:
        m = step_metrics(*plant_step(plant, channel, size, 0.6))
        f = cal.shared[channel]
        d10, rise = model_step(f.delay, f.time_constant, f.accel_limit, size)
        rows.append({
            "channel": channel, "size": size,
            "plant_delay": m.delay + plant_cfg.command_latency, "plant_rise": m.rise,
            "plant_overshoot": m.overshoot, "fit_delay": d10, "fit_rise": rise,
        })  # fmt: skip
    return rows


def step_table(rows: list[dict]) -> list[str]:
    """The step comparison as markdown lines."""
    out = [
        "| step | plant: to 10 % (incl. link) | plant: rise 10–90 % | fit: to 10 % | fit: rise |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    unit = {"thrust": "m/s²"}
    for r in rows:
        out.append(
            f"| {r['channel']} {r['size']:+.2g} {unit.get(r['channel'], 'rad/s')} "
            f"| {1e3 * r['plant_delay']:.0f} ms | {1e3 * r['plant_rise']:.0f} ms "
            f"| {1e3 * r['fit_delay']:.0f} ms | {1e3 * r['fit_rise']:.0f} ms |"
        )
    return out


# ----- steps 2 and 3 -----------------------------------------------------------------------------


def train(name: str, seed: int, runs: Path, args, actuator: dict) -> dict:
    """Train (or, with --reuse, reuse) one pursuer against scripted:flee; its wall time.

    `actuator` is the simulator's actuator section the run must have (a reused run is checked)."""
    out = runs / f"{name}_s{seed}"
    if args.reuse and (out / "checkpoints" / "final.ckpt").exists():
        run_cfg = yaml.safe_load((out / "config.yaml").read_text())
        have = run_cfg["env"]["sim"]["actuator"]
        plain = lambda x: json.loads(json.dumps(x))  # noqa: E731  # tuples as YAML's lists
        wrong = {k: (have.get(k), v) for k, v in actuator.items() if have.get(k) != plain(v)}
        wrong |= unlike_sets(run_cfg, args.train_set)
        if wrong or run_cfg["frames"] != args.frames or run_cfg["seed"] != seed:
            raise RuntimeError(
                f"{out} is not this run (actuator or --train-set {wrong}); remove it or drop --reuse"
            )
        return {"run": str(out), "seed": seed, "seconds": None, "reused": True}
    cmd = [
        sys.executable, "-m", "agilepe", "train", "--role", "pursuer",
        "--opponent", "scripted:flee", "--preset", args.preset, "--frames", str(args.frames),
        "--refine-frames", "0", "--seed", str(seed), "--out", str(out), "--quiet",
    ]  # fmt: skip
    if name == "calibrated":
        cmd += ["--config", str(Path(args.out).resolve())]
    for kv in args.train_set:
        cmd += ["--set", kv]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return {"run": str(out), "seed": seed, "seconds": time.perf_counter() - t0, "reused": False}


def unlike_sets(run_cfg: dict, sets: list[str]) -> dict:
    """The `--train-set` paths whose value the run's config.yaml does not have (path → both)."""
    wrong = {}
    for kv in sets:
        path, _, value = kv.partition("=")
        node = run_cfg
        for part in path.split(".")[1:]:  # the run's config is the `train` section
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if node != yaml.safe_load(value):
            wrong[path] = (node, value)
    return wrong


def sim2sim_module():
    """benchmarks/sim2sim.py as a module (it lives beside this script, not in the package)."""
    if "sim2sim" in sys.modules:
        return sys.modules["sim2sim"]
    path = Path(__file__).with_name("sim2sim.py")
    spec = importlib.util.spec_from_file_location("sim2sim", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["sim2sim"] = mod  # registered first: its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def evaluate(run: str, path: Path, args) -> dict:
    """The sim-to-sim benchmark of one pursuer against scripted:flee; its match record."""
    argv = [
        "--pursuer", run, "--evader", "none", "--episodes", str(args.episodes),
        "--seed", str(args.seed), "--json", str(path), "--quiet",
        "--command-latency", str(args.command_latency),
    ]  # fmt: skip
    if args.plant_set:
        argv += ["--plant-set", *args.plant_set]
    if sim2sim_module().main(argv) != 0:
        raise RuntimeError(f"sim2sim failed on {run}")
    return json.loads(path.read_text())["matches"][0]


def same_starts(runs: list[str], episodes: int, seed: int) -> bool:
    """Whether both runs' environments draw the same episode starts (then gaps pair up)."""
    import jax

    from agilepe.env import PursuitEvasion
    from agilepe.rl.run import load_spec
    from agilepe.transfer import training_sim as TS

    k_start = jax.random.split(jax.random.PRNGKey(seed))[0]  # as sim2sim.run_match draws them
    poses = []
    for run in runs:
        cfg = load_spec(run, "pursuer", deterministic=True)[2]
        env = PursuitEvasion(cfg.env)
        params = env.default_params().replace(randomization=np.float32(0.0))
        poses.append(TS.start_poses(TS.initial_states(env, k_start, episodes, params)))
    return all(np.array_equal(a, b) for a, b in zip(*poses))


def gap_summary(before: dict, after: dict, paired: bool) -> dict:
    """Per config: in-FOV in each simulator, the gaps, OOB; and the change of the gap."""
    out = {}
    for name, m in (("default", before), ("calibrated", after)):
        out[name] = {
            "training_in_fov": m["training_sim"]["in_fov_rate"],
            "training_randomized_in_fov": m["training_sim_randomized"]["in_fov_rate"],
            "mujoco_in_fov": m["mujoco"]["in_fov_rate"],
            "gap": m["gap"]["pursuer"],
            "gap_randomized": m["gap_randomized"]["pursuer"],
            "training_oob": m["training_sim"]["pursuer_oob"],
            "mujoco_oob": m["mujoco"]["pursuer_oob"],
            "mujoco_capture": m["mujoco"]["capture"],
            "safety_stops": m["safety_stops"],
            "seconds": m["seconds"],
        }

    def per_episode(m: dict, sim: str) -> np.ndarray:
        return np.asarray(m["per_episode"][sim]["in_fov_rate"], np.float64)

    change = {}
    for key, sim in (("gap", "training_sim"), ("gap_randomized", "training_sim_randomized")):
        g0 = per_episode(before, sim) - per_episode(before, "mujoco")
        g1 = per_episode(after, sim) - per_episode(after, "mujoco")
        change[key] = _difference(g1, g0, paired)
    mj = _difference(per_episode(after, "mujoco"), per_episode(before, "mujoco"), paired)
    out["change"] = {**change, "mujoco_in_fov": mj, "paired": paired}
    return out


def _difference(a: np.ndarray, b: np.ndarray, paired: bool) -> dict:
    """mean(a) − mean(b) with a 95 % CI: paired over shared starts, else Welch's normal one."""
    from agilepe.eval.stats import Z95, mean_ci

    if paired:
        mean, ci = mean_ci(a - b)
    else:
        mean = float(a.mean() - b.mean())
        ci = Z95 * math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return {"mean": mean, "ci": ci}


def gap_table(s: dict) -> list[str]:
    """The before/after table (markdown)."""
    pm = lambda d: f"{d['mean']:.3f} ± {d['ci']:.3f}"  # noqa: E731
    rate = lambda d: f"{100 * d['rate']:.0f} % [{100 * d['low']:.0f}, {100 * d['high']:.0f}]"  # noqa: E731
    out = [
        "| simulator config | in-FOV training (nominal) | in-FOV MuJoCo | gap (nominal) "
        "| gap (randomized) | OOB training | OOB MuJoCo |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in ("default", "calibrated"):
        r = s[name]
        out.append(
            f"| {name} | {pm(r['training_in_fov'])} | {pm(r['mujoco_in_fov'])} | {pm(r['gap'])} "
            f"| {pm(r['gap_randomized'])} | {rate(r['training_oob'])} | {rate(r['mujoco_oob'])} |"
        )
    c = s["change"]
    how = "paired over the shared starts" if c["paired"] else "unpaired"
    out.append(
        f"| calibrated − default ({how}) | | {pm(c['mujoco_in_fov'])} | {pm(c['gap'])} "
        f"| {pm(c['gap_randomized'])} | | |"
    )
    return out


def steps23(args, cal: Calibration) -> dict:
    """Train both pursuers per seed, fly each in both simulators, summarize the gaps."""
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    actuators = {"default": to_dict(ActuatorConfig()), "calibrated": cal.actuator()}
    per_seed = []
    for seed in args.train_seeds:
        trained = {k: train(k, seed, runs, args, a) for k, a in actuators.items()}
        flown = {
            k: evaluate(v["run"], runs / f"sim2sim_{k}_s{seed}.json", args)
            for k, v in trained.items()
        }
        paired = same_starts([v["run"] for v in trained.values()], args.episodes, args.seed)
        summary = gap_summary(flown["default"], flown["calibrated"], paired)
        per_seed.append({"seed": seed, "training": trained, "summary": summary})
        print(f"\ntraining seed {seed}:")
        print("\n".join(gap_table(summary)), flush=True)
    return {
        "frames": args.frames,
        "train_set": args.train_set,
        "episodes": args.episodes,
        "eval_seed": args.seed,
        "seeds": per_seed,
        "over_seeds": over_seeds(per_seed),
    }


def over_seeds(per_seed: list[dict]) -> dict:
    """Mean over training seeds of each per-seed change, ± its 95 % CI across seeds (t)."""
    from scipy.stats import t as student

    changes = {
        key: [s["summary"]["change"][key]["mean"] for s in per_seed]
        for key in ("gap", "gap_randomized", "mujoco_in_fov")
    }
    # Besides the signed change: the change of the gap's size, |calibrated| − |default|, since
    # a simulator that is too pessimistic mismatches the plant as much as one too optimistic.
    size = {
        n: [abs(s["summary"][n]["gap"]["mean"]) for s in per_seed]
        for n in ("calibrated", "default")
    }
    changes["abs_gap"] = [c - d for c, d in zip(size["calibrated"], size["default"])]
    out = {}
    for key, values in changes.items():
        x = np.array(values)
        ci = (
            float(student.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
            if len(x) > 1
            else float("nan")
        )
        out[key] = {"mean": float(x.mean()), "ci": ci, "per_seed": x.tolist()}
    return out


def main(argv: list[str] | None = None) -> int:
    """Run step 1 on the plant (and steps 2–3 with --train); say what was and was not run."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of excitation")
    ap.add_argument("--seed", type=int, default=0, help="excitation, fit, training, episodes")
    ap.add_argument("--out", default="plant.yaml", help="calibrated config to write")
    ap.add_argument("--bootstrap", type=int, default=50)
    ap.add_argument("--yaw-hold", type=int, default=4, help="control steps per yaw command")
    ap.add_argument("--yaw-scale", type=float, default=0.5, help="yaw command amplitude factor")
    ap.add_argument(
        "--via-runtime",
        action="store_true",
        help="fly the excitation as `agilepe deploy --policy calibration` (hold loop, mocap, "
        "MCAP log) and calibrate from the log, as on a field; default: open loop, ideal sensors",
    )
    ap.add_argument("--train", action="store_true", help="also run steps 2 and 3")
    ap.add_argument("--frames", type=int, default=3_000_000, help="training frames per run")
    ap.add_argument("--preset", default="quick", choices=("quick", "paper"))
    ap.add_argument("--episodes", type=int, default=32, help="sim2sim episodes per run")
    ap.add_argument(
        "--train-seeds", type=int, nargs="+", default=None, help="training seeds (default: --seed)"
    )
    ap.add_argument("--runs", default="runs/calibrate_plant", help="folder of the runs")
    ap.add_argument("--reuse", action="store_true", help="reuse runs that already finished")
    ap.add_argument("--json", help="write every number here")
    ap.add_argument(
        "--train-set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="overrides for both trainings (`agilepe train --set`), e.g. "
        "train.env.sim.randomization.enabled=false: the calibration without randomization",
    )
    s2s = sim2sim_module()
    s2s.add_plant_arguments(ap, "calibrate to, and fly on, an unlike vehicle")
    args = ap.parse_args(argv)
    from agilepe.config import ConfigError

    try:
        args.plant = s2s.plant_from(args)
    except ConfigError as e:
        print(f"calibrate_plant.py: --plant-set / --command-latency: {e}", file=sys.stderr)
        return 2
    args.train_seeds = args.train_seeds or [args.seed]
    fly, why = plant_adapter()
    if fly is None:
        print(f"not run: {why}")
        if args.json:
            Path(args.json).write_text(json.dumps({"status": "not run", "reason": why}))
        return 1
    cal, extra = step1(args, fly)
    print("\n".join(report(cal)))
    print("\nstep responses: the plant against the fitted model (delay, lag, slew limit)")
    print("\n".join(step_table(extra["steps"])))
    print(f"\nwrote {args.out} (flight {extra['flight_seconds']:.0f} s, fit "
          f"{extra['fit_seconds']:.0f} s)")  # fmt: skip
    result = {"status": "step 1 run", **cal.as_dict(), **extra}
    if args.train:
        result["status"] = "steps 1–3 run"
        result["transfer"] = t = steps23(args, cal)
        print(f"\npursuer vs scripted:flee, {t['episodes']} episodes (seed {t['eval_seed']}) "
              f"per run, {t['frames']} frames per run; calibrated − default over training "
              f"seeds {', '.join(str(s) for s in args.train_seeds)} (mean ± 95 % CI, t):")  # fmt: skip
        for key, d in t["over_seeds"].items():
            print(f"  {key}: {d['mean']:+.3f} ± {d['ci']:.3f}  (per seed: "
                  f"{', '.join(f'{x:+.3f}' for x in d['per_seed'])})")  # fmt: skip
    else:
        print("steps 2 and 3 (training and sim2sim) not run: pass --train")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
