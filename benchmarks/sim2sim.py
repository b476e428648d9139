"""Sim-to-sim transfer: learned policies in the training simulator and in the MuJoCo plant.

Every match is flown from the same initial conditions (the environment's resets): in the
training simulator (the environment's own step with the policy's own config: actuator model
and randomization as it was trained with; once nominal, as `agilepe eval` scores, and once
with the randomization at full strength, the training distribution),
and in MuJoCo through the deployment runtime (`agilepe.transfer`: rotor-level plant, PX4-style
rate loop, 120 Hz mocap with noise, the runtime's estimator and observation builder, the
ONNX export of the same weights). Both are scored by one function (`transfer.score`).

Per match and simulator: the pursuer's in-FOV rate (mean ± 95 % CI), out of bounds per role
and capture (Wilson 95 % CIs), smoothness ‖Δa‖ and rate-tracking error (and its yaw part) of
each learned side; and the transfer gap of each learned side's score, training − MuJoCo, paired over the
shared starts (the score is the pursuer's in-FOV rate; for an
evader the score is 1 − in-FOV, so a positive gap means worse in MuJoCo for either role).

    python benchmarks/sim2sim.py --pursuer runs/demo@pursuer:refined \
        --evader runs/demo@evader:refined            # 3 matches, 12 episodes each, ~5 min
    python benchmarks/sim2sim.py --pursuer runs/abl --evader none --episodes 32 --json abl.json
    python benchmarks/sim2sim.py --pursuer runs/abl --evader none \
        --plant-set airframe.body_mass=0.78 airframe.motor_tau_up=0.025   # an unlike vehicle

`--plant-set` changes the vehicle behind the runtime's back: the runtime stays calibrated to
the nominal airframe (its hover thrust), as a drone that differs from its datasheet would be.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import jax
import numpy as np

from agilepe.config import ConfigError, override, to_dict
from agilepe.deploy.export import config_hash, export_policy
from agilepe.deploy.policy import OnnxPolicy
from agilepe.deploy.scripted import ScriptedRuntimePolicy
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.env.roles import ROLES
from agilepe.eval.stats import mean_ci, wilson
from agilepe.rl.run import load_spec
from agilepe.transfer import training_sim as TS
from agilepe.transfer.flight import fly_batch
from agilepe.transfer.params import PlantConfig
from agilepe.transfer.score import score


@dataclass
class Side:
    """One side of a match: its spec, the training-sim policy and params, its env config."""

    spec: str
    role: str
    policy: object
    params: object
    cfg: object  # TrainConfig of a learned policy, None for a script

    @property
    def learned(self) -> bool:
        """Whether this is a trained network (not a script)."""
        return self.cfg is not None

    def runtime_policy(self, env_cfg: EnvConfig):
        """The deployment runtime's backend: the ONNX export, or the script's runtime form."""
        if not self.learned:
            return ScriptedRuntimePolicy(self.spec, env_cfg)
        model = export_policy(
            self.params, self.cfg.net, self.cfg.ppo, self.cfg.env, self.role,
            source=self.spec, cfg_hash=config_hash(self.cfg),
        )  # fmt: skip
        return OnnxPolicy(model)


def side(spec: str, role: str) -> Side:
    """Resolve a policy spec (scripted:<name>, a run, a league member) for `role`."""
    policy, params, cfg = load_spec(spec, role, deterministic=True, flag=f"--{role}")
    return Side(spec, role, policy, params, cfg)


def env_config(p: Side, e: Side) -> EnvConfig:
    """The environment both sides were trained in (a script adapts to the learned side's)."""
    cfgs = [s.cfg.env for s in (p, e) if s.learned]
    if not cfgs:
        return EnvConfig()
    if len(cfgs) == 2 and cfgs[0] != cfgs[1]:
        raise ConfigError(f"{p.spec} and {e.spec} were trained in different environments")
    return cfgs[0]


def summarize(s: dict[str, np.ndarray]) -> dict:
    """Means with 95 % CIs (continuous: normal; rates: Wilson) of per-episode scores."""
    out = {}
    per_role = ("du", "tracking", "yaw_tracking")
    for k in ("in_fov_rate", "mean_distance", *(f"{r}_{m}" for r in ROLES for m in per_role)):
        out[k] = dict(zip(("mean", "ci"), mean_ci(s[k])))
    for k in ("pursuer_oob", "evader_oob", "capture", "collision"):
        rate, lo, hi = wilson(int(np.sum(s[k])), len(s[k]))
        out[k] = {"rate": rate, "low": lo, "high": hi}
    out["length"] = float(np.mean(s["length"]))
    return out


def run_match(p: Side, e: Side, args, plant_cfg: PlantConfig) -> dict:
    """Fly one match in both simulators from the same starts; summaries and the gaps."""
    env = PursuitEvasion(env_config(p, e))
    t0 = time.perf_counter()
    k_start, k_run = jax.random.split(jax.random.PRNGKey(args.seed))
    train, starts = {}, None
    # The training simulator twice: nominal (as `agilepe eval` scores) and randomized at full
    # strength (the training distribution). The same key draws the same spawns and headings
    # at any strength; only the dynamics parameters differ.
    for name, strength in (("nominal", 0.0), ("randomized", 1.0)):
        params = env.default_params().replace(randomization=np.float32(strength))
        states = TS.initial_states(env, k_start, args.episodes, params)
        poses = TS.start_poses(states)
        if starts is not None and not all(np.array_equal(a, b) for a, b in zip(starts, poses)):
            raise RuntimeError("the randomized episodes do not start where the nominal ones do")
        starts = poses
        batch, _ = TS.fly(env, p.policy, e.policy, states, k_run, p.params, e.params)
        train[name] = score(env, batch)
    policies = [p.runtime_policy(env.cfg), e.runtime_policy(env.cfg)]

    def progress(i: int) -> None:
        if not args.quiet:
            print(f"\r  {p.spec} vs {e.spec}: MuJoCo episode {i + 1}/{args.episodes}",
                  end="", file=sys.stderr, flush=True)  # fmt: skip

    # The runtime is calibrated to the nominal airframe, whatever --plant-set made the plant.
    hover = PlantConfig().airframe.hover_thrust(env.cfg.sim.gravity)
    mj_batch, records = fly_batch(
        policies, *starts, plant_cfg, args.seed, progress, hover_thrust=hover
    )
    if not args.quiet:
        print(file=sys.stderr)
    mj = score(env, mj_batch)
    # Each learned side's own score: in-FOV for the pursuer, 1 − in-FOV for the evader; the
    # gap is training − MuJoCo, so positive means worse in MuJoCo for either role.
    sign = {"pursuer": 1.0, "evader": -1.0}
    learned = [r for r, x in (("pursuer", p), ("evader", e)) if x.learned]
    gaps = {}
    for name, t in train.items():
        diff = t["in_fov_rate"] - mj["in_fov_rate"]
        gaps[name] = {r: dict(zip(("mean", "ci"), mean_ci(sign[r] * diff))) for r in learned}
    return {
        "pursuer": p.spec,
        "evader": e.spec,
        "learned": learned,
        "episodes": args.episodes,
        "training_sim": summarize(train["nominal"]),
        "training_sim_randomized": summarize(train["randomized"]),
        "mujoco": summarize(mj),
        "gap": gaps["nominal"],
        "gap_randomized": gaps["randomized"],
        "safety_stops": int(mj_batch.stopped.any(axis=1).sum()),
        "seconds": time.perf_counter() - t0,
        "per_episode": {
            "training_sim": {k: np.asarray(v).tolist() for k, v in train["nominal"].items()},
            "training_sim_randomized": {
                k: np.asarray(v).tolist() for k, v in train["randomized"].items()
            },
            "mujoco": {k: np.asarray(v).tolist() for k, v in mj.items()},
        },
        "events": [r.events for r in records],
    }


def _pm(d: dict, scale: float = 1.0, fmt: str = ".3f") -> str:
    return f"{d['mean'] * scale:{fmt}} ± {d['ci'] * scale:{fmt}}"


def _rate(d: dict) -> str:
    return f"{100 * d['rate']:.0f} % [{100 * d['low']:.0f}, {100 * d['high']:.0f}]"


def table(results: list[dict]) -> str:
    """The markdown table of every match in both simulators, and the gaps."""
    head = (
        "| pursuer vs evader | simulator | in-FOV rate | pursuer OOB | evader OOB | capture "
        "| ‖Δa‖ learned | tracking error (rad/s) learned | of it yaw (rad/s) |\n"
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    rows = []
    for r in results:
        name = f"{r['pursuer']} vs {r['evader']}"
        sims = (
            ("training, nominal", "training_sim"),
            ("training, randomized", "training_sim_randomized"),
            ("MuJoCo", "mujoco"),
        )
        for sim, key in sims:
            s = r[key]
            du = " / ".join(_pm(s[f"{role}_du"]) for role in r["learned"]) or "–"
            tr = " / ".join(_pm(s[f"{role}_tracking"], fmt=".2f") for role in r["learned"]) or "–"
            yaw = [s.get(f"{role}_yaw_tracking") for role in r["learned"]]  # absent: older JSON
            yw = " / ".join(_pm(y, fmt=".2f") if y else "–" for y in yaw) or "–"
            rows.append(
                f"| {name if key == 'training_sim' else ''} | {sim} | {_pm(s['in_fov_rate'])} "
                f"| {_rate(s['pursuer_oob'])} | {_rate(s['evader_oob'])} | {_rate(s['capture'])} "
                f"| {du} | {tr} | {yw} |"
            )
        for key, which in (("gap", "nominal"), ("gap_randomized", "randomized")):
            for role, g in r[key].items():
                rows.append(f"| | gap, {role} (training {which} − MuJoCo) | {_pm(g)} | | | | | | |")
    return head + "\n".join(rows)


def matches(args) -> list[tuple[str, str]]:
    """(pursuer, evader) specs to fly: each learned side against the scripts, and each other."""
    out = []
    evader = None if args.evader in ("", "none") else args.evader
    pursuer = None if args.pursuer in ("", "none") else args.pursuer
    if pursuer is None and evader is None:
        raise ConfigError("name at least one learned policy (--pursuer or --evader)")
    if pursuer:
        out += [(pursuer, s) for s in args.scripted_evader]
    if evader:
        out += [(s, evader) for s in args.scripted_pursuer]
    if pursuer and evader and not args.no_versus:
        out.append((pursuer, evader))
    return out


def plant_note(sets: list[str]) -> str:
    """The footer's words for the plant's overrides (none: empty)."""
    return f", plant {' '.join(sets)} (runtime calibrated to the nominal airframe)" if sets else ""


def add_plant_arguments(ap: argparse.ArgumentParser, what_for: str) -> None:
    """`--command-latency` and `--plant-set`: the plant's vehicle, changed behind the runtime."""
    ap.add_argument(
        "--command-latency",
        type=float,
        default=PlantConfig().command_latency,
        help="plant: seconds from the runtime's setpoint to PX4 acting on it (a sensitivity knob)",
    )
    ap.add_argument(
        "--plant-set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="plant config overrides (transfer.params.PlantConfig paths, e.g. "
        f"airframe.body_mass=0.78); {what_for}",
    )


def plant_from(args: argparse.Namespace) -> PlantConfig:
    """The plant of `add_plant_arguments`' flags (ConfigError naming a bad field or value)."""
    return override(PlantConfig(command_latency=args.command_latency), args.plant_set)


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, fly every match, print the table (and write --json)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--pursuer",
        default="runs/demo@pursuer:refined",
        help="learned pursuer (any agilepe policy spec; 'none' to skip)",
    )
    ap.add_argument(
        "--evader", default="runs/demo@evader:refined", help="learned evader ('none' to skip)"
    )
    ap.add_argument(
        "--scripted-evader",
        nargs="+",
        default=["scripted:flee"],
        help="scripted evaders the learned pursuer meets",
    )
    ap.add_argument(
        "--scripted-pursuer",
        nargs="+",
        default=["scripted:pn"],
        help="scripted pursuers the learned evader meets",
    )
    ap.add_argument(
        "--no-versus", action="store_true", help="skip learned pursuer vs learned evader"
    )
    ap.add_argument(
        "--episodes", type=int, default=12, help="episodes per match (same starts in both)"
    )
    ap.add_argument("--seed", type=int, default=0)
    add_plant_arguments(ap, "the runtime stays calibrated to the nominal airframe")
    ap.add_argument("--json", help="write every number (and per-episode scores) here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)  # fmt: skip
    if args.episodes < 2:
        ap.error("--episodes must be at least 2 (a confidence interval needs two)")
    try:
        plant_cfg = plant_from(args)
        todo = matches(args)
        sides = {}
        for p_spec, e_spec in todo:
            for spec, role in ((p_spec, "pursuer"), (e_spec, "evader")):
                if (spec, role) not in sides:
                    sides[(spec, role)] = side(spec, role)
        results = [
            run_match(sides[(p, "pursuer")], sides[(e, "evader")], args, plant_cfg) for p, e in todo
        ]
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(results))
    stops = sum(r["safety_stops"] for r in results)
    print(f"\n{args.episodes} episodes per match, seed {args.seed}, command latency "
          f"{1e3 * plant_cfg.command_latency:g} ms{plant_note(args.plant_set)}; MuJoCo episodes the "
          f"runtime's safety layer ended: {stops}; wall time "
          f"{sum(r['seconds'] for r in results):.0f} s")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "plant": to_dict(plant_cfg), "matches": results}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
