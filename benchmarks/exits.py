"""Why learned drones leave the arena: every exit of a league's policies, measured.

    python benchmarks/exits.py RUN [--member refined] [--episodes 128] [--json] [--png FILE]
    python benchmarks/exits.py RUN --external   # also the outside opponents of generalization.py

The chosen member of each role (default: the finals, `refined` if present, else the last
round) plays each scripted opponent of the other role for `--episodes` recorded episodes at
nominal dynamics. For every episode that ends with a drone outside the arena it reports: who
left, when (s), through which face, the speed, the speed toward that face and the tilt at the
last recorded step, the speed toward the face 0.25 s earlier (did it brake?), the distance to
the face 0.5 s earlier, and whether the opponent was inside the leaving drone's nominal cone.
The figure shows the exits on the arena's top and side views, coloured by speed, and the
histogram of exit times.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np
from generalization import EXTERNAL_EVADERS, EXTERNAL_PURSUERS  # its sibling in benchmarks/

from agilepe.env import PursuitEvasion, other
from agilepe.env.observation import body_axes
from agilepe.eval.match import play
from agilepe.league.run import load_pools
from agilepe.policies import names, resolve
from agilepe.policies.pool import newest_main


def exits_of(env: PursuitEvasion, result: dict, label: str, opponent: str) -> list[dict]:
    """One record per drone that left the arena in the recorded episodes of a match."""
    t = result["trajectory"]
    sx, sy, sz = env.cfg.arena
    lo, hi = np.array([-sx / 2, -sy / 2, 0.0]), np.array([sx / 2, sy / 2, sz])
    dt = env.cfg.sim.control_dt
    n = env.num_pursuers
    cos_fov = np.cos(np.radians(env.cfg.fov_half_angle))
    out = []
    for e, length in enumerate(t["lengths"]):
        last = int(length) - 1
        for role, agents, flag in (
            ("pursuer", range(n), "pursuer_oob"),
            ("evader", range(n, env.num_agents), "evader_oob"),
        ):
            if not result[flag][e]:
                continue
            for a in agents:
                p, v = t["pos"][e, last, a], t["vel"][e, last, a]
                gaps = np.concatenate([p - lo, hi - p])  # x-, y-, z-, x+, y+, z+
                face = int(np.argmin(gaps))
                if gaps[face] > env.cfg.drone_radius + 0.05:
                    continue  # this agent of the team did not leave
                normal = np.zeros(3)
                normal[face % 3] = -1.0 if face < 3 else 1.0
                bx, bz = np.asarray(body_axes(t["quat"][e, last, a])).reshape(2, 3)
                earlier = lambda s, last=last: max(last - round(s / dt), 0)
                opp = [b for b in range(env.num_agents) if (b < n) != (a < n)]
                rel = t["pos"][e, last, opp[0]] - p
                cos_off = float(np.dot(bx, rel) / max(np.linalg.norm(rel), 1e-6))
                seen = bool(cos_off >= cos_fov)
                ahead = bx[:2] / max(float(np.linalg.norm(bx[:2])), 1e-6)
                p05 = t["pos"][e, earlier(0.5), a]
                gap05 = np.concatenate([p05 - lo, hi - p05])[face]
                out.append(
                    {
                        "policy": label,
                        "role": role,
                        "opponent": opponent,
                        "time_s": round(length * dt, 3),
                        "face": ["x-", "y-", "floor", "x+", "y+", "ceiling"][face],
                        "speed": float(np.linalg.norm(v)),
                        "speed_to_face": float(v @ normal),
                        "speed_to_face_0.25s_before": float(t["vel"][e, earlier(0.25), a] @ normal),
                        "distance_0.5s_before": float(gap05),
                        "tilt_deg": float(np.degrees(np.arccos(np.clip(bz[2], -1, 1)))),
                        "opponent_in_cone": seen,
                        "opponent_off_axis_deg": float(
                            np.degrees(np.arccos(np.clip(cos_off, -1, 1)))
                        ),
                        "backing_speed": float(-(v[:2] @ ahead)),
                        "face_behind": bool(face % 3 != 2 and ahead @ normal[:2] < 0.0),
                        "position": p.tolist(),
                    }
                )
    return out


def opponents(role: str, external: bool) -> list:
    """The scripts of `role` (resolved), then its outside opponents (`external`)."""
    out = [resolve(spec) for spec in names(role)]
    if external:
        out += list(EXTERNAL_EVADERS if role == "evader" else EXTERNAL_PURSUERS)
    return out


def collect(
    run: str, member: str | None, episodes: int, seed: int, external: bool = False
) -> tuple[PursuitEvasion, list[dict], int]:
    """(env, exits, episodes played) of a league's chosen members against every script (and
    the outside opponents, `external`)."""
    cfg, pools = load_pools(run)
    env = PursuitEvasion(cfg.train.env)
    params = env.default_params().replace(randomization=np.float32(0.0))
    rows, played = [], 0
    for role, (policy, pool) in pools.items():
        have = pool.names()
        pick = member or newest_main(have)  # "refined" when the league refined its finals
        if pick not in have:
            raise SystemExit(f"error: {run} has no member {pick!r} (members: {', '.join(have)})")
        mine = pool.member_params(have.index(pick))
        for opp in opponents(other(role), external):
            p, e = (policy, opp) if role == "pursuer" else (opp, policy)
            kw = {"pursuer_params": mine} if role == "pursuer" else {"evader_params": mine}
            r = play(
                env,
                p,
                e,
                jax.random.PRNGKey(seed),
                episodes,
                env_params=params,
                record=episodes,
                **kw,
            )
            rows += exits_of(env, r, f"{role}:{pick}", opp.label)
            played += episodes
    return env, rows, played


def summary(rows: list[dict], played: int) -> str:
    """Markdown: exits per policy and opponent, then the medians of each measured quantity."""
    lines = [f"{len(rows)} exits in {played} episodes"]
    for policy in sorted({r["policy"] for r in rows}):
        mine = [r for r in rows if r["policy"] == policy]
        faces = {
            f: sum(r["face"] == f for r in mine)
            for f in ("x-", "x+", "y-", "y+", "floor", "ceiling")
        }
        med = lambda k, mine=mine: float(np.median([r[k] for r in mine]))
        lines += [
            "",
            f"**{policy}**: {len(mine)} exits; by opponent "
            + ", ".join(
                f"{o.removeprefix('scripted:')} {sum(r['opponent'] == o for r in mine)}"
                for o in sorted({r["opponent"] for r in mine})
            ),
            "- faces: " + ", ".join(f"{f} {c}" for f, c in faces.items() if c),
            f"- median time {med('time_s'):.2f} s, speed {med('speed'):.1f} m/s "
            f"({med('speed_to_face'):.1f} toward the face; {med('speed_to_face_0.25s_before'):.1f} "
            f"0.25 s before), tilt {med('tilt_deg'):.0f}°, {med('distance_0.5s_before'):.2f} m from "
            "the face 0.5 s before",
            f"- opponent in the leaving drone's cone at the exit: "
            f"{100 * np.mean([r['opponent_in_cone'] for r in mine]):.0f} % (median "
            f"{med('opponent_off_axis_deg'):.0f}° off its axis)",
            f"- the face behind the drone (a wall more than 90° from its heading): "
            f"{100 * np.mean([r['face_behind'] for r in mine]):.0f} %; median speed backwards "
            f"{med('backing_speed'):.2f} m/s",
        ]
    return "\n".join(lines)


def figure(env: PursuitEvasion, rows: list[dict], path: Path) -> Path:
    """Top and side views of the exits coloured by speed, and the exit-time histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sx, sy, sz = env.cfg.arena
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    pos = np.array([r["position"] for r in rows]).reshape(-1, 3)
    speed = np.array([r["speed"] for r in rows])
    marker = {"pursuer": "o", "evader": "^"}
    for role in ("pursuer", "evader"):
        m = np.array([r["role"] == role for r in rows], bool)
        if not m.any():
            continue
        kw = {
            "c": speed[m],
            "cmap": "plasma",
            "vmin": 0,
            "vmax": max(speed.max(), 1),
            "marker": marker[role],
            "label": role,
        }
        sc = axes[0].scatter(pos[m, 0], pos[m, 1], **kw)
        axes[1].scatter(pos[m, 0], pos[m, 2], **kw)
        axes[2].hist(
            [r["time_s"] for r in rows if r["role"] == role], bins=20, alpha=0.6, label=role
        )
    for ax, (w, h, ylab) in zip(axes[:2], ((sx, sy, "y (m)"), (sx, sz, "z (m)"))):
        ax.add_patch(
            plt.Rectangle((-w / 2, 0 if ylab == "z (m)" else -h / 2), w, h, fill=False, lw=1.5)
        )
        ax.set_xlabel("x (m)")
        ax.set_ylabel(ylab)
        ax.set_aspect("equal")
        ax.legend(fontsize=8)
    axes[0].set_title("exits, top view (colour: speed m/s)")
    axes[1].set_title("exits, side view")
    axes[2].set_title("when: episode time of the exit")
    axes[2].set_xlabel("s")
    axes[2].legend(fontsize=8)
    if rows:
        fig.colorbar(sc, ax=axes[1], label="speed (m/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="league run directory")
    ap.add_argument("--member", help="pool member of both roles (default: the finals)")
    ap.add_argument("--episodes", type=int, default=128, help="recorded episodes per opponent")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print every exit as JSON")
    ap.add_argument("--png", help="write the figure here")
    ap.add_argument(
        "--external", action="store_true", help="also the outside opponents (generalization.py)"
    )
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if not Path(args.run, "league.yaml").exists():
        ap.error(f"{args.run}: not a league run (no league.yaml)")
    env, rows, played = collect(args.run, args.member, args.episodes, args.seed, args.external)
    if args.png:
        figure(env, rows, Path(args.png))
    print(json.dumps({"episodes": played, "exits": rows}) if args.json else summary(rows, played))
    return 0


if __name__ == "__main__":
    sys.exit(main())
