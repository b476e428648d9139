"""The paper's emergent behaviours as rules over measured behaviour metrics: present or not.

Each :class:`Tactic` names the paper's behaviour, whose it is (pursuer or evader), the pairing
of the paper's case study, and a rule over a match's :func:`agilepe.eval.behaviour.summarize`
numbers. The thresholds were fixed before any policy was measured with them: they say what
the words of the paper would have to mean in numbers, not what a policy happens to do.

Not measured: baiting and counter-pursuit (the paper names them but shows no trajectory from
which a definition could be taken).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

REAR_FRACTION = 0.10
"""Dash-and-flank: least share of the episode the evader spends in the rear hemisphere."""
DASH_RATIO = 1.25
"""Dash-and-flank: least median speed-up before a rear entry (dash speed / mean speed)."""
CIRCLINGS_PER_S = 0.05
"""Circling: least full turns about the pursuer per second (one per 20 s episode)."""
STANDOFF_CV = 0.25
"""Standoff: largest spread of the distance (std / mean within an episode, averaged)."""
DODGES_PER_S = 0.1
"""Rapid dodging: least dodges (stays in the cone of ≤ 0.5 s) per second."""
REVERSALS_PER_S = 0.1
"""Reversal: least reversals of the horizontal velocity per second."""
OSCILLATION_POWER = 0.25
"""Lateral oscillation: least share of the lateral-velocity power at its spectral peak."""
OSCILLATION_HZ = 0.5
"""Lateral oscillation: least peak frequency (Hz) for a *rapid* left-right motion."""
BASELINE = "scripted:pn"
"""The standoff rule's reference: this scripted pursuer against the same evader."""


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %" if math.isfinite(x) else "–"


def _num(x: float, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "–"


def _ge(x: float, limit: float) -> bool:
    return math.isfinite(x) and x >= limit


def _dash(s: dict, base: dict | None) -> tuple[bool, str]:
    ok = _ge(s["rear_fraction"], REAR_FRACTION) and _ge(s["dash_ratio"], DASH_RATIO)
    text = (
        f"rear hemisphere {_pct(s['rear_fraction'])} of the time (≥ {_pct(REAR_FRACTION)}), "
        f"dash {_num(s['dash_ratio'])}× its mean speed (≥ {DASH_RATIO:g}×) over "
        f"{s['rear_entries_per_s'] * 60:.1f} entries/min, then {_num(s['wait_ratio'])}× the dash "
        "speed behind"
    )
    return ok, text


def _circling(s: dict, base: dict | None) -> tuple[bool, str]:
    ok = _ge(s["circlings_per_s"], CIRCLINGS_PER_S)
    return ok, (
        f"{_num(s['circlings_per_s'], 3)} full turns about the pursuer per second "
        f"(≥ {CIRCLINGS_PER_S:g})"
    )


def _standoff(s: dict, base: dict | None) -> tuple[bool, str]:
    steady = math.isfinite(s["distance_cv"]) and s["distance_cv"] <= STANDOFF_CV
    text = (
        f"distance {_num(s['distance_mean'])} ± {_num(s['distance_std'])} m, spread "
        f"{_num(s['distance_cv'])} (≤ {STANDOFF_CV:g}), LOS rate {_num(s['los_rate'])} rad/s"
    )
    if base is None:
        return steady, text + f" (no {BASELINE} reference)"
    lower = s["los_rate"] <= base["los_rate"]
    return steady and lower, text + f" (≤ {BASELINE}'s {_num(base['los_rate'])} rad/s)"


def _dodging(s: dict, base: dict | None) -> tuple[bool, str]:
    ok = _ge(s["dodges_per_s"], DODGES_PER_S)
    return ok, (
        f"{_num(s['dodges_per_s'], 3)} dodges/s (≥ {DODGES_PER_S:g}) of "
        f"{_num(s['cone_entries_per_s'], 3)} cone entries/s"
    )


def _reversal(s: dict, base: dict | None) -> tuple[bool, str]:
    ok = _ge(s["reversals_per_s"], REVERSALS_PER_S)
    return ok, f"{_num(s['reversals_per_s'], 3)} reversals/s (≥ {REVERSALS_PER_S:g})"


def _oscillation(s: dict, base: dict | None) -> tuple[bool, str]:
    ok = _ge(s["oscillation_power"], OSCILLATION_POWER) and _ge(s["oscillation_hz"], OSCILLATION_HZ)
    return ok, (
        f"lateral velocity peak at {_num(s['oscillation_hz'])} Hz (≥ {OSCILLATION_HZ:g}) with "
        f"{_pct(s['oscillation_power'])} of its power (≥ {_pct(OSCILLATION_POWER)})"
    )


@dataclass(frozen=True)
class Tactic:
    """One of the paper's behaviours, the pairing it was shown in, and the rule that finds it."""

    name: str
    role: str
    """Whose behaviour it is: "pursuer" or "evader" (the learned side of a pairing)."""
    opponent: str
    """The paper's opponent: a scripted policy name, or "learned"."""
    rule: str
    test: Callable[[dict, dict | None], tuple[bool, str]]
    """(summary, baseline summary or None) → (appears, the numbers behind it)."""


TACTICS = (
    Tactic(
        "dash-and-flank",
        "evader",
        "scripted:tracker",
        f"rear-hemisphere share ≥ {_pct(REAR_FRACTION)} and median dash ≥ {DASH_RATIO:g}× the "
        "evader's mean speed in the 0.5 s before entering it",
        _dash,
    ),
    Tactic(
        "circling",
        "evader",
        "scripted:tracker",
        f"≥ {CIRCLINGS_PER_S:g} full turns/s of the line of sight's azimuth (one per 20 s)",
        _circling,
    ),
    Tactic(
        "standoff distance",
        "pursuer",
        "scripted:spin",
        f"distance spread (std/mean) ≤ {STANDOFF_CV:g} and mean LOS rate no higher than "
        f"{BASELINE}'s against the same evader",
        _standoff,
    ),
    Tactic(
        "rapid dodging",
        "evader",
        "learned",
        f"≥ {DODGES_PER_S:g} dodges/s (in the cone for ≤ 0.5 s, then out)",
        _dodging,
    ),
    Tactic(
        "reversal",
        "evader",
        "learned",
        f"≥ {REVERSALS_PER_S:g} reversals/s (horizontal velocity turned ≥ 120° within 0.5 s)",
        _reversal,
    ),
    Tactic(
        "lateral oscillation",
        "evader",
        "learned",
        f"lateral-velocity spectral peak ≥ {OSCILLATION_HZ:g} Hz holding ≥ "
        f"{_pct(OSCILLATION_POWER)} of its power",
        _oscillation,
    ),
)
"""The paper's behaviours, in the order of its results section."""


def verdicts(rows: list[dict]) -> list[dict]:
    """Every tactic against every measured pairing whose `role` side is learned.

    `rows` are pairings {"pursuer", "evader", "summary"} with "learned" or a scripted name on
    each side. Returns per tactic: name, role, rule, the paper's pairing, and "pairings":
    {opponent, appears, numbers} for each, the paper's pairing first when it was measured.
    """
    by_pair = {(r["pursuer"], r["evader"]): r["summary"] for r in rows}
    out = []
    for t in TACTICS:
        other = "evader" if t.role == "pursuer" else "pursuer"
        found = []
        for r in rows:
            if r[t.role] != "learned":
                continue
            opponent = r[other]
            base = by_pair.get((BASELINE, opponent)) if t.role == "pursuer" else None
            appears, numbers = t.test(r["summary"], base)
            found.append({"opponent": opponent, "appears": appears, "numbers": numbers})
        found.sort(key=lambda f: f["opponent"] != t.opponent)
        paper = f"learned {t.role} vs {t.opponent}"
        out.append(
            {"name": t.name, "role": t.role, "rule": t.rule, "paper": paper, "pairings": found}
        )
    return out
