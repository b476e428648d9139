"""Case studies: a run's final policies against every scripted opponent and each other,
recorded, measured (:mod:`agilepe.eval.behaviour`) and judged (:mod:`agilepe.eval.tactics`).

    sides, env = final_policies("runs/demo")          # a league, or a train run
    rows = measure(env, sides, pairings(sides), episodes=32, seed=0)
    cases = case_episodes(rows, env)                  # the paper's three pairings, one episode each

Every pairing plays the same initial conditions (one PRNG key), so they compare episode by
episode. The case-study episode of a pairing is picked by a rule, never by hand: the median
episode by in-FOV rate (:func:`agilepe.eval.behaviour.median_episode`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from agilepe.cli_support import run_kind
from agilepe.config import ConfigError
from agilepe.env import PursuitEvasion
from agilepe.eval import behaviour as B
from agilepe.eval.match import play
from agilepe.eval.tactics import BASELINE
from agilepe.policies import Policy, resolve
from agilepe.policies.scripted import names

LEARNED = "learned"
"""A pairing's side that is the run's own final policy of that role."""
CASES = (
    (("scripted:tracker", LEARNED), "learned evader vs scripted:tracker"),
    ((LEARNED, "scripted:spin"), "learned pursuer vs scripted:spin"),
    ((LEARNED, LEARNED), "learned pursuer vs learned evader"),
)
"""The paper's case-study pairings (pursuer, evader), with their titles."""


@dataclass(frozen=True)
class Side:
    """A final policy of a run: what plays, with which weights, under which name."""

    policy: Policy
    params: Any
    label: str


def final_policies(path: str | Path, flag: str = "RUN") -> tuple[dict[str, Side], PursuitEvasion]:
    """({role: Side} of each learned role, the env they were trained in) of a train run (its
    latest checkpoint) or a league (its newest members); a ConfigError names `flag` otherwise."""
    from agilepe.rl.run import load_spec

    path = Path(path)
    if not path.is_dir():
        what = "no such directory" if not path.exists() else "a file, not a run directory"
        raise ConfigError(f"{flag} {path}: {what} (expected a train run or a league)")
    kind = run_kind(path)
    if kind is None:
        raise ConfigError(f"{flag} {path}: neither a train run (config.yaml) nor a league")
    sides, cfg = {}, None
    for role in ("pursuer", "evader"):
        try:
            policy, params, cfg_role = load_spec(str(path), role, deterministic=True, flag=flag)
        except ConfigError:
            if kind == "league":
                raise
            continue  # a train run of the other role only
        sides[role] = Side(policy, params, policy.label)
        cfg = cfg_role
    if not sides:
        raise ConfigError(f"{flag} {path}: the run holds no trained policy yet")
    return sides, PursuitEvasion(cfg.env)


def pairings(
    sides: dict, pursuers: list[str] | None = None, evaders: list[str] | None = None
) -> list[tuple[str, str]]:
    """(pursuer, evader) pairs to measure: each learned role against every scripted opponent
    of the other role (`pursuers` / `evaders` restrict them; scripted names), learned vs
    learned, and the standoff rule's baseline (`tactics.BASELINE` against each evader)."""
    pursuers = names("pursuer") if pursuers is None else pursuers
    evaders = names("evader") if evaders is None else evaders
    out = []
    if "evader" in sides:
        out += [(p, LEARNED) for p in pursuers]
    if "pursuer" in sides:
        out += [(LEARNED, e) for e in evaders]
        out += [(BASELINE, e) for e in evaders]
    if len(sides) == 2:
        out.append((LEARNED, LEARNED))
        out.append((BASELINE, LEARNED))
    return list(dict.fromkeys(out))  # the baseline vs the learned evader may be there already


def _side(sides: dict, spec: str, role: str) -> tuple[Policy, Any]:
    if spec == LEARNED:
        return sides[role].policy, sides[role].params
    return resolve(spec), None


def play_pairing(
    env: PursuitEvasion,
    sides: dict,
    pair: tuple[str, str],
    episodes: int,
    seed: int,
    randomization: float = 0.0,
) -> dict:
    """The recorded match of one (pursuer, evader) pair, every episode recorded."""
    pursuer, p_params = _side(sides, pair[0], "pursuer")
    evader, e_params = _side(sides, pair[1], "evader")
    params = env.default_params().replace(randomization=np.float32(randomization))
    return play(
        env,
        pursuer,
        evader,
        jax.random.PRNGKey(seed),
        episodes,
        pursuer_params=p_params,
        evader_params=e_params,
        env_params=params,
        record=episodes,
    )


def measure(
    env: PursuitEvasion,
    sides: dict,
    pairs: list[tuple[str, str]],
    episodes: int,
    seed: int = 0,
    randomization: float = 0.0,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """One row per pair: {"pursuer", "evader", "result" (the recorded match), "behaviour"
    (:func:`~agilepe.eval.behaviour.match_behaviour`), "summary" (its summary)}."""
    rows = []
    for pair in pairs:
        if progress is not None:
            progress(f"{pair[0]} vs {pair[1]}")
        result = play_pairing(env, sides, pair, episodes, seed, randomization)
        rows.append(measured(pair, result, env))
    return rows


def measured(pair: tuple[str, str], result: dict, env: PursuitEvasion) -> dict:
    """The row :func:`measure` makes of a pair's recorded match (one played elsewhere)."""
    behaviour = B.match_behaviour(result, env)
    return {
        "pursuer": pair[0],
        "evader": pair[1],
        "result": result,
        "behaviour": behaviour,
        "summary": behaviour["summary"],
    }


def case_episodes(rows: list[dict], env: PursuitEvasion) -> list[dict]:
    """The case-study episode of each of the paper's pairings (`CASES`) among `rows`: its
    median episode by in-FOV rate, as {title, subtitle, episode, pos, vel, quat, visible,
    obstacles, in_fov_rate, summary} (arrays cut to the episode's length), what
    :func:`agilepe.viz.casestudy.casestudy_figure` draws."""
    by_pair = {(r["pursuer"], r["evader"]): r for r in rows}
    out = []
    for pair, title in CASES:
        row = by_pair.get(pair)
        if row is None:
            continue
        res = row["result"]
        e = B.median_episode(res["in_fov_rate"])
        traj = res["trajectory"]
        n = int(traj["lengths"][e])
        out.append(
            {
                "title": title,
                "subtitle": f"episode {e} (median in-FOV {res['in_fov_rate'][e]:.2f}), top view",
                "episode": e,
                **{k: np.asarray(traj[k][e, :n]) for k in ("pos", "vel", "quat")},
                "visible": row["behaviour"]["visible"][e],
                "obstacles": np.asarray(traj["obstacles"][e]),
                "in_fov_rate": float(res["in_fov_rate"][e]),
                "summary": row["behaviour"]["episodes"][e],
                "num_pursuers": env.num_pursuers,
            }
        )
    return out
