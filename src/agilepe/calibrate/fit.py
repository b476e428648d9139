"""Least-squares fit of the actuator model (delay, time constant λ, gain) to a logged channel.

The model (`agilepe.calibrate.model`) is y = gain · F_λ(u(t − d)) (+ offset for the body
rates: a gyro bias), with d a whole number of simulator sub-steps; a body rate's filter may
also be slew-limited (its angular acceleration capped, the simulator's `rate_accel_limit`).
The fit is separable (the search itself: `agilepe.calibrate.search`):

- gain and offset enter linearly, so for any (d, λ) they are the closed-form least-squares
  solution, and the residual sum of squares RSS(d, λ) is a function of d and λ alone;
- d is searched on the integer grid 0 … max_delay, exhaustively. The simulator can only
  delay by whole sub-steps, so a continuous delay would have to be rounded anyway, and the
  model's output is piecewise constant in a continuous d (no gradient to follow) while RSS
  over d has a local minimum per period of a periodic excitation: a grid search is exact for
  the model class and never stalls in a wrong minimum. It costs an index shift per delay
  (the filter is shift-invariant, one pass per λ serves every d);
- λ is searched on a log grid, then refined by bounded Brent minimization
  (`scipy.optimize.minimize_scalar`) around the best grid point;
- a body rate is fitted twice, without and with a slew limit L (a log grid of L by λ, then
  refined), and keeps the limit only if it lowers the RSS by `min_limit_gain` (5 %): a limit
  that never acts fits as well as none, and is then left out of the config.

Uncertainties come from a moving-block bootstrap: the log's samples are resampled in blocks
(0.25 s by default) with replacement, with the command history they belong to, and refitted,
`bootstrap` times; each figure's ± is the standard deviation over the refits. Blocks of
samples rather than single residuals, for two reasons: the errors are correlated in time (the
simulator's gain noise is held for a control step, a real vehicle's vibration and model error
last longer), and they grow with the signal (a multiplicative gain noise) — resampling
independent residuals, like the Jacobian covariance of an ordinary least-squares fit, would
understate both (measured: gain errors up to 3.4 of its σ on synthetic logs).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from agilepe.calibrate import model
from agilepe.calibrate.search import (
    INACTIVE,
    LIMITS,
    Best,
    Space,
    best_at,
    lambda_grid,
    mesh_around,
    search,
    shapes,
)
from agilepe.calibrate.series import RATES, UNITS, CalibrationError, Channel

MIN_EXCITATION = {"thrust": 0.25, "roll": 0.1, "pitch": 0.1, "yaw": 0.1}
"""Smallest standard deviation of a channel's command (its unit) that is called excitation."""


@dataclass(frozen=True)
class FitOptions:
    """How to fit: search ranges, the bootstrap, and what counts as a usable log."""

    max_delay: float = 0.2
    """Largest delay searched (s)."""
    max_time_constant: float = 0.25
    """Largest time constant λ searched (s)."""
    warmup: float = 0.25
    """Seconds after the first command (beyond max_delay) left unscored: the model starts
    settled on the first command, the vehicle may not have been."""
    gap: float | None = None
    """A command gap longer than this (s) is a break in the log; None: 5 command periods."""
    bootstrap: int = 50
    """Bootstrap refits for the uncertainties (0: none, the ± are NaN)."""
    block: float = 0.25
    """Bootstrap block length (s)."""
    seed: int = 0
    """Seed of the bootstrap's resampling."""
    min_duration: float = 5.0
    """Shortest span of scored response (s) accepted."""
    min_samples: int = 100
    """Fewest scored response samples accepted."""
    min_r2: float = 0.25
    """Smallest share of the response's variance the model must explain."""
    rate_limit: bool = True
    """Also try a slew limit on each body rate (a torque limit); False: delay and lag only."""
    min_limit_gain: float = 0.05
    """Smallest relative drop of a body rate's RSS that keeps a fitted limit (else none)."""


@dataclass(frozen=True)
class ChannelFit:
    """The fitted actuator model of one channel, each figure with its bootstrap std."""

    name: str
    delay_steps: int
    """Delay in simulator sub-steps."""
    delay: float
    """Delay (s) = delay_steps × sub-step."""
    delay_std: float
    time_constant: float
    """First-order time constant λ (s)."""
    time_constant_std: float
    gain: float
    """Response per unit command."""
    gain_std: float
    offset: float
    """Constant offset of the response (its unit; a gyro bias). 0 and not fitted for thrust."""
    offset_std: float
    accel_limit: float
    """Largest change of the smoothed response per second, before the gain (rad/s² for a
    body rate); 0: none fitted."""
    accel_limit_std: float
    limit_gain: float
    """Relative drop of the RSS a limit brings over the lag alone (NaN: not tried)."""
    rms_residual: float
    """Root mean square of measured − modelled (the channel's unit)."""
    r2: float
    """Share of the response's variance the model explains."""
    samples: int
    duration: float
    """Span of the scored response (s)."""
    bootstrap: int
    """Refits behind the ± figures."""
    profile: tuple[float, ...] = field(repr=False, default=())
    """RMS residual at each delay 0 … max (best λ of the grid), for plots and reports."""

    @property
    def unit(self) -> str:
        """The channel's unit."""
        return UNITS.get(self.name, "")

    def as_dict(self) -> dict:
        """Plain numbers, JSON-ready (the profile left out)."""
        out = asdict(self)
        out.pop("profile")
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


def _blocks(n: int, block: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (n,) of a moving-block resample of n samples."""
    block = max(1, min(block, n))
    starts = rng.integers(0, n - block + 1, size=math.ceil(n / block))
    return (starts[:, None] + np.arange(block)[None]).ravel()[:n]


def check_channel(ch: Channel, p: model.Prepared, opts: FitOptions) -> None:
    """Refuse a channel the fit cannot use: too short, too few samples, no excitation."""
    span = float(p.t[-1] - p.t[0]) if p.samples else 0.0
    if p.samples < opts.min_samples or span < opts.min_duration:
        raise CalibrationError(
            f"{ch.name}: too short: {p.samples} usable response samples over {span:.1f} s "
            f"(at least {opts.min_samples} over {opts.min_duration:g} s needed, after "
            f"{opts.max_delay + opts.warmup:g} s of warm-up and without breaks); record a "
            "longer calibration flight (60 s of excitation is comfortable)"
        )
    seen = (ch.command_t >= p.t[0] - opts.max_delay) & (ch.command_t <= p.t[-1])
    spread = float(np.std(ch.command[seen])) if np.any(seen) else 0.0
    need = MIN_EXCITATION.get(ch.name, 0.0)
    if not spread > need:
        raise CalibrationError(
            f"{ch.name}: no excitation: the command's standard deviation is {spread:.3g} "
            f"{ch.unit} (at least {need:g} needed); fly doublets or chirps on this channel "
            "(README: Calibrating the actuator model)"
        )


def check_channels(chans: list[Channel], sub_dt: float, opts: FitOptions | None = None) -> None:
    """Refuse, before any fitting, a channel that is too short or has no excitation."""
    opts = opts or FitOptions()
    max_d = int(math.floor(opts.max_delay / sub_dt + 1e-9))
    for ch in chans:
        check_channel(ch, model.prepare(ch, sub_dt, max_d, opts.warmup, opts.gap), opts)


def fit_channel(
    ch: Channel, sub_dt: float, opts: FitOptions | None = None, delay: int | None = None
) -> ChannelFit:
    """Fit delay, λ, gain (and a rate channel's offset) to one channel; `delay` fixes d."""
    return fit_group([ch], sub_dt, opts, delay).free[0]


@dataclass(frozen=True)
class GroupFit:
    """Channels fitted each on its own, and again with one delay shared by all."""

    free: list[ChannelFit]
    shared: list[ChannelFit]
    """One delay for every channel (each its own λ, gain): the joint maximum likelihood with a
    noise level per channel, i.e. the delay minimizing Σ N_c log RSS_c(d)."""


def fit_group(
    chans: list[Channel], sub_dt: float, opts: FitOptions | None = None, delay: int | None = None
) -> GroupFit:
    """Fit each channel on its own and with a shared delay; `delay` fixes d for both."""
    opts = opts or FitOptions()
    max_d = int(math.floor(opts.max_delay / sub_dt + 1e-9))
    delays = np.arange(max_d + 1) if delay is None else np.array([delay])
    lams = lambda_grid(opts.max_time_constant)
    preps = []
    for ch in chans:
        p = model.prepare(ch, sub_dt, max_d, opts.warmup, opts.gap)
        check_channel(ch, p, opts)
        preps.append(p)
    ys = [p.y for p in preps]
    offsets = [ch.name != "thrust" for ch in chans]
    linear = Space(shapes(lams))
    searched = [search(p, y, delays, linear, off) for p, y, off in zip(preps, ys, offsets)]
    spaces, gains = [linear] * len(chans), [math.nan] * len(chans)
    if opts.rate_limit:
        for j, (ch, p) in enumerate(zip(chans, preps)):
            if ch.name in RATES:  # the simulator limits the body rates only
                limited, gains[j] = _limit_or_not(p, delays, lams, searched[j][0].rss, opts)
                if limited is not None:
                    spaces[j], searched[j] = limited
    free, shared, grids = _fit(preps, ys, offsets, delays, spaces, searched)
    for ch, p, f, sh in zip(chans, preps, free, shared):  # before spending time on refits
        _verify(ch, p, f, delays, sub_dt, opts)
        _verify(ch, p, sh, delays, sub_dt, opts)
    rng = np.random.default_rng(opts.seed)
    boot_free: list[list[Best]] = [[] for _ in chans]
    boot_shared: list[list[Best]] = [[] for _ in chans]
    # A limited channel's refits search a fine mesh around its fits, filtered once here (the
    # resampling keeps each sample's command history, so the outputs are the refits' too).
    meshes = [mesh_around(p, [f, sh], lams) if sp.limited else None
              for p, f, sh, sp in zip(preps, free, shared, spaces)]  # fmt: skip
    # Channels sampled together (the three gyro axes) are resampled together: the same blocks
    # keep whatever their errors share.
    together = all(np.array_equal(p.t, preps[0].t) for p in preps)
    # Near the fit: delays within ±10 sub-steps, λ within ±6 grid points.
    lo, hi = min(b.delay for b in free) - 10, max(b.delay for b in free) + 10
    sub_d = delays[(delays >= lo) & (delays <= hi)]
    k = [int(np.searchsorted(lams, b.lam)) for b in free]
    sub = Space(shapes(lams[max(min(k) - 6, 0) : max(k) + 7]))
    boot_spaces = [sub if m is None else m for m in meshes]
    for _ in range(opts.bootstrap):
        subs, ys = [], []
        for j, p in enumerate(preps):
            if j == 0 or not together:
                spacing = float(np.median(np.diff(p.t))) if p.samples > 1 else 1.0
                idx = _blocks(p.samples, int(round(opts.block / max(spacing, 1e-9))), rng)
            subs.append(p.take(idx))
            ys.append(p.y[idx])
        f, s, _ = _fit(subs, ys, offsets, sub_d, boot_spaces)
        for j in range(len(chans)):
            boot_free[j].append(f[j])
            boot_shared[j].append(s[j])

    def results(bests, boots):
        return [
            _result(ch, p, b, g, boot, sub_dt, gain)
            for ch, p, b, g, boot, gain in zip(chans, preps, bests, grids, boots, gains)
        ]

    return GroupFit(free=results(free, boot_free), shared=results(shared, boot_shared))


SKIP_BELOW = 0.005
"""A limited grid that lowers the RSS by less than this share is not refined: refinement gains
a few per cent at most (6 % measured), short of min_limit_gain from so little."""


def _limit_or_not(
    p: model.Prepared, delays: np.ndarray, lams: np.ndarray, base: float, opts: FitOptions
) -> tuple[tuple[Space, tuple[Best, np.ndarray]] | None, float]:
    """A slew limit for a rate channel whose lag-only fit has RSS `base`: its space and search
    result if it lowers the RSS by min_limit_gain and lies inside the grid of limits (else
    None), and the relative drop."""
    # Every other λ and a fine grid of L: the fit is far more sensitive to the slope than to
    # the lag beside it, and Nelder–Mead refines both.
    space = Space(shapes(lams[::2], LIMITS))
    # Without a limit that acts, the limited grid fits no better than the lag alone (it holds
    # the lag's shapes with a slope too steep to matter): then refining it is time lost.
    best, grid = search(p, p.y, delays, space, True, refine_below=(1.0 - SKIP_BELOW) * base)
    gain = 1.0 - best.rss / base if base > 0 else 0.0
    if gain >= opts.min_limit_gain and best.limit < INACTIVE:
        return (space, (best, grid)), gain
    return None, gain


def _fit(
    preps, ys, offsets, delays, spaces: list[Space], searched: list | None = None
) -> tuple[list[Best], list[Best], list[np.ndarray]]:
    """Each channel's best (d, shape, gain, offset), the same with one shared d, and the
    grids; `searched` gives each channel's own search when it has already run."""
    if searched is None:
        searched = [
            search(p, y, delays, sp, off) for p, y, sp, off in zip(preps, ys, spaces, offsets)
        ]
    free = [b for b, _ in searched]
    grids = [g for _, g in searched]
    if len(preps) == 1:
        return free, free, grids
    total = sum(p.samples * np.log(np.maximum(g.min(axis=0), 1e-300)) for p, g in zip(preps, grids))
    j = int(np.argmin(total))
    # A channel whose own best delay is the shared one has its refined fit there already.
    shared = [
        f if f.delay == int(delays[j]) else best_at(p, y, int(delays[j]), sp, g[:, j], off)
        for p, y, g, sp, off, f in zip(preps, ys, grids, spaces, offsets, free)
    ]
    return free, shared, grids


def _verify(ch: Channel, p: model.Prepared, b: Best, delays, sub_dt: float, opts) -> None:
    """Refuse a fit that does not describe the log: poor, inverted, or at a search limit."""
    fitted = model.response(p, b.delay, b.lam, b.gain, b.offset, b.limit)
    resid = p.y - fitted
    tss = float(np.sum((p.y - p.y.mean()) ** 2))
    r2 = 1.0 - float(resid @ resid) / tss if tss > 0 else 0.0
    if r2 < opts.min_r2:
        raise CalibrationError(
            f"{ch.name}: poor fit: the model explains {r2:.0%} of the response's variance "
            f"(at least {opts.min_r2:.0%} needed; RMS residual {np.sqrt(np.mean(resid**2)):.3g} "
            f"{ch.unit}); the log may not pair this command with its response"
        )
    if not b.gain > 0:
        raise CalibrationError(
            f"{ch.name}: the response opposes the command (gain {b.gain:.3g}): a frame or sign "
            "mismatch between command and measurement"
        )
    max_d = int(delays[-1])
    if len(delays) > 1 and b.delay >= max_d:
        raise CalibrationError(
            f"{ch.name}: the fitted delay reaches the search limit {max_d * sub_dt * 1e3:.0f} ms; "
            "raise --max-delay, or check that the command and response clocks agree"
        )
    if 0.0 < b.limit <= 1.01 * LIMITS[0]:
        raise CalibrationError(
            f"{ch.name}: the fitted slew limit reaches the search limit {LIMITS[0]:g} "
            f"{ch.unit}/s: the response barely follows the command"
        )
    if b.lam >= 0.99 * opts.max_time_constant:
        raise CalibrationError(
            f"{ch.name}: the fitted time constant reaches the search limit "
            f"{opts.max_time_constant * 1e3:.0f} ms: the response is not a delayed first-order "
            "lag of the command (wrong topic, or a controller far slower than the model)"
        )


def _result(ch, p, b: Best, grid, boot: list[Best], sub_dt: float, gain: float) -> ChannelFit:
    """The fit's figures."""
    fitted = model.response(p, b.delay, b.lam, b.gain, b.offset, b.limit)
    resid = p.y - fitted
    tss = float(np.sum((p.y - p.y.mean()) ** 2))
    r2 = 1.0 - float(resid @ resid) / tss if tss > 0 else 0.0

    def std(values) -> float:
        return float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")

    rms_profile = np.sqrt(grid.min(axis=0) / p.samples)
    return ChannelFit(
        name=ch.name,
        delay_steps=int(b.delay),
        delay=b.delay * sub_dt,
        delay_std=std([r.delay for r in boot]) * sub_dt,
        time_constant=b.lam,
        time_constant_std=std([r.lam for r in boot]),
        gain=b.gain,
        gain_std=std([r.gain for r in boot]),
        offset=b.offset,
        offset_std=std([r.offset for r in boot]) if ch.name != "thrust" else 0.0,
        accel_limit=b.limit,
        accel_limit_std=std([r.limit for r in boot]) if b.limit > 0 else 0.0,
        limit_gain=gain,
        rms_residual=float(np.sqrt(np.mean(resid**2))),
        r2=r2,
        samples=p.samples,
        duration=float(p.t[-1] - p.t[0]),
        bootstrap=len(boot),
        profile=tuple(float(x) for x in rms_profile),
    )
