"""Read the project's own MCAP flight log (`agilepe deploy`) into calibration channels.

The log holds, per policy tick, the command sent (`ctbr`: thrust in m/s², body rates FLU) and
the mocap estimate (`pos`, `quat`, ENU/FLU) with its age. The response is read from the poses
alone, with no estimator in between (the logged velocity is a lagged slope):

- body rates: the rotation between the poses before and after a tick, over the time between
  them, 2·log(q₋⁻¹ q₊)/Δt: the mean body rate over that window (a `mean` sample);
- thrust: the second divided difference of three positions plus g, projected on the middle
  pose's body z axis: a weighted mean of the specific force (a `second_difference` sample).

Times: a pose's is its arrival (tick time − mocap age), and a command is timed by the pose
it was computed from, as the simulator times an action by the state it observed. The fitted
delay then runs from a pose's arrival to the response's, i.e. from the vehicle's true state
to the command's effect, the mocap link's latency included (it shifts both ends but the
response's): the latency the simulator's delay window stands for, the runtime's compute,
MAVLink and PX4 all inside it.

Pose noise is the other enemy of the thrust: 1 mm of it, twice differenced at 62.5 Hz, is
about 10 m/s² per sample. The three poses of a thrust sample are then taken several apart
(`thrust_stride`), a wider average that the fit models exactly.

Arrival times jitter with the network, and a position's second difference does not forgive
it (1 ms at 4 m/s is 15 m/s² on one sample). Mocap frames come on a fixed lattice, so the
arrival times are snapped to the lattice that fits them, when one does (`frame_lattice`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilepe.calibrate.series import CalibrationError, Channel, Recording
from agilepe.deploy import frames

MAGIC = b"\x89MCAP0\r\n"
"""The first bytes of every MCAP file."""


MOCAP_RATES = (50.0, 60.0, 62.5, 100.0, 120.0, 150.0, 180.0, 200.0, 240.0, 250.0, 300.0, 360.0)
"""Frame rates (Hz) a mocap lattice is looked for at, besides the log's own median spacing."""


def frame_lattice(t: np.ndarray) -> tuple[np.ndarray, float | None]:
    """Arrival times snapped to the frame lattice t0 + n·P that fits them, and P (s).

    Periods are tried longest first (a lattice of period P also fits P/2, P/3 …); P and t0
    are refined by least squares on the frame numbers, which absorbs a clock drift. A fit is
    taken when the residual spread is under a tenth of P (a wrong period spreads them evenly,
    0.29 P); otherwise the times are returned as they are, with P = None.
    """
    if len(t) < 10:
        return t, None
    rel = t - t[0]
    cands = sorted({float(np.median(np.diff(t)))} | {1.0 / r for r in MOCAP_RATES}, reverse=True)
    for period in cands:
        phase = np.angle(np.mean(np.exp(2j * np.pi * rel / period))) / (2 * np.pi) * period
        n = np.rint((rel - phase) / period)
        a = np.stack([np.ones_like(n), n], -1)
        coef, *_ = np.linalg.lstsq(a, rel, rcond=None)
        resid = rel - a @ coef
        if np.std(resid) < 0.1 * period and abs(coef[1] / period - 1.0) < 0.01:
            return t[0] + a @ coef, float(coef[1])
    return t, None


def _quat_log_rate(qa: np.ndarray, qb: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Body rates (N, 3) that turn attitude qa into qb in dt: 2·log(qa⁻¹ ⊗ qb) / dt."""
    inv = qa * np.array([1.0, -1.0, -1.0, -1.0])
    rel = frames.quat_multiply(inv, qb)
    rel = np.where(rel[:, :1] < 0, -rel, rel)  # the short way round
    s = np.linalg.norm(rel[:, 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, rel[:, 0])
    axis = rel[:, 1:] / np.where(s > 1e-12, s, 1.0)[:, None]
    return axis * (angle / dt)[:, None]


def _thrust_samples(
    tp: np.ndarray, pos: np.ndarray, quat: np.ndarray, gravity: float, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(times (N, 3), specific force along body z (N,)) from poses k apart: the second divided
    difference of positions at (a, m, b) plus g, on the middle pose's body z axis."""
    lo, mid, hi = slice(None, -2 * k), slice(k, -k), slice(2 * k, None)
    a, m, b = tp[lo], tp[mid], tp[hi]
    vel_left = (pos[mid] - pos[lo]) / (m - a)[:, None]
    vel_right = (pos[hi] - pos[mid]) / (b - m)[:, None]
    accel = (vel_right - vel_left) / ((b - a) / 2)[:, None]
    specific = accel + np.array([0.0, 0.0, gravity])
    z_body = frames.quat_rotate(quat[mid], np.array([0.0, 0.0, 1.0]))
    return np.stack([a, m, b], -1), np.sum(specific * z_body, axis=-1)


MAX_STRIDE = 8
"""Widest thrust stencil `thrust_stride` picks (± 8 poses: ± 128 ms at 62.5 Hz)."""
NOISE_SHARE = 0.1
"""Largest share of the thrust samples' variance that pose noise may take at the picked stride."""


def thrust_stride(tp: np.ndarray, pos: np.ndarray, quat: np.ndarray, gravity: float) -> int:
    """The narrowest stencil whose thrust samples are mostly signal, not pose noise.

    A second difference of positions k poses apart carries white pose noise of variance
    N / k⁴ (N = 6 σ² / Δt⁴), while the thrust itself, held for tens of milliseconds, barely
    changes between k = 1 and 2: so N ≈ (var₁ − var₂) / (1 − 1/16). The stride is the
    smallest k whose noise N / k⁴ is at most `NOISE_SHARE` of its samples' variance. At 1 mm
    mocap noise and 62.5 Hz the neighbours' samples are 97 % noise; a wider stencil is
    modelled exactly as the wider average it is, so only resolution is given up."""
    if len(tp) < 7:  # too few poses to compare two strides (the fit refuses such a log anyway)
        return 1
    var = [np.var(_thrust_samples(tp, pos, quat, gravity, k)[1]) for k in (1, 2)]
    noise = max(var[0] - var[1], 0.0) / (1.0 - 1.0 / 16.0)
    for k in range(1, MAX_STRIDE + 1):
        samples = _thrust_samples(tp, pos, quat, gravity, k)[1]
        if len(samples) < 3 or noise / k**4 <= NOISE_SHARE * np.var(samples):
            return k
    return MAX_STRIDE


def read_mcap(
    path: str | Path,
    gravity: float = 9.81,
    start: float | None = None,
    end: float | None = None,
    stride: int | None = None,
) -> Recording:
    """Calibration channels of an `agilepe deploy` flight log (times in the log's clock);
    `stride`: poses between the three of each thrust sample (1: neighbours; None: the
    `thrust_stride` the poses' noise calls for)."""
    from agilepe.deploy.flightlog import read_log

    path = Path(path)
    try:
        ticks, _, meta = read_log(path)
    except Exception as e:  # the mcap reader raises several types on a damaged file
        raise CalibrationError(f"{path}: not a readable MCAP flight log ({e})") from None
    rows = [
        r
        for r in ticks
        if r.get("sent") == "rates"
        and isinstance(r.get("ctbr"), list)
        and isinstance(r.get("pos"), list)
        and isinstance(r.get("quat"), list)
        and (start is None or r["t"] >= start)
        and (end is None or r["t"] <= end)
    ]
    if len(rows) < 3:
        raise CalibrationError(
            f"{path}: missing data: {len(rows)} policy ticks with a command and a pose "
            f"(of {len(ticks)} ticks); a calibration needs a flight under the policy or the "
            "calibration script"
        )
    t = np.array([r["t"] for r in rows], float)
    ctbr = np.array([r["ctbr"] for r in rows], float)
    age = np.array(
        [r.get("mocap_age") if isinstance(r.get("mocap_age"), float) else 0.0 for r in rows]
    )
    tp, period = frame_lattice(t - age)
    t_cmd = tp.copy()  # a command is timed by the pose it was computed from
    pos = np.array([r["pos"] for r in rows], float)
    quat = np.array([r["quat"] for r in rows], float)
    # A tick that reused the previous pose adds no information (and a zero-length window).
    fresh = np.concatenate([[True], np.diff(tp) > 1e-6])
    tp, pos, quat = tp[fresh], pos[fresh], quat[fresh]
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    omega = _quat_log_rate(quat[:-2], quat[2:], tp[2:] - tp[:-2])
    rate_t = np.stack([tp[:-2], tp[2:]], -1)
    k = thrust_stride(tp, pos, quat, gravity) if stride is None else stride
    thrust_t, thrust = _thrust_samples(tp, pos, quat, gravity, k)
    channels = {
        "thrust": Channel("thrust", t_cmd, ctbr[:, 0], thrust_t, thrust, kind="second_difference")
    }
    for i, name in enumerate(("roll", "pitch", "yaw")):
        channels[name] = Channel(name, t_cmd, ctbr[:, 1 + i], rate_t, omega[:, i], kind="mean")
    hover, source = None, ""
    px4 = np.array([r.get("thrust_px4", np.nan) for r in rows], float)
    ok = np.isfinite(px4) & (ctbr[:, 0] > 0.5 * gravity) & (px4 > 0) & (px4 < 1)
    if np.any(ok):
        hover = float(np.median(px4[ok] * gravity / ctbr[ok, 0]))
        source = "the flight's own thrust map (thrust_px4 · g / ctbr thrust)"
    role = meta.get("role", "")
    return Recording(
        source=f"MCAP flight log {path.name}" + (f" ({role})" if role else ""),
        channels=channels,
        hover_thrust=hover,
        hover_source=source,
        notes=(
            "response from mocap poses: delays run from a pose's arrival to its response",
            f"pose times snapped to a {1 / period:.4g} Hz frame lattice"
            if period
            else "no mocap frame lattice found: pose times as they arrived (jitter hurts thrust)",
            f"thrust from positions {k} pose{'s' if k > 1 else ''} apart"
            + (" (the stride the pose noise calls for)" if stride is None else ""),
        ),
    )
