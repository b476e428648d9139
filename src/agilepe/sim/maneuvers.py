"""Scripted CTBR test flights (hover, thrust step, roll flip, yaw spin) and their measurements,
and the calibration excitation (`excitation`) that `agilepe calibrate` fits and the runtime's
calibration manoeuvre flies."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.sim import drone
from agilepe.sim import quaternion as Q
from agilepe.sim.config import G, SimConfig
from agilepe.sim.randomization import describe

MANEUVERS = ("hover", "thrust step", "roll flip", "yaw spin")
"""The scripted flights, one drone each."""


@dataclass(frozen=True)
class FlightLog:
    """Recorded flight of a batch of drones under scripted commands."""

    names: tuple[str, ...]
    """Maneuver flown by each drone."""
    t: np.ndarray
    """Control-step times (K+1,), s, starting at 0."""
    pos: np.ndarray
    """Positions (K+1, D, 3)."""
    quat: np.ndarray
    """Attitudes (K+1, D, 4)."""
    commands: np.ndarray
    """Commanded [T, ω] (K, D, 4)."""
    applied: np.ndarray
    """Applied [T·s, ω] per sub-step (K·n, D, 4)."""
    sub_dt: float
    """Sub-step length, s."""
    params: dict
    """Each drone's sampled parameters in physical units."""


def command_at(t: float, cfg: SimConfig, hover_thrust: np.ndarray) -> np.ndarray:
    """The [T, ωx, ωy, ωz] command of each scripted maneuver at time t (s); (4, 4)."""
    wmax = np.asarray(cfg.rate_max)
    g = hover_thrust
    cmd = np.zeros((4, 4), np.float32)
    cmd[:, 0] = g
    # thrust step: +50 % thrust for 0.3 s, starting at 0.5 s.
    if 0.5 <= t < 0.8:
        cmd[1, 0] = 1.5 * g[1]
    # roll flip: one full turn about body x at the roll-rate limit, with full thrust.
    flip = 2 * math.pi / wmax[0]
    if 0.5 <= t < 0.5 + flip:
        cmd[2, 0] = cfg.thrust_max
        cmd[2, 1] = wmax[0]
    # yaw spin: one full turn about body z at the yaw-rate limit.
    spin = 2 * math.pi / wmax[2]
    if 0.5 <= t < 0.5 + spin:
        cmd[3, 3] = wmax[2]
    return cmd


def fly(cfg: SimConfig, duration: float = 3.0, seed: int = 0, strength: float = 1.0) -> FlightLog:
    """Fly the four scripted maneuvers side by side and record everything."""
    d = len(MANEUVERS)
    start = jnp.array([[x, 0.0, 1.5] for x in np.linspace(-1.5, 1.5, d)], jnp.float32)
    state = drone.reset(jax.random.PRNGKey(seed), cfg, start, Q.identity((d,)), strength=strength)
    hover = np.asarray(cfg.gravity / (state.params.thrust_scale * state.params.thrust_gain))
    step = jax.jit(lambda s, c: drone.applied_response(s, c[:, 0], c[:, 1:], cfg))
    steps = int(round(duration / cfg.control_dt))
    pos, quat, cmds, applied = [np.asarray(state.pos)], [np.asarray(state.quat)], [], []
    for k in range(steps):
        c = command_at(k * cfg.control_dt, cfg, hover)
        state, u = step(state, jnp.asarray(c))
        pos.append(np.asarray(state.pos))
        quat.append(np.asarray(state.quat))
        cmds.append(c)
        applied.append(np.asarray(u))
    return FlightLog(
        names=MANEUVERS,
        t=np.arange(steps + 1) * cfg.control_dt,
        pos=np.stack(pos),
        quat=np.stack(quat),
        commands=np.stack(cmds),
        applied=np.concatenate(applied),
        sub_dt=cfg.sub_dt,
        params={k: np.asarray(v) for k, v in describe(state.params, cfg).items()},
    )


def _first_step(cmd: np.ndarray, substeps: int) -> tuple[int, float, float] | None:
    """(sub-step index where the command first changes, value before, value after), or None."""
    changed = np.nonzero(np.abs(np.diff(cmd)) > 1e-6)[0]
    if len(changed) == 0:
        return None
    k = changed[0]
    return (k + 1) * substeps, float(cmd[k]), float(cmd[k + 1])


def response_delay(cmd: np.ndarray, applied: np.ndarray, substeps: int, sub_dt: float) -> float:
    """Seconds from the first change of a command (per control step) to the first applied change.

    `cmd` is (K,) commanded values, `applied` (K·n,) applied values; NaN if nothing changed.
    """
    step = _first_step(cmd, substeps)
    if step is None:
        return float("nan")
    onset, before, after = step
    base = applied[onset - 1]
    scale = abs(after - before)
    moved = np.nonzero(np.abs(applied[onset:] - base) > 1e-3 * scale)[0]
    return float("nan") if len(moved) == 0 else float(moved[0] * sub_dt)


def time_constant(cmd: np.ndarray, applied: np.ndarray, substeps: int, sub_dt: float) -> float:
    """Seconds from the applied response's start to 63.2 % of a command step (the smoothing λ)."""
    step = _first_step(cmd, substeps)
    if step is None:
        return float("nan")
    onset, before, after = step
    a0, target = applied[onset - 1], applied[onset - 1] * after / before
    frac = (applied[onset:] - a0) / (target - a0)
    start = np.nonzero(frac > 1e-3)[0]
    reach = np.nonzero(frac >= 1 - math.exp(-1))[0]
    if len(start) == 0 or len(reach) == 0:
        return float("nan")
    # Sub-step k's value is sampled at its end; the filter starts one sub-step before.
    return float((reach[0] - start[0] + 1) * sub_dt)


def summary(log: FlightLog, cfg: SimConfig) -> list[dict]:
    """One row of measurements per maneuver."""
    n = cfg.substeps
    rows = []
    for i, name in enumerate(log.names):
        drift = float(np.max(np.linalg.norm(log.pos[:, i] - log.pos[0, i], axis=-1)))
        q_end = log.quat[-1, i]
        tilt = float(
            np.degrees(2 * np.arccos(np.clip(np.sqrt(q_end[0] ** 2 + q_end[3] ** 2), 0, 1)))
        )
        row = {
            "maneuver": name,
            "max_displacement_m": drift,
            "final_tilt_deg": tilt,
            "final_yaw_deg": float(np.degrees(np.asarray(Q.yaw(jnp.asarray(q_end))))),
            "yaw_turned_deg": float(
                np.degrees(np.unwrap(np.asarray(Q.yaw(jnp.asarray(log.quat[:, i]))))[-1])
            ),
        }
        channel = {"thrust step": 0, "roll flip": 1, "yaw spin": 3}.get(name)
        if channel is not None:
            row["measured_delay_s"] = response_delay(
                log.commands[:, i, channel], log.applied[:, i, channel], n, log.sub_dt
            )
        if name == "thrust step":
            row["measured_smoothing_s"] = time_constant(
                log.commands[:, i, 0], log.applied[:, i, 0], n, log.sub_dt
            )
        rows.append(row)
    return rows


def excitation(
    duration: float,
    control_dt: float,
    seed: int = 0,
    hover: float = G,
    yaw_hold: int = 1,
    yaw_scale: float = 1.0,
) -> np.ndarray:
    """A calibration flight's commands (K, 4) [T m/s², ωx, ωy, ωz rad/s], FLU, per control step.

    Body rates: doublets (+a then −a for as long, a up to 2 rad/s, 2–8 control steps each)
    separated by pauses, independently per axis: every doublet turns the vehicle back to
    where it began. Thrust: steps around hover (up to ±30 %), held 2–15 control steps. Sharp
    edges at many durations separate the delay (where a change starts) from λ (how it
    rounds off) and the gain (how far it goes). With `yaw_hold` > 1 the yaw column is a
    `yaw_hold` times slower excitation (each command held that many steps), times
    `yaw_scale`: a vehicle with little yaw torque follows that as a lag, where it would
    turn the stock doublets into ramps.
    """
    if yaw_hold > 1 or yaw_scale != 1.0:
        out = excitation(duration, control_dt, seed, hover)
        if yaw_hold > 1:
            slow = excitation(duration / yaw_hold + 1.0, control_dt, seed + 1)
            out[:, 3] = np.repeat(slow[:, 3], yaw_hold)[: len(out)]
        out[:, 3] *= yaw_scale
        return out
    rng = np.random.default_rng(seed)
    k = int(round(duration / control_dt))
    out = np.zeros((k, 4))
    out[:, 0] = hover
    i = 0
    while i < k:
        hold = int(rng.integers(2, 16))
        out[i : i + hold, 0] = hover * (1.0 + rng.uniform(-0.3, 0.3))
        i += hold
    for axis in range(1, 4):
        i = int(rng.integers(0, 8))
        while i < k:
            h, a = int(rng.integers(2, 9)), rng.uniform(0.5, 2.0) * rng.choice([-1.0, 1.0])
            out[i : i + h, axis] = a
            out[i + h : i + 2 * h, axis] = -a
            i += 2 * h + int(rng.integers(1, 10))
    return out
