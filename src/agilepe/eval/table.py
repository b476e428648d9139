"""Summaries of matches: one row per (pursuer, evader) pair, and the scripted league table."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import numpy as np

from agilepe.env.pursuit_evasion import PursuitEvasion
from agilepe.eval.match import play
from agilepe.eval.stats import mean_ci, wilson
from agilepe.policies.scripted import names, resolve


def summarize(result: dict[str, np.ndarray], control_dt: float) -> dict[str, float]:
    """Mean in-FOV rate with its 95 % CI, capture / out-of-bounds rates (Wilson), and means;
    episode lengths (in steps) become seconds with `control_dt`."""
    n = int(result["in_fov_rate"].shape[0])
    fov, fov_ci = mean_ci(result["in_fov_rate"])
    row = {"episodes": n, "in_fov_rate": fov, "in_fov_ci95": fov_ci}
    for k in ("capture", "out_of_bounds", "pursuer_oob", "evader_oob"):
        rate, lo, hi = wilson(int(np.sum(result[k])), n)
        row.update({k: rate, f"{k}_ci95": (lo, hi)})
    row["mean_distance"] = float(np.mean(result["mean_distance"]))
    row["smoothness"] = float(np.mean(result["smoothness"]))
    for role in ("pursuer", "evader"):  # mean ‖Δa‖ per step of each role's commands
        row[f"{role}_du"] = float(np.mean(result[f"{role}_du"]))
    row["mean_length_s"] = float(np.mean(result["length"]) * control_dt)
    return row


def scripted_table(
    env: PursuitEvasion,
    episodes: int = 256,
    seed: int = 0,
    pursuers: Sequence[str] | None = None,
    evaders: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    randomization: float = 0.0,
) -> list[dict]:
    """Every scripted pursuer against every scripted evader, `episodes` episodes each.

    All pairs play the same `episodes` initial conditions (the same reset key), so rows differ
    only by the policies; `randomization` is the domain-randomization strength. Returns one summary row per pair, with "pursuer" and "evader" names.
    """
    pursuers = list(pursuers or names("pursuer"))
    evaders = list(evaders or names("evader"))
    params = env.default_params().replace(randomization=np.float32(randomization))
    rows = []
    for p in pursuers:
        for e in evaders:
            if progress:
                progress(f"{p} vs {e}")
            r = play(
                env, resolve(p), resolve(e), jax.random.PRNGKey(seed), episodes, env_params=params
            )
            rows.append({"pursuer": p, "evader": e, **summarize(r, env.cfg.sim.control_dt)})
    return rows


def markdown(rows: list[dict]) -> str:
    """The table as Markdown: in-FOV rate ± CI matrix, then capture and out-of-bounds rates."""
    ps = list(dict.fromkeys(r["pursuer"] for r in rows))
    es = list(dict.fromkeys(r["evader"] for r in rows))
    get = {(r["pursuer"], r["evader"]): r for r in rows}
    short = lambda s: s.removeprefix("scripted:")
    lines = [
        "In-FOV rate of the pursuer (mean ± 95 % CI); capture % / out-of-bounds %:",
        "",
        "| pursuer \\ evader | " + " | ".join(short(e) for e in es) + " |",
        "| --- |" + " ---: |" * len(es),
    ]
    for p in ps:
        cells = []
        for e in es:
            r = get[(p, e)]
            cells.append(
                f"{r['in_fov_rate']:.3f} ± {r['in_fov_ci95']:.3f}<br>"
                f"{100 * r['capture']:.0f} / {100 * r['out_of_bounds']:.0f}"
            )
        lines.append(f"| {short(p)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
