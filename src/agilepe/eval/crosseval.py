"""Cross-evaluation: every archived pursuer against every archived evader, plus the scripts.

The learned block (P pursuers × E evaders × `episodes`) is one batched, jitted match: each
arena gathers its own pursuer and evader member from the stacked pools. The scripted pursuer
(an extra last row) and the scripted evader (an extra last column) play their own batched
matches on the same initial conditions. The meta-game over the learned block is solved as a
zero-sum game (pursuer maximizes the in-FOV rate).
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh

from agilepe.env import PursuitEvasion
from agilepe.eval.match import play
from agilepe.eval.nash import solve_zero_sum
from agilepe.policies.base import Policy
from agilepe.policies.pool import PoolOpponent
from agilepe.policies.scripted import resolve


def _mean_by(values: np.ndarray, groups: np.ndarray, n: int) -> np.ndarray:
    return np.bincount(groups, weights=values, minlength=n) / np.maximum(
        np.bincount(groups, minlength=n), 1
    )


def payoff_matrix(
    env: PursuitEvasion,
    pools: dict,
    episodes: int,
    seed: int = 0,
    scripted_pursuer: str | None = "scripted:pn",
    scripted_evader: str | None = "scripted:flee",
    randomization: float = 0.0,
    mesh: Mesh | None = None,
) -> dict:
    """In-FOV rates (rows pursuers, columns evaders), labels, and the learned block's Nash.

    `pools` maps role → (LearnedPolicy, Pool). Deterministic actions, nominal FOV. A `mesh`
    splits each batched match's episodes over its devices (`eval.match.play`).
    """
    (p_pol, p_pool), (e_pol, e_pool) = pools["pursuer"], pools["evader"]
    p_opp = PoolOpponent(replace(p_pol, deterministic=True))
    e_opp = PoolOpponent(replace(e_pol, deterministic=True))
    P, E = p_pool.size, e_pool.size
    params = env.default_params().replace(randomization=np.float32(randomization))
    key = jax.random.PRNGKey(seed)
    # Arena a plays pursuer a // (E·episodes) against evader (a // episodes) % E; episode k of
    # every pair starts from the same initial conditions (those of a plain k-episode match).
    pi = np.repeat(np.arange(P), E * episodes)
    ei = np.tile(np.repeat(np.arange(E), episodes), P)
    r = play(
        env,
        p_opp,
        e_opp,
        key,
        P * E * episodes,
        pursuer_params={"pool": p_pool.params, "index": pi},
        evader_params={"pool": e_pool.params, "index": ei},
        env_params=params,
        ic_period=episodes,
        mesh=mesh,
    )
    block = _mean_by(r["in_fov_rate"], pi * E + ei, P * E).reshape(P, E)
    left = {
        role: _mean_by(r[f"{role}_oob"].astype(np.float64), pi * E + ei, P * E).reshape(P, E)
        for role in ("pursuer", "evader")
    }
    rows = [m["name"] for m in p_pool.members()]
    cols = [m["name"] for m in e_pool.members()]
    matrix = np.full(
        (P + (scripted_pursuer is not None), E + (scripted_evader is not None)), np.nan
    )
    matrix[:P, :E] = block
    # The scripted column and row: one match per member on the same key, so a scripted
    # opponent's own randomness (drawn per arena) matches a plain pair-by-pair evaluation.
    if scripted_evader is not None:
        for i in range(P):
            r = play(
                env,
                p_opp,
                resolve(scripted_evader),
                key,
                episodes,
                env_params=params,
                pursuer_params={"pool": p_pool.params, "index": np.full(episodes, i)},
                mesh=mesh,
            )
            matrix[i, E] = float(np.mean(r["in_fov_rate"]))
        cols.append(scripted_evader)
    if scripted_pursuer is not None:
        for j in range(E):
            r = play(
                env,
                resolve(scripted_pursuer),
                e_opp,
                key,
                episodes,
                env_params=params,
                evader_params={"pool": e_pool.params, "index": np.full(episodes, j)},
                mesh=mesh,
            )
            matrix[P, j] = float(np.mean(r["in_fov_rate"]))
        rows.append(scripted_pursuer)
    if scripted_pursuer is not None and scripted_evader is not None:
        r = play(
            env,
            resolve(scripted_pursuer),
            resolve(scripted_evader),
            key,
            episodes,
            env_params=params,
            mesh=mesh,
        )
        matrix[P, E] = float(np.mean(r["in_fov_rate"]))
    nash = solve_zero_sum(block)
    return {
        "rows": rows,
        "cols": cols,
        "matrix": matrix.tolist(),
        "episodes": episodes,
        "left": {role: m.tolist() for role, m in left.items()},
        "nash": {
            "value": nash.value,
            "pursuer_strategy": nash.row_strategy.tolist(),
            "evader_strategy": nash.col_strategy.tolist(),
            "pursuer_support": [rows[i] for i in nash.row_support],
            "evader_support": [cols[i] for i in nash.col_support],
        },
    }


LEAVER_SHARE = 0.25
"""Share of its cross-evaluation episodes above which a member counts as one that leaves."""


def leavers(result: dict, share: float = LEAVER_SHARE) -> list[tuple[str, str, float]]:
    """(role, member, share) of every learned member that left the arena in more than `share`
    of its episodes of the learned block: a member that ends its episodes by leaving is scored
    as lost, so it is no opponent, whatever its payoff says."""
    out = []
    for role, names, axis in (("pursuer", result["rows"], 1), ("evader", result["cols"], 0)):
        rates = np.asarray(result["left"][role]).mean(axis=axis)
        out += [(role, names[i], float(x)) for i, x in enumerate(rates) if x > share]
    return out


def leavers_line(result: dict) -> str | None:
    """One line naming the members that mostly leave the arena, or None when none does."""
    found = leavers(result)
    if not found:
        return None
    named = ", ".join(f"{role} {name} ({100 * x:.0f} %)" for role, name, x in found)
    return (
        f"members that left the arena in over {100 * LEAVER_SHARE:.0f} % of their episodes "
        f"(scored as lost, so no test of the other side): {named}"
    )


def versus_pool(
    env: PursuitEvasion,
    policy: Policy,
    params,
    opponents: Policy,
    pool_params,
    members: int,
    episodes: int,
    seed: int = 0,
    randomization: float = 0.0,
    mesh: Mesh | None = None,
) -> np.ndarray:
    """The pursuer's in-FOV rate (members, episodes) of `policy` (with `params`) against each
    of the first `members` members of a stacked pool of the other role.

    The arenas and initial conditions are those of :func:`payoff_matrix` with the same
    `episodes` and `seed`: episode k of every member starts from the same state.
    """
    idx = np.repeat(np.arange(members), episodes)
    pooled = {"pool": pool_params, "index": idx}
    first = policy.role == "pursuer"
    pursuer, evader = (policy, opponents) if first else (opponents, policy)
    p_params, e_params = (params, pooled) if first else (pooled, params)
    r = play(
        env,
        pursuer,
        evader,
        jax.random.PRNGKey(seed),
        members * episodes,
        pursuer_params=p_params,
        evader_params=e_params,
        env_params=env.default_params().replace(randomization=np.float32(randomization)),
        ic_period=episodes,
        mesh=mesh,
    )
    return r["in_fov_rate"].reshape(members, episodes)


def write_outputs(result: dict, out_dir: str | Path, title: str) -> list[Path]:
    """payoff.json, payoff.csv and payoff.png (heatmap) in `out_dir`."""
    from agilepe.viz.replay import plot_payoff

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "payoff.json", out / "payoff.csv", out / "payoff.png"]
    paths[0].write_text(json.dumps(result, indent=2))
    with open(paths[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["pursuer \\ evader", *result["cols"]])
        for name, row in zip(result["rows"], result["matrix"]):
            w.writerow([name, *(f"{x:.4f}" for x in row)])
    plot_payoff(paths[2], np.asarray(result["matrix"]), result["rows"], result["cols"], title)
    return paths


def payoff_of_policies(
    env: PursuitEvasion,
    pursuers: list[tuple[str, object, object]],
    evaders: list[tuple[str, object, object]],
    episodes: int,
    seed: int = 0,
    randomization: float = 0.0,
) -> dict:
    """Payoff matrix of any policies, (label, policy, params) each, one match per pair.

    Every pair plays the same `episodes` initial conditions (the key of `seed`), exactly as
    the scripted league table does, so scripted members reproduce its numbers.
    """
    params = env.default_params().replace(randomization=np.float32(randomization))
    key = jax.random.PRNGKey(seed)
    matrix = np.zeros((len(pursuers), len(evaders)))
    for i, (_, p, pp) in enumerate(pursuers):
        for j, (_, e, ep) in enumerate(evaders):
            r = play(
                env, p, e, key, episodes, pursuer_params=pp, evader_params=ep, env_params=params
            )
            matrix[i, j] = float(np.mean(r["in_fov_rate"]))
    return {
        "rows": [x[0] for x in pursuers],
        "cols": [x[0] for x in evaders],
        "matrix": matrix.tolist(),
        "episodes": episodes,
    }
