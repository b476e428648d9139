"""Least-squares fit of the actuator model (delay, time constant λ, gain) to a logged channel.

The model (`agilepe.calibrate.model`) is y = gain · F_λ(u(t − d)) (+ offset for the body
rates: a gyro bias), with d a whole number of simulator sub-steps. The fit is separable:

- gain and offset enter linearly, so for any (d, λ) they are the closed-form least-squares
  solution, and the residual sum of squares RSS(d, λ) is a function of d and λ alone;
- d is searched on the integer grid 0 … max_delay, exhaustively. The simulator can only
  delay by whole sub-steps, so a continuous delay would have to be rounded anyway, and the
  model's output is piecewise constant in a continuous d (no gradient to follow) while RSS
  over d has a local minimum per period of a periodic excitation: a grid search is exact for
  the model class and never stalls in a wrong minimum. It costs an index shift per delay
  (the filter is shift-invariant, one pass per λ serves every d);
- λ is searched on a log grid, then refined by bounded Brent minimization
  (`scipy.optimize.minimize_scalar`) around the best grid point.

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
from scipy.optimize import minimize_scalar

from agilepe.calibrate import model
from agilepe.calibrate.series import UNITS, CalibrationError, Channel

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


def lambda_grid(max_time_constant: float) -> np.ndarray:
    """λ candidates (s): 0 (no smoothing) and a log grid from 0.2 ms up to the maximum.

    Coarse (steps of about 35 %): the grid only has to land in the right basin, Brent's method
    then refines between the best point's neighbours."""
    return np.concatenate([[0.0], np.geomspace(2e-4, max_time_constant, 24)])


def _linear(m: np.ndarray, y: np.ndarray, offset: bool) -> tuple[np.ndarray, ...]:
    """Closed-form gain, offset and RSS of y ≈ gain · m (+ offset), per row of m (D, N)."""
    n = y.shape[-1]
    sy, syy = y.sum(), float(y @ y)
    sm, smm, smy = m.sum(-1), np.einsum("dn,dn->d", m, m), np.einsum("dn,n->d", m, y)
    if offset:
        cmm = smm - sm * sm / n
        cmy = smy - sm * sy / n
        gain = cmy / np.where(cmm > 0, cmm, np.inf)
        off = (sy - gain * sm) / n
        rss = (syy - sy * sy / n) - gain * cmy
    else:
        gain = smy / np.where(smm > 0, smm, np.inf)
        off = np.zeros_like(gain)
        rss = syy - gain * smy
    return gain, off, np.maximum(rss, 0.0)


@dataclass(frozen=True)
class _Best:
    delay: int
    lam: float
    gain: float
    offset: float
    rss: float


def rss_grid(
    p: model.Prepared, y: np.ndarray, delays: np.ndarray, lams: np.ndarray, offset: bool
) -> np.ndarray:
    """RSS (len(lams), len(delays)) of the best gain (and offset) at every (λ, d)."""
    out = np.empty((len(lams), len(delays)))
    for i, lam in enumerate(lams):
        out[i] = _linear(model.sampled(p, model.filtered(p, lam), delays), y, offset)[2]
    return out


def _at(p: model.Prepared, y: np.ndarray, delay: int, lam: float, offset: bool) -> _Best:
    """The linear parameters and RSS at one (d, λ)."""
    m = model.sampled(p, model.filtered(p, lam), np.array([delay]))
    g, c, r = _linear(m, y, offset)
    return _Best(delay, lam, float(g[0]), float(c[0]), float(r[0]))


def refine(
    p: model.Prepared, y: np.ndarray, delay: int, lams: np.ndarray, near: int, offset: bool
) -> _Best:
    """Brent-refine λ at a fixed delay, between the grid neighbours of grid point `near`."""
    lo, hi = lams[max(near - 1, 0)], lams[min(near + 1, len(lams) - 1)]
    best = _at(p, y, delay, float(lams[near]), offset)
    if hi > lo:
        res = minimize_scalar(
            lambda lam: _at(p, y, delay, lam, offset).rss,
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-6},
        )
        cand = _at(p, y, delay, float(res.x), offset)
        if cand.rss < best.rss:
            best = cand
    return best


COARSE_SAMPLES = 2000
"""Samples the global delay search looks at (evenly thinned); the neighbourhood of its best
delay is then searched with every sample. The basin of the right delay is wide (a fraction of
the excitation's shortest hold), so a thinned log finds it; precision needs all samples."""
NEAR = 4
"""Delays (sub-steps) either side of the coarse best that are searched with every sample."""


def search(
    p: model.Prepared, y: np.ndarray, delays: np.ndarray, lams: np.ndarray, offset: bool
) -> tuple[_Best, np.ndarray]:
    """The best (d, λ, gain, offset) over the delay grid and λ (grid, then refined), and the
    grid's RSS (len(lams), len(delays)): exact near the best delay, elsewhere from the
    thinned samples scaled to the whole log."""
    stride = p.samples // COARSE_SAMPLES
    if stride > 1 and len(delays) > 2 * NEAR + 1:
        sel = slice(None, None, stride)
        grid = rss_grid(p.take(sel), y[sel], delays, lams, offset) * (p.samples / len(y[sel]))
        di = int(np.argmin(grid.min(axis=0)))
        near = np.abs(delays - delays[di]) <= NEAR
        grid[:, near] = rss_grid(p, y, delays[near], lams, offset)
    else:
        grid = rss_grid(p, y, delays, lams, offset)
    li, di = np.unravel_index(np.argmin(grid), grid.shape)
    # The grid's best delay may shift by one once λ is refined: try its neighbours too.
    cands = [
        refine(p, y, int(delays[j]), lams, int(np.argmin(grid[:, j])), offset)
        for j in range(max(di - 1, 0), min(di + 2, len(delays)))
    ]
    return min(cands, key=lambda b: b.rss), grid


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
    free, shared, grids = _fit(preps, ys, offsets, delays, lams)
    for ch, p, f, sh in zip(chans, preps, free, shared):  # before spending time on refits
        _verify(ch, p, f, delays, sub_dt, opts)
        _verify(ch, p, sh, delays, sub_dt, opts)
    rng = np.random.default_rng(opts.seed)
    boot_free: list[list[_Best]] = [[] for _ in chans]
    boot_shared: list[list[_Best]] = [[] for _ in chans]
    # Channels sampled together (the three gyro axes) are resampled together: the same blocks
    # keep whatever their errors share.
    together = all(np.array_equal(p.t, preps[0].t) for p in preps)
    for _ in range(opts.bootstrap):
        subs, ys = [], []
        for j, p in enumerate(preps):
            if j == 0 or not together:
                spacing = float(np.median(np.diff(p.t))) if p.samples > 1 else 1.0
                idx = _blocks(p.samples, int(round(opts.block / max(spacing, 1e-9))), rng)
            subs.append(p.take(idx))
            ys.append(p.y[idx])
        # Near the fit: delays within ±10 sub-steps, λ within ±6 grid points.
        lo, hi = min(b.delay for b in free) - 10, max(b.delay for b in free) + 10
        sub_d = delays[(delays >= lo) & (delays <= hi)]
        k = [int(np.searchsorted(lams, b.lam)) for b in free]
        sub_l = lams[max(min(k) - 6, 0) : max(k) + 7]
        f, s, _ = _fit(subs, ys, offsets, sub_d, sub_l)
        for j in range(len(chans)):
            boot_free[j].append(f[j])
            boot_shared[j].append(s[j])

    def results(bests, boots):
        return [
            _result(ch, p, b, g, delays, boot, sub_dt, opts)
            for ch, p, b, g, boot in zip(chans, preps, bests, grids, boots)
        ]

    return GroupFit(free=results(free, boot_free), shared=results(shared, boot_shared))


def _fit(preps, ys, offsets, delays, lams) -> tuple[list[_Best], list[_Best], list[np.ndarray]]:
    """Each channel's best (d, λ, gain, offset), the same with one shared d, and the grids."""
    free, grids = [], []
    for p, y, off in zip(preps, ys, offsets):
        best, grid = search(p, y, delays, lams, off)
        free.append(best)
        grids.append(grid)
    if len(preps) == 1:
        return free, free, grids
    total = sum(p.samples * np.log(np.maximum(g.min(axis=0), 1e-300)) for p, g in zip(preps, grids))
    j = int(np.argmin(total))
    shared = [
        refine(p, y, int(delays[j]), lams, int(np.argmin(g[:, j])), off)
        for p, y, g, off in zip(preps, ys, grids, offsets)
    ]
    return free, shared, grids


def _verify(ch: Channel, p: model.Prepared, b: _Best, delays, sub_dt: float, opts) -> None:
    """Refuse a fit that does not describe the log: poor, inverted, or at a search limit."""
    fitted = model.response(p, b.delay, b.lam, b.gain, b.offset)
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
    if b.lam >= 0.99 * opts.max_time_constant:
        raise CalibrationError(
            f"{ch.name}: the fitted time constant reaches the search limit "
            f"{opts.max_time_constant * 1e3:.0f} ms: the response is not a delayed first-order "
            "lag of the command (wrong topic, or a controller far slower than the model)"
        )


def _result(ch, p, b, grid, delays, boot, sub_dt, opts) -> ChannelFit:
    """The fit's figures."""
    fitted = model.response(p, b.delay, b.lam, b.gain, b.offset)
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
        rms_residual=float(np.sqrt(np.mean(resid**2))),
        r2=r2,
        samples=p.samples,
        duration=float(p.t[-1] - p.t[0]),
        bootstrap=len(boot),
        profile=tuple(float(x) for x in rms_profile),
    )
