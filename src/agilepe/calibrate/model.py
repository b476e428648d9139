"""The simulator's actuator model in NumPy, on its own sub-step grid, for any logged command.

The simulator (`agilepe.sim.actuator`) reads each channel's command d whole sub-steps late,
smooths it with the exact zero-order-hold first-order filter o_i = o_{i-1} + α (v_i − o_{i-1}),
α = 1 − exp(−dt/λ), and applies gain × o_i during sub-step i. Here the same model runs on a
log: the command is held (zero-order) on a grid of sub-steps dt, so a fit's delay is a whole
number of the simulator's sub-steps, and its λ and gain mean what the simulator means.

A body-rate channel may also be slew-limited, as the simulator's `rate_accel_limit` is: each
sub-step's change α (v_i − o_{i−1}) is clipped to ± L·dt, before the gain (a torque limit).
That filter is no longer linear, but it is still time-invariant and starts settled, so the
output for delay d is the output for delay 0 shifted by d sub-steps: one filter pass per
(λ, L) serves every candidate delay (the grid search over delays costs an index shift each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from agilepe.calibrate.series import Channel


def alpha(lam: float, dt: float) -> float:
    """Per-sub-step gain of the first-order filter of time constant λ (1 when λ = 0)."""
    return 1.0 if lam <= 0.0 else 1.0 - math.exp(-dt / lam)


def grid_origin(command_t: np.ndarray, dt: float) -> float:
    """A grid origin in phase with the command times (their circular mean modulo dt).

    Commands logged at a fixed period but with timestamp jitter land on the grid point
    nearest to them; with the grid's phase set by the commands themselves, jitter up to
    almost dt/2 never moves a command to the neighbouring sub-step.
    """
    phase = np.angle(np.mean(np.exp(2j * np.pi * (command_t - command_t[0]) / dt)))
    offset = phase / (2 * np.pi) * dt
    return float(command_t[0] + offset - dt * math.ceil(offset / dt))


@dataclass(frozen=True)
class Prepared:
    """One channel laid on the sub-step grid, ready for the model: input, samples, mask."""

    name: str
    dt: float
    """Sub-step (s)."""
    t0: float
    """Time (s) of grid point 0."""
    u: np.ndarray
    """The held command at every grid point (n,)."""
    pad: int
    """Sub-steps of settled history before grid point 0 (the largest delay searched)."""
    kind: str
    index: np.ndarray
    """Grid index (N, width) of each sample's time(s)."""
    frac: np.ndarray
    """Offset (N, width) of each sample's time(s) within its sub-step (s)."""
    span: np.ndarray
    """Per-sample window lengths (N, 2): b − a and m − a / b − m, as the kind needs."""
    y: np.ndarray
    """The measured response (N,)."""
    t: np.ndarray
    """A representative time (N,) of each sample (s), for plots and the bootstrap's blocks."""

    @property
    def samples(self) -> int:
        """Number of response samples scored."""
        return len(self.y)

    def take(self, sel: slice | np.ndarray) -> Prepared:
        """The same channel with only the samples `sel`."""
        return replace(
            self,
            index=self.index[sel],
            frac=self.frac[sel],
            span=self.span[sel],
            y=self.y[sel],
            t=self.t[sel],
        )


def prepare(
    channel: Channel, dt: float, max_delay: int, warmup: float, gap: float | None = None
) -> Prepared:
    """Lay `channel` on a dt grid and keep the samples the model can predict.

    A sample is kept when all its times lie after the first command plus `max_delay`
    sub-steps and `warmup` seconds (the model starts settled, the vehicle may not) and
    before the last command ends, and no command gap longer than `gap` (s) falls within
    that reach before it (a held command across a gap would be a guess).
    """
    ct, c = channel.command_t, channel.command
    period = float(np.median(np.diff(ct))) if len(ct) > 1 else dt
    gap = max(5.0 * period, 0.1) if gap is None else gap
    t0 = grid_origin(ct, dt)
    t_end = ct[-1] + period
    n = int(math.ceil((t_end - t0) / dt)) + 1
    # Each command takes effect at the grid point nearest its time.
    k = np.clip(np.rint((ct - t0) / dt).astype(np.int64), 0, n - 1)
    which = np.searchsorted(k, np.arange(n), side="right") - 1
    u = c[np.clip(which, 0, None)]
    rt, y = channel.response_t, channel.response
    reach = max_delay * dt + warmup
    ok = (rt[:, 0] >= ct[0] + reach) & (rt[:, -1] < t_end - 1e-9)
    gaps = np.nonzero(np.diff(ct) > gap)[0]
    if len(gaps):
        g_start, g_end = ct[gaps] + period, ct[gaps + 1]  # a gap ends with the next command
        last = np.searchsorted(g_end, rt[:, -1], side="right") - 1  # the last gap ended
        ok &= (last < 0) | (rt[:, 0] - reach >= g_end[np.clip(last, 0, None)])
        inside = np.searchsorted(g_start, rt[:, -1], side="right") - 1
        ok &= (inside < 0) | (rt[:, -1] >= g_end[np.clip(inside, 0, None)])
    rt, y = rt[ok], y[ok]
    pos = (rt - t0) / dt
    index = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    frac = (pos - index) * dt
    if channel.kind == "point":
        span = np.ones((len(y), 2))
    elif channel.kind == "mean":
        span = np.stack([rt[:, 1] - rt[:, 0], rt[:, 1] - rt[:, 0]], -1)
    else:
        span = np.stack([rt[:, 1] - rt[:, 0], rt[:, 2] - rt[:, 1]], -1)
    if np.any(span <= 0):
        raise ValueError(f"{channel.name}: a response window has no length")
    return Prepared(
        name=channel.name,
        dt=dt,
        t0=t0,
        u=u,
        pad=max_delay,
        kind=channel.kind,
        index=index + max_delay,
        frac=frac,
        span=span,
        y=y,
        t=rt.mean(axis=1),
    )


def _padded(p: Prepared) -> np.ndarray:
    """The held command on the padded grid (pad + n,): settled on the first command before it."""
    return np.concatenate([np.full(p.pad, p.u[0]), p.u])


def filtered(p: Prepared, lam: float, limit: float = 0.0) -> np.ndarray:
    """Unit-gain filter output on the padded grid (pad + n,), delay 0, settled at the start;
    `limit` > 0 caps its slope (the channel's unit per s, before the gain)."""
    a = alpha(lam, p.dt)
    v = _padded(p)
    if limit <= 0.0:
        out, _ = lfilter([a], [1.0, a - 1.0], v, zi=[(1.0 - a) * v[0]])
        return out
    # A plain-float loop: one pass is a few ms, where numpy's per-element overhead would
    # cost ten times that and the clip keeps the recursion from being a linear filter.
    step, o = limit * p.dt, float(v[0])
    out = [0.0] * len(v)
    for i, x in enumerate(v.tolist()):
        d = a * (x - o)
        o += step if d > step else (-step if d < -step else d)
        out[i] = o
    return np.asarray(out)


def filtered_many(p: Prepared, shapes: np.ndarray) -> np.ndarray:
    """Unit-gain outputs (K, pad + n) for K (λ, limit) pairs at once (limit 0: none).

    The recursion runs once over time with the K filters side by side, so a grid of shapes
    costs about one pass instead of K."""
    shapes = np.asarray(shapes, np.float64).reshape(-1, 2)
    a = np.array([alpha(lam, p.dt) for lam in shapes[:, 0]])
    step = np.where(shapes[:, 1] > 0, shapes[:, 1] * p.dt, np.inf)
    v = _padded(p)
    out = np.empty((len(a), len(v)))
    o = np.full(len(a), v[0])
    for i, x in enumerate(v.tolist()):
        o = o + np.clip(a * (x - o), -step, step)
        out[:, i] = o
    return out


def sampled(p: Prepared, out: np.ndarray, delays: np.ndarray) -> np.ndarray:
    """What each sample would read (len(delays), N) of a unit-gain output, per delay.

    Delay d reads the output d sub-steps earlier. A mean or second difference integrates the
    held output exactly: its running integrals are piecewise linear / quadratic in time.
    """
    d = np.asarray(delays, np.int64)[:, None, None]
    idx = p.index[None] - d  # (D, N, width)
    if p.kind == "point":
        return out[idx[..., 0]]
    dt = p.dt
    c1 = np.concatenate([[0.0], np.cumsum(out) * dt])  # ∫ out, at grid points
    c2 = np.concatenate([[0.0], np.cumsum(c1[:-1] * dt + out * dt * dt / 2)])  # ∫∫ out
    s = p.frac[None]
    o = out[idx]
    i1 = c1[idx] + o * s
    if p.kind == "mean":
        return (i1[..., 1] - i1[..., 0]) / p.span[:, 0]
    i2 = c2[idx] + c1[idx] * s + o * s * s / 2
    left = (i2[..., 1] - i2[..., 0]) / p.span[:, 0]
    right = (i2[..., 2] - i2[..., 1]) / p.span[:, 1]
    return (right - left) / ((p.span[:, 0] + p.span[:, 1]) / 2)


def response(
    p: Prepared, delay: int, lam: float, gain: float, offset: float, limit: float = 0.0
) -> np.ndarray:
    """The modelled response at every sample (N,)."""
    return gain * sampled(p, filtered(p, lam, limit), np.array([delay]))[0] + offset
