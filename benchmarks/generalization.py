"""Every final policy of a league against every scripted opponent of the other role, and
against evaders the project does not contain: does what the league learned generalize?

    python benchmarks/generalization.py RUN [RUN ...] [--episodes 64] [--json] [--out FILE.md]

For each league run: its warm-up policies (`iter0`) and its finals (`refined` if the league
refined them, else the last round; `--members` picks either) play, per role, every registered
script of the other role in both perceptions (`limited`, `omniscient`), plus opponents written
here and nowhere else: five evaders (`external:jink`, random headings every 0.4–1.2 s at full
speed; `external:flank`, which flies to a point behind the pursuer's camera: the paper's dash
into the rear hemisphere; `external:bob`, which climbs and dives out of the cone;
`external:quarter`, which circles into the pursuer's rear quarter and holds it there;
`external:orbit`, which circles the pursuer 1.2–2.5 m off and reverses at random) and two
pursuers (`external:lead`, lead pursuit 1.4× faster than the registered pursuers;
`external:sentry`, an omniscient turret at the arena centre), at nominal and at fully
randomized dynamics. The best scripted pursuer's row is the baseline the targets compare with.
Cells: the pursuer's in-FOV rate ± 95 % CI, and the share of episodes in which the pursuer (P)
and the evader (E) left the arena (Wilson 95 % upper bound in the JSON). One batched match per
policy and dynamics: arena b plays opponent b // episodes, episode k of every opponent from the
same initial conditions.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.control import scripted as S
from agilepe.control.perception import nearest_opponent, unit
from agilepe.env import PursuitEvasion, other
from agilepe.env.observation import turn_xy
from agilepe.eval.match import play
from agilepe.eval.stats import mean_ci, wilson
from agilepe.league.run import load_pools
from agilepe.policies import PopulationPolicy, ScriptedPolicy, names, resolve
from agilepe.policies.pool import newest_main

FLAT = np.array([1.0, 1.0, 0.0], np.float32)
"""Keeps a vector's horizontal part."""


def jink(ctx: S.Ctx, view, mem, key, speed):
    """Full speed along a random horizontal heading, a new one every 0.4–1.2 s."""
    k_dir, k_dt = jax.random.split(key)
    due = mem.timer >= mem.waypoint[2]
    angle = jax.random.uniform(k_dir, (), minval=-jnp.pi, maxval=jnp.pi)
    fresh = jnp.array([jnp.cos(angle), jnp.sin(angle), mem.timer + 0.4])
    fresh = fresh.at[2].add(jax.random.uniform(k_dt, (), maxval=0.8))
    wp = jnp.where(due, fresh, mem.waypoint)
    v = jnp.array([wp[0], wp[1], 0.0]) * speed + S.cruise_velocity(ctx, view)
    threat, _, _, known = nearest_opponent(view)
    return S.fly_velocity(
        ctx, view, mem.replace(waypoint=wp), v, speed, S.watch_heading(view, mem, threat, known)
    )


def flank(ctx: S.Ctx, view, mem, key, speed):
    """Fly to 1.5 m behind the pursuer's camera axis, at its height, facing it."""
    threat, _, _, known = nearest_opponent(view)
    i = jnp.argmin(
        jnp.where(view.opp_known, jnp.linalg.norm(view.opp_pos - view.pos, axis=-1), jnp.inf)
    )
    axis = view.opp_heading[i] * FLAT
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-6)
    behind = view.opp_pos[i] - 1.5 * axis
    lo, hi = S.safe_box(ctx.env)
    target = jnp.clip(behind.at[2].set(view.opp_pos[i][2]), lo, hi)
    v = S.goto_velocity(ctx, view, target, view.opp_vel[i])
    v = jnp.where(known, v, S.cruise_velocity(ctx, view))
    return S.fly_velocity(ctx, view, mem, v, speed, S.watch_heading(view, mem, threat, known))


def bob(ctx: S.Ctx, view, mem, key, speed):
    """Dodge the camera vertically: climb and dive between the safe box's floor and ceiling,
    switching every 0.6–1.4 s, while sliding away from the pursuer at half speed (pulled
    towards the arena's centre so it does not pin itself to a wall)."""
    lo, hi = S.safe_box(ctx.env)
    due = mem.timer >= mem.waypoint[2]
    z = jnp.where(mem.waypoint[0] < 0.5 * (lo[2] + hi[2]), hi[2], lo[2])
    fresh = jnp.array([z, 0.0, mem.timer + 0.6 + jax.random.uniform(key, (), maxval=0.8)])
    wp = jnp.where(due, fresh, mem.waypoint)
    threat, _, _, known = nearest_opponent(view)
    away = 0.5 * speed * unit((view.pos - threat) * FLAT) - 0.3 * view.pos * FLAT
    v = jnp.where(known, away, jnp.zeros(3)) + jnp.array([0.0, 0.0, 3.0 * (wp[0] - view.pos[2])])
    return S.fly_velocity(
        ctx, view, mem.replace(waypoint=wp), v, speed, S.watch_heading(view, mem, threat, known)
    )


def quarter(ctx: S.Ctx, view, mem, key, speed):
    """Circle the pursuer into its rear quarter: 150° off its camera axis on the side the
    evader is already on, 1.5 m off, at its height, matching its velocity and watching it."""
    threat, t_vel, p_heading, known = nearest_opponent(view)
    axis = unit(p_heading * FLAT)
    rel = (view.pos - threat) * FLAT
    side = jnp.where(axis[0] * rel[1] - axis[1] * rel[0] >= 0.0, 1.0, -1.0)
    spot = turn_xy(axis, jnp.cos(side * 2.6), jnp.sin(side * 2.6))  # 2.6 rad: about 150°
    target = (threat + 1.5 * spot).at[2].set(threat[2])
    v = S.goto_velocity(ctx, view, target, t_vel * FLAT)
    v = jnp.where(known, v, S.goto_velocity(ctx, view, mem.home, jnp.zeros(3)))
    return S.fly_velocity(ctx, view, mem, v, speed, S.watch_heading(view, mem, threat, known))


def orbit(ctx: S.Ctx, view, mem, key, speed):
    """Circle the pursuer at full speed, watching it, 1.2–2.5 m off; every 1–3 s a new
    radius and a fresh draw of the direction (so it reverses about every other time)."""
    k_dir, k_r, k_t = jax.random.split(key, 3)
    due = (mem.timer >= mem.waypoint[2]) | (mem.timer <= 0.0)
    fresh = jnp.array(
        [
            jnp.where(jax.random.bernoulli(k_dir), 1.0, -1.0),
            jax.random.uniform(k_r, (), minval=1.2, maxval=2.5),
            mem.timer + jax.random.uniform(k_t, (), minval=1.0, maxval=3.0),
        ]
    )
    wp = jnp.where(due, fresh, mem.waypoint)
    threat, t_vel, _, known = nearest_opponent(view)
    rel = (view.pos - threat) * FLAT
    radial = unit(rel)
    tangent = wp[0] * jnp.array([-radial[1], radial[0], 0.0])
    gap = wp[1] - jnp.linalg.norm(rel)
    v = speed * tangent + 1.5 * gap * radial + t_vel * FLAT + S.cruise_velocity(ctx, view)
    v = jnp.where(known, v, S.goto_velocity(ctx, view, mem.home, jnp.zeros(3)))
    mem = mem.replace(waypoint=wp)
    return S.fly_velocity(ctx, view, mem, v, speed, S.watch_heading(view, mem, threat, known))


def lead(ctx: S.Ctx, view, mem, key, speed):
    """Lead pursuit at 1.4× the registered pursuers' speed: fly at where the target will be
    after the time to go (up to 1 s), hold the standoff, camera on the target."""
    tgt, tvel, _, known = nearest_opponent(view)
    fast = 1.4 * speed
    dist = jnp.linalg.norm(tgt - view.pos)
    t_go = jnp.clip(dist / fast, 0.0, 1.0)
    aim = tgt + tvel * t_go
    los = aim - view.pos
    v = unit(los) * jnp.clip(1.5 * (jnp.linalg.norm(los) - ctx.cfg.standoff), -fast, fast)
    return S.chase_or_search(ctx, view, mem, v + 0.5 * tvel, fast, tgt, known)


def sentry(ctx: S.Ctx, view, mem, key, speed):
    """Hold the arena centre at 1.5 m and turn the camera onto the target (omniscient: a
    ground radar's picture); step out toward it only when it is farther than 2.5 m."""
    tgt, _, _, known = nearest_opponent(view)
    home = jnp.array([0.0, 0.0, 1.5])
    far = jnp.linalg.norm(tgt - view.pos) > 2.5
    goal = jnp.where(far & known, view.pos + 0.5 * unit(tgt - view.pos), home)
    v = S.goto_velocity(ctx, view, goal, jnp.zeros(3))
    return S.fly_velocity(ctx, view, mem, v, speed, S.heading_to(view.pos, tgt))


@dataclass(frozen=True)
class External(ScriptedPolicy):
    """A behaviour written outside the registry, flown like any scripted policy."""

    fn: object = None

    @property
    def behaviour(self):
        return self.fn

    @property
    def label(self) -> str:
        return f"external:{self.name}"


EXTERNAL_EVADERS = (
    External("jink", "evader", "limited", fn=jink),
    External("flank", "evader", "omniscient", fn=flank),
    External("bob", "evader", "limited", fn=bob),
    External("quarter", "evader", "limited", fn=quarter),
    External("orbit", "evader", "limited", fn=orbit),
)
EXTERNAL_PURSUERS = (
    External("lead", "pursuer", "limited", fn=lead),
    External("sentry", "pursuer", "omniscient", fn=sentry),
)


def opponents_of(role: str) -> list:
    """Every registered script of `role` in both perceptions, then the role's externals."""
    out = [resolve(n) for n in names(role)] + [resolve(f"{n}:omniscient") for n in names(role)]
    return out + list(EXTERNAL_EVADERS if role == "evader" else EXTERNAL_PURSUERS)


def versus_all(env, policy, params, opponents, episodes, seed, randomization) -> list[dict]:
    """`policy` against each of `opponents` (one role), `episodes` each: one summary per opponent."""
    pop = PopulationPolicy(tuple(opponents))
    idx = np.repeat(np.arange(len(opponents)), episodes)
    fixed = {"index": idx}
    first = policy.role == "pursuer"
    p, e = (policy, pop) if first else (pop, policy)
    pp, ep = (params, fixed) if first else (fixed, params)
    r = play(
        env,
        p,
        e,
        jax.random.PRNGKey(seed),
        len(opponents) * episodes,
        pursuer_params=pp,
        evader_params=ep,
        env_params=env.default_params().replace(randomization=np.float32(randomization)),
        ic_period=episodes,
    )
    rows = []
    for j, opp in enumerate(opponents):
        sl = slice(j * episodes, (j + 1) * episodes)
        fov, ci = mean_ci(r["in_fov_rate"][sl])
        row = {"opponent": opp.label, "in_fov_rate": fov, "in_fov_ci95": ci}
        for k in ("pursuer_oob", "evader_oob"):
            rate, _, hi = wilson(int(np.sum(r[k][sl])), episodes)
            row.update({k: rate, f"{k}_hi95": hi})
        rows.append(row)
    return rows


MEMBERS = ("iter0", "final")
"""What `--members` may name: the warm-up, and the finals (`refined`, else the last round)."""


def chosen(pool_names: list[str], members: tuple[str, ...] = MEMBERS) -> list[str]:
    """The pool members that play, in `members`' order, each once."""
    final = newest_main(pool_names)  # "refined" when the league refined its finals
    return list(dict.fromkeys(final if m == "final" else m for m in members))


def evaluate(runs: list[str], episodes: int, seed: int, members: tuple[str, ...] = MEMBERS) -> dict:
    """All rows: {run, member, role, dynamics, opponent, in_fov_rate, …} and the baselines;
    `members` picks the warm-up, the finals or both."""
    rows, env = [], None
    for run in runs:
        cfg, pools = load_pools(run)
        env = env or PursuitEvasion(cfg.train.env)
        for role, (policy, pool) in pools.items():
            names_ = pool.names()
            for member in chosen(names_, members):
                params = pool.member_params(names_.index(member))
                for dyn, strength in (("nominal", 0.0), ("randomized", 1.0)):
                    for row in versus_all(
                        env, policy, params, opponents_of(other(role)), episodes, seed, strength
                    ):
                        rows.append(
                            {"run": run, "member": member, "role": role, "dynamics": dyn, **row}
                        )
    base = []
    for pursuer in [resolve(n) for n in names("pursuer")] + list(EXTERNAL_PURSUERS):
        for dyn, strength in (("nominal", 0.0), ("randomized", 1.0)):
            for row in versus_all(
                env, pursuer, None, opponents_of("evader"), episodes, seed, strength
            ):
                base.append({"member": pursuer.label, "role": "pursuer", "dynamics": dyn, **row})
    return {"episodes": episodes, "seed": seed, "rows": rows, "scripted_pursuers": base}


def markdown(result: dict) -> str:
    """One table per dynamics: rows policy (learned pursuers, the scripted pursuers, learned
    evaders), columns the opponents of its role."""
    out = []
    for dyn in ("nominal", "randomized"):
        for role in ("pursuer", "evader"):
            rows = [r for r in result["rows"] if r["dynamics"] == dyn and r["role"] == role]
            if role == "pursuer":
                rows += [r for r in result["scripted_pursuers"] if r["dynamics"] == dyn]
            if not rows:
                continue
            cols = list(dict.fromkeys(r["opponent"] for r in rows))
            out.append(
                f"**{role}s, {dyn} dynamics** ({result['episodes']} episodes per cell; "
                "pursuer in-FOV ± 95 % CI; P / E: out of bounds)\n"
            )
            out.append("| policy | " + " | ".join(c.replace("scripted:", "") for c in cols) + " |")
            out.append("| --- |" + " ---: |" * len(cols))
            for who in dict.fromkeys((r.get("run", ""), r["member"]) for r in rows):
                cells = {r["opponent"]: r for r in rows if (r.get("run", ""), r["member"]) == who}
                label = f"{Path(who[0]).name}:{who[1]}" if who[0] else who[1]
                fmt = lambda r: (
                    f"{r['in_fov_rate']:.2f} ± {r['in_fov_ci95']:.2f}<br>"
                    f"P {100 * r['pursuer_oob']:.0f} / E {100 * r['evader_oob']:.0f} %"
                )
                out.append(f"| {label} | " + " | ".join(fmt(cells[c]) for c in cols) + " |")
            out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="league run directories")
    ap.add_argument("--episodes", type=int, default=64, help="episodes per (policy, opponent)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--out", help="also write the markdown tables here")
    ap.add_argument(
        "--members",
        nargs="+",
        choices=MEMBERS,
        default=list(MEMBERS),
        help="which policies of each run play (default both; `final` alone skips warm-ups "
        "that several runs share)",
    )
    args = ap.parse_args(argv)
    if args.episodes < 2:
        ap.error("--episodes must be at least 2 (a confidence interval needs two)")
    for r in args.runs:
        if not Path(r, "league.yaml").exists():
            ap.error(f"{r}: not a league run (no league.yaml)")
    result = evaluate(args.runs, args.episodes, args.seed, tuple(args.members))
    text = markdown(result)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(json.dumps(result) if args.json else text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
