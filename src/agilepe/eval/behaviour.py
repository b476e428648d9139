"""Behaviour metrics of recorded matches: what a pursuer and an evader *do*, as numbers.

Every metric is a pure NumPy function of one episode's trajectory (one pursuer, one evader),
the arrays a `play(..., record=k)` result holds: positions and velocities (T, 3) in the world
frame (ENU, z up), attitudes (T, 4) as unit quaternions (w, x, y, z) body → world, the body
frame FLU with the camera (the FOV cone's axis) along body +x, and the control step `dt`.
Step t is the state at the end of control step t. `r = p_e − p_p` is the line of sight (LOS)
from the pursuer to the evader throughout.

The metrics follow the paper's case studies (§ Emergent Behavior Analysis, § Real-World
Validation): the evader's dash into the pursuer's rear hemisphere and its wait there, the
pursuer's standoff distance and the LOS's angular rate, the evader's dodges out of the cone,
its reversals, its circling about the pursuer and its lateral oscillation across the LOS.
:mod:`agilepe.eval.tactics` turns them into the yes/no verdicts, with the rules it states.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class BehaviourConfig:
    """The time windows and thresholds inside the metric definitions (SI units)."""

    dash_window: float = 0.5
    """Seconds before a rear-hemisphere entry over which the dash speed is averaged (and
    after it, the wait speed)."""
    min_rear_spell: float = 0.25
    """A rear-hemisphere spell shorter than this (s) is no entry (the cone edge flickers)."""
    dodge_window: float = 0.5
    """A stay in the cone of at most this long (s), entered and left inside the episode,
    is a dodge."""
    reversal_window: float = 0.5
    """Seconds over which the horizontal velocity's direction must turn for a reversal."""
    reversal_angle: float = 120.0
    """Least turn (degrees) of the horizontal velocity over `reversal_window`."""
    min_speed: float = 0.3
    """Horizontal speed (m/s) below which a velocity has no direction (reversals)."""
    oscillation_band: int = 2
    """Spectral bins each side of the peak that count as the oscillation's power."""
    oscillation_min_duration: float = 4.0
    """Episodes shorter than this (s) have no oscillation frequency (NaN): too coarse a
    spectrum (a 1 s episode resolves 1 Hz)."""


DEFAULT = BehaviourConfig()


# ----- geometry ---------------------------------------------------------------------------


def body_x(quat) -> np.ndarray:
    """World direction (…, 3) of the body +x (camera) axis of quaternions (…, 4), (w, x, y, z)."""
    q = np.asarray(quat, np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1)


def in_cone(p_pos, p_quat, e_pos, half_angle: float, max_range: float) -> np.ndarray:
    """(T,) whether the evader lies in the pursuer's cone: the angle between body +x and `r`
    at most `half_angle` (radians) and `|r|` at most `max_range` (m), as the env tests it."""
    r = np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64)
    dist = np.linalg.norm(r, axis=-1)
    cos = np.sum(body_x(p_quat) * r, axis=-1) / np.maximum(dist, 1e-9)
    return (cos >= math.cos(min(half_angle, math.pi))) & (dist <= max_range)


def visibility(
    p_pos, p_quat, e_pos, half_angle: float, max_range: float, obstacles=None
) -> np.ndarray:
    """(T,) the visibility state of each step: in the cone and the sight line not blocked by
    any cylinder (`obstacles` (K, 4) rows [x, y, radius, height]; radius ≤ 0 is padding)."""
    seen = in_cone(p_pos, p_quat, e_pos, half_angle, max_range)
    if obstacles is None:
        return seen
    cyl = np.asarray(obstacles, np.float32).reshape(-1, 4)
    cyl = cyl[cyl[:, 2] > 0]
    if cyl.shape[0] == 0:
        return seen
    from agilepe.env.visibility import segment_blocked  # the env's own occlusion test

    a = np.asarray(p_pos, np.float32)
    b = np.asarray(e_pos, np.float32)
    return seen & ~np.asarray(segment_blocked(a, b, cyl))


def rear_hemisphere(p_pos, p_quat, e_pos) -> np.ndarray:
    """(T,) whether the evader is behind the pursuer: `r · x_B < 0`, x_B the pursuer's camera
    axis (more than 90° off boresight: the cone's blind half)."""
    r = np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64)
    return np.sum(body_x(p_quat) * r, axis=-1) < 0


def runs(mask) -> np.ndarray:
    """(K, 2) [start, stop) of every maximal run of True in a 1-D boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return edges.reshape(-1, 2)


def _steps(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt)))


# ----- the metrics --------------------------------------------------------------------------


def rear_entries(rear, e_vel, dt: float, cfg: BehaviourConfig = DEFAULT) -> dict[str, np.ndarray]:
    """Every entry into the rear hemisphere and the dash that precedes it.

    An entry is a run of rear steps that starts after a front step (not at step 0) and lasts
    at least `min_rear_spell`. For an entry at step s with W = `dash_window`/dt steps:
    `dash_speed` is the evader's mean speed |v_e| over steps [s − W, s) (fewer at the start),
    `dash_ratio` that speed over the evader's mean speed of the whole episode, `wait_ratio` its
    mean speed over [s, s + W) (within the spell) over the dash speed (< 1: it slowed down
    once behind), and `duration` the spell's length in seconds.
    """
    speed = np.linalg.norm(np.asarray(e_vel, np.float64), axis=-1)
    w, least = _steps(cfg.dash_window, dt), _steps(cfg.min_rear_spell, dt)
    spells = [(s, e) for s, e in runs(rear) if s > 0 and e - s >= least]
    mean_speed = max(float(speed.mean()), 1e-9) if speed.size else 1e-9
    dash = np.array([speed[max(0, s - w) : s].mean() for s, _ in spells])
    wait = np.array([speed[s : min(e, s + w)].mean() for s, e in spells])
    return {
        "dash_speed": dash,
        "dash_ratio": dash / mean_speed,
        "wait_ratio": wait / np.maximum(dash, 1e-9),
        "duration": np.array([(e - s) * dt for s, e in spells]),
    }


def los_rate(p_pos, p_vel, e_pos, e_vel) -> np.ndarray:
    """(T,) angular rate (rad/s) of the line of sight: |r × ṙ| / |r|², ṙ = v_e − v_p."""
    r = np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64)
    rdot = np.asarray(e_vel, np.float64) - np.asarray(p_vel, np.float64)
    return np.linalg.norm(np.cross(r, rdot), axis=-1) / np.maximum(np.sum(r * r, -1), 1e-12)


def dodges(visible, dt: float, cfg: BehaviourConfig = DEFAULT) -> tuple[int, int]:
    """(dodges, entries): entries are runs of visible steps that start after a hidden step;
    a dodge is an entry that ends with a hidden step inside the episode at most
    `dodge_window` seconds after it began (the evader slipped out of the cone at once)."""
    vis = np.asarray(visible, bool)
    spells = [(s, e) for s, e in runs(vis) if s > 0]
    limit = cfg.dodge_window + 1e-9
    quick = [1 for s, e in spells if e < vis.size and (e - s) * dt <= limit]
    return len(quick), len(spells)


def reversals(vel, dt: float, cfg: BehaviourConfig = DEFAULT) -> int:
    """Reversals of the horizontal velocity v_xy: the steps t at which v_xy(t) and
    v_xy(t + W) (W = `reversal_window`/dt) both exceed `min_speed` and are at least
    `reversal_angle` apart; each run of such steps is one reversal."""
    v = np.asarray(vel, np.float64)[:, :2]
    w = _steps(cfg.reversal_window, dt)
    if v.shape[0] <= w:
        return 0
    a, b = v[:-w], v[w:]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    moving = (na >= cfg.min_speed) & (nb >= cfg.min_speed)
    cos = np.sum(a * b, -1) / np.maximum(na * nb, 1e-12)
    turned = moving & (cos <= math.cos(math.radians(cfg.reversal_angle)))
    return len(runs(turned))


def circlings(p_pos, e_pos) -> int:
    """Full turns of the evader about the pursuer: the LOS azimuth atan2(r_y, r_x), unwrapped,
    counted each time it has moved a further 2π (either way) from where the last count left it
    (a swing back and forth counts nothing)."""
    r = np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64)
    phi = np.unwrap(np.arctan2(r[:, 1], r[:, 0]))
    count, ref = 0, phi[0] if phi.size else 0.0
    for x in phi:
        while abs(x - ref) >= 2 * math.pi:
            ref += math.copysign(2 * math.pi, x - ref)
            count += 1
    return count


def lateral_velocity(p_pos, e_pos, e_vel) -> np.ndarray:
    """(T,) the evader's horizontal velocity across the LOS: v_e · (ẑ × r̂_xy), positive to
    the left as the pursuer looks at it (0 where the LOS is vertical)."""
    r = np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64)
    rxy = np.linalg.norm(r[:, :2], axis=-1)
    n = np.stack([-r[:, 1], r[:, 0]], axis=-1) / np.maximum(rxy, 1e-9)[:, None]
    return np.sum(np.asarray(e_vel, np.float64)[:, :2] * n, axis=-1) * (rxy > 1e-9)


def oscillation(signal, dt: float, cfg: BehaviourConfig = DEFAULT) -> tuple[float, float]:
    """(frequency Hz, power share) of the strongest oscillation of a 1-D signal.

    The signal, mean removed, under a Hann window: its power spectrum's highest bin above 0 Hz
    gives the frequency (resolution 1/(T·dt)); the share is the power within
    `oscillation_band` bins of it over all power above 0 Hz (near 1 for a sinusoid, about
    (2·band + 1)/bins for white noise). NaN for fewer than 16 samples or a constant signal.
    """
    x = np.asarray(signal, np.float64)
    if x.size < 16:
        return math.nan, math.nan
    spectrum = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size))) ** 2
    spectrum[0] = 0.0
    total = spectrum.sum()
    if total <= 1e-18 * x.size:
        return math.nan, math.nan
    k = int(np.argmax(spectrum))
    band = spectrum[max(1, k - cfg.oscillation_band) : k + cfg.oscillation_band + 1].sum()
    return float(np.fft.rfftfreq(x.size, dt)[k]), float(band / total)


# ----- one episode, a recorded match ---------------------------------------------------------


def episode_metrics(
    p_pos,
    p_vel,
    p_quat,
    e_pos,
    e_vel,
    visible,
    dt: float,
    cfg: BehaviourConfig = DEFAULT,
) -> dict:
    """Every metric of one episode (arrays already cut to its length), as a flat dict.

    Scalars: duration_s, in_view (share of steps visible), rear_fraction, rear_time_s,
    rear_entries, distance_mean and distance_std (of |r|, m), distance_cv (std / mean),
    los_rate (mean rad/s), dodges, cone_entries, reversals, circlings, oscillation_hz and
    oscillation_power (of `lateral_velocity`; NaN below `oscillation_min_duration`); lists: dash_ratio, wait_ratio, dash_speed
    (one per rear entry).
    """
    duration = len(visible) * dt
    rear = rear_hemisphere(p_pos, p_quat, e_pos)
    entries = rear_entries(rear, e_vel, dt, cfg)
    dist = np.linalg.norm(np.asarray(e_pos, np.float64) - np.asarray(p_pos, np.float64), axis=-1)
    quick, entered = dodges(visible, dt, cfg)
    freq, power = math.nan, math.nan
    if duration >= cfg.oscillation_min_duration:
        freq, power = oscillation(lateral_velocity(p_pos, e_pos, e_vel), dt, cfg)
    return {
        "duration_s": duration,
        "in_view": float(np.mean(visible)),
        "rear_fraction": float(np.mean(rear)),
        "rear_time_s": float(np.sum(rear) * dt),
        "rear_entries": int(entries["dash_ratio"].size),
        "dash_ratio": entries["dash_ratio"].tolist(),
        "wait_ratio": entries["wait_ratio"].tolist(),
        "dash_speed": entries["dash_speed"].tolist(),
        "distance_mean": float(dist.mean()),
        "distance_std": float(dist.std()),
        "distance_cv": float(dist.std() / max(dist.mean(), 1e-9)),
        "los_rate": float(np.mean(los_rate(p_pos, p_vel, e_pos, e_vel))),
        "dodges": quick,
        "cone_entries": entered,
        "reversals": reversals(e_vel, dt, cfg),
        "circlings": circlings(p_pos, e_pos),
        "oscillation_hz": freq,
        "oscillation_power": power,
    }


POOLED = ("dash_ratio", "wait_ratio", "dash_speed")
"""Per-entry lists: summarized by their median over the entries of all episodes."""
COUNTS = ("dodges", "reversals", "rear_entries", "cone_entries", "circlings")
"""Event counts: summarized also as events per second over all episodes' time together."""


def summarize(episodes: list[dict]) -> dict[str, float]:
    """One number per metric over episodes: the duration-weighted mean of each per-episode
    scalar (NaNs left out), so an episode that ended after a second (out of bounds) weighs a
    second; for `POOLED` lists the median over all entries (NaN if none); for `COUNTS` also
    `<name>_per_s`, the events of all episodes over their summed duration."""
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    out: dict[str, float] = {"episodes": len(episodes)}
    weight = np.array([e["duration_s"] for e in episodes], np.float64)
    out["duration_s"] = float(weight.mean())
    for k in episodes[0]:
        if k == "duration_s":
            continue
        if k in POOLED:
            pooled = [x for e in episodes for x in e[k]]
            out[k] = float(np.median(pooled)) if pooled else math.nan
            continue
        vals = np.array([e[k] for e in episodes], np.float64)
        ok = np.isfinite(vals) & (weight > 0)
        out[k] = float(np.average(vals[ok], weights=weight[ok])) if ok.any() else math.nan
        if k in COUNTS:
            out[f"{k}_per_s"] = float(vals.sum() / max(weight.sum(), 1e-9))
    return out


def agents(trajectory: dict, episode: int, pursuer: int, evader: int) -> dict[str, np.ndarray]:
    """One episode's arrays of one pursuer and one evader, cut to the episode's length:
    p_pos, p_vel, p_quat, e_pos, e_vel, e_quat, obstacles."""
    n = int(trajectory["lengths"][episode])
    t = {k: np.asarray(trajectory[k][episode, :n]) for k in ("pos", "vel", "quat")}
    return {
        "p_pos": t["pos"][:, pursuer],
        "p_vel": t["vel"][:, pursuer],
        "p_quat": t["quat"][:, pursuer],
        "e_pos": t["pos"][:, evader],
        "e_vel": t["vel"][:, evader],
        "e_quat": t["quat"][:, evader],
        "obstacles": np.asarray(trajectory["obstacles"][episode]),
    }


def recorded_visibility(result: dict, env) -> list[np.ndarray]:
    """The per-step visibility state of each recorded episode of `play(..., record=k)`: the
    first pursuer's view of the first evader (the env's nominal cone, range and occlusion)."""
    traj = result["trajectory"]
    half, reach = math.radians(env.cfg.fov_half_angle), env.cfg.detection_range
    out = []
    for e in range(len(traj["lengths"])):
        a = agents(traj, e, 0, env.num_pursuers)
        out.append(visibility(a["p_pos"], a["p_quat"], a["e_pos"], half, reach, a["obstacles"]))
    return out


def match_behaviour(result: dict, env, cfg: BehaviourConfig = DEFAULT) -> dict:
    """Behaviour of a recorded match (`play(..., record=k)`): the first pursuer against the
    first evader of each recorded episode.

    Returns {"episodes": per-episode metric dicts, "summary": :func:`summarize` of them plus
    the match's mean in-FOV rate and out-of-bounds share, "visible": :func:`recorded_visibility`, "config": `cfg` as a
    dict}.
    """
    traj = result["trajectory"]
    dt = env.cfg.sim.control_dt
    seen = recorded_visibility(result, env)
    rows = []
    for e, vis in enumerate(seen):
        a = agents(traj, e, 0, env.num_pursuers)
        p = (a["p_pos"], a["p_vel"], a["p_quat"])
        rows.append(episode_metrics(*p, a["e_pos"], a["e_vel"], vis, dt, cfg))
    summary = summarize(rows)
    for k in ("in_fov_rate", "out_of_bounds"):  # the match's own results, for context
        summary[k] = float(np.mean(result[k][: len(rows)]))
    return {"episodes": rows, "summary": summary, "visible": seen, "config": asdict(cfg)}


def median_episode(in_fov_rate) -> int:
    """The case-study episode: the one with the median in-FOV rate (the lower middle of an even
    count; the earliest episode among equal rates)."""
    x = np.asarray(in_fov_rate, np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("median_episode needs at least one episode")
    order = np.argsort(x, kind="stable")
    return int(order[(x.size - 1) // 2])
