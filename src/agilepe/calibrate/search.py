"""The least-squares search behind a channel's fit: delay on its grid, the filter's shape, gain.

A channel's model is y = gain · F(u(t − d)) + offset, F a unit-gain filter of shape (λ, L):
time constant λ and, for a body rate, a slew limit L (0: none). gain and offset enter
linearly, so for any (d, λ, L) they have a closed form and the residual sum of squares RSS is
a function of the shape and d alone. d is searched exhaustively on its integer grid (an index
shift per delay, `agilepe.calibrate.model`); the shape on a grid of candidates, then refined
around the best grid point — λ alone by bounded Brent minimization, a limited shape by
Nelder–Mead in (log λ, log L), since the two trade off along a curved valley (a slower lag or
a lower slope explain the same late response).

The bootstrap's refits cannot afford Nelder–Mead on a slew-limited shape (each evaluation is
a pass of a nonlinear recursion in Python): they search a fine mesh of shapes around the fit,
whose outputs are computed once, and move to the minimum of a quadratic through the mesh's
best 3 × 3 points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from agilepe.calibrate import model

LIMITS = np.geomspace(1.0, 1000.0, 25)
"""Slew-limit candidates (the channel's unit per s, rad/s² for the rates): steps of about
33 %, from below a quadrotor's yaw authority to above the slope of a rate command smoothed by
a few ms."""
INACTIVE = float(LIMITS[-2])
"""A limit this high or higher is called inactive: the channel is fitted without one."""
CHUNK = 64
"""Shapes filtered side by side in one pass (bounds the memory of a pass to CHUNK outputs)."""
COARSE_SAMPLES = 2000
"""Samples the global delay search looks at (evenly thinned); the neighbourhood of its best
delay is then searched with every sample. The basin of the right delay is wide (a fraction of
the excitation's shortest hold), so a thinned log finds it; precision needs all samples."""
NEAR = 4
"""Delays (sub-steps) either side of the coarse best that are searched with every sample."""
SIMPLEX = np.array([[0.0, 0.0], [0.4, 0.0], [0.0, 0.3]])
"""Nelder–Mead's first simplex around a limited grid point, in (log λ, log L): about one
grid step each way."""
CACHE_BYTES = 256 * 2**20
"""Largest filter outputs a search keeps between its coarse and its fine pass (else it filters
twice): a limited grid of a minute's log takes about 30 MB."""


def lambda_grid(max_time_constant: float) -> np.ndarray:
    """λ candidates (s): 0 (no smoothing) and a log grid from 0.2 ms up to the maximum.

    Coarse (steps of about 35 %): the grid only has to land in the right basin, Brent's method
    then refines between the best point's neighbours."""
    return np.concatenate([[0.0], np.geomspace(2e-4, max_time_constant, 24)])


def shapes(lams: np.ndarray, limits: np.ndarray | None = None) -> np.ndarray:
    """(λ, limit) candidates (K, 2): every λ unlimited, or every λ with every limit."""
    lams = np.asarray(lams, np.float64)
    if limits is None:
        return np.column_stack([lams, np.zeros_like(lams)])
    lam, lim = np.meshgrid(lams, np.asarray(limits, np.float64), indexing="ij")
    return np.column_stack([lam.ravel(), lim.ravel()])


@dataclass(frozen=True)
class Space:
    """The shapes one channel's search covers."""

    shapes: np.ndarray
    """(λ, limit) candidates (K, 2)."""
    outputs: np.ndarray | None = None
    """Their filter outputs (K, pad + n), computed once; None: filtered per search, and the
    best refined by Brent."""
    mesh: tuple[int, int] | None = None
    """With `outputs`: the shapes are a regular (λ, limit) mesh of this size, interpolated."""

    @property
    def limited(self) -> bool:
        """Whether the shapes carry a slew limit."""
        return bool(np.any(self.shapes[:, 1] > 0))


@dataclass(frozen=True)
class Best:
    """One fitted (d, λ, L) with its linear parameters and RSS."""

    delay: int
    lam: float
    gain: float
    offset: float
    rss: float
    limit: float = 0.0


def linear_fit(m: np.ndarray, y: np.ndarray, offset: bool) -> tuple[np.ndarray, ...]:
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


def outputs(p: model.Prepared, shp: np.ndarray) -> np.ndarray:
    """Unit-gain outputs (K, pad + n) of each shape: unlimited ones by a linear filter each,
    limited ones side by side."""
    shp = np.asarray(shp, np.float64).reshape(-1, 2)
    if not np.any(shp[:, 1] > 0):
        return np.stack([model.filtered(p, float(lam)) for lam in shp[:, 0]])
    return model.filtered_many(p, shp)


def rss_grid(
    p: model.Prepared, y: np.ndarray, delays: np.ndarray, space: Space, offset: bool
) -> np.ndarray:
    """RSS (len(shapes), len(delays)) of the best gain (and offset) at every (shape, d)."""
    shp = space.shapes
    out = np.empty((len(shp), len(delays)))
    for lo in range(0, len(shp), CHUNK):
        outs = space.outputs[lo : lo + CHUNK] if space.outputs is not None else None
        if outs is None:
            outs = outputs(p, shp[lo : lo + CHUNK])
        for k, o in enumerate(outs):
            out[lo + k] = linear_fit(model.sampled(p, o, delays), y, offset)[2]
    return out


def at(
    p: model.Prepared, y: np.ndarray, delay: int, lam: float, offset: bool, limit: float = 0.0
) -> Best:
    """The linear parameters and RSS at one (d, λ, L)."""
    m = model.sampled(p, model.filtered(p, lam, limit), np.array([delay]))
    g, c, r = linear_fit(m, y, offset)
    return Best(delay, lam, float(g[0]), float(c[0]), float(r[0]), limit)


def _neighbours(values: np.ndarray, x: float) -> tuple[float, float]:
    """The grid values either side of grid value x (x itself at an end)."""
    v = np.unique(values)
    i = int(np.argmin(np.abs(v - x)))
    return float(v[max(i - 1, 0)]), float(v[min(i + 1, len(v) - 1)])


def _brent(f, lo: float, hi: float, xatol: float) -> float | None:
    """The bounded minimizer of f on [lo, hi], or None when the interval is empty."""
    if not hi > lo:
        return None
    return float(minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol}).x)


def refine(
    p: model.Prepared, y: np.ndarray, delay: int, space: Space, k: int, offset: bool
) -> Best:
    """Refine shape `k` at a fixed delay: λ by Brent between its grid neighbours, a limited
    shape by Nelder–Mead from it."""
    lam, lim = (float(x) for x in space.shapes[k])
    best = at(p, y, delay, lam, offset, lim)
    lam_lo, lam_hi = _neighbours(space.shapes[space.shapes[:, 1] == lim, 0], lam)
    if lim <= 0.0:
        x = _brent(lambda v: at(p, y, delay, v, offset).rss, lam_lo, lam_hi, 1e-6)
        if x is not None:
            cand = at(p, y, delay, x, offset)
            best = cand if cand.rss < best.rss else best
        return best
    # λ and L trade off along a curved valley (a slower lag or a lower slope both explain a
    # late response), which a search along one axis at a time crawls through: Nelder–Mead in
    # (log λ, log L) follows it. λ = 0 (no lag) is the smallest grid λ, equivalent at any dt.
    lam_min = float(np.min(space.shapes[space.shapes[:, 0] > 0, 0]))
    lam_max = float(np.max(space.shapes[:, 0]))

    def rss(x: np.ndarray) -> float:
        lam_x = float(np.clip(math.exp(x[0]), lam_min, lam_max))
        return at(p, y, delay, lam_x, offset, math.exp(x[1])).rss

    x0 = np.array([math.log(max(lam, lam_min)), math.log(lim)])
    res = minimize(
        rss, x0, method="Nelder-Mead",
        options={"xatol": 2e-3, "fatol": 1e-7 * best.rss, "initial_simplex": x0 + SIMPLEX},
    )  # fmt: skip
    lam_x = float(np.clip(math.exp(res.x[0]), lam_min, lam_max))
    cand = at(p, y, delay, lam_x, offset, math.exp(res.x[1]))
    return cand if cand.rss < best.rss else best


def _vertex(r: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Fractional mesh index of the minimum of a quadratic through the 3 × 3 points around
    (i, j) — cross term included, as the λ–L valley runs diagonally; (i, j) where the mesh
    ends or the quadratic has no minimum within a step."""
    if not (0 < i < r.shape[0] - 1 and 0 < j < r.shape[1] - 1):
        return float(i), float(j)
    x, z = (a.ravel() for a in np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], indexing="ij"))
    basis = np.column_stack([np.ones(9), x, z, x * x, x * z, z * z])
    c = np.linalg.lstsq(basis, r[i - 1 : i + 2, j - 1 : j + 2].ravel(), rcond=None)[0]
    hess = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    if np.linalg.det(hess) <= 0 or hess[0, 0] <= 0:
        return float(i), float(j)
    dx, dz = np.linalg.solve(hess, -c[1:3])
    if abs(dx) > 1 or abs(dz) > 1:
        return float(i), float(j)
    return i + float(dx), j + float(dz)


def interpolate(
    p: model.Prepared, y: np.ndarray, delay: int, space: Space, column: np.ndarray, offset: bool
) -> Best:
    """The mesh's best shape at one delay, moved to the minimum of the quadratic around it."""
    nl, nm = space.mesh  # type: ignore[misc]
    r = column.reshape(nl, nm)
    i, j = np.unravel_index(int(np.argmin(r)), r.shape)
    lam_axis, lim_axis = space.shapes[::nm, 0], space.shapes[:nm, 1]
    x, z = _vertex(r, int(i), int(j))
    k = i * nm + j
    g, c, rss = linear_fit(model.sampled(p, space.outputs[k], np.array([delay])), y, offset)
    grid = Best(
        delay, float(lam_axis[i]), float(g[0]), float(c[0]), float(rss[0]), float(lim_axis[j])
    )
    if (x, z) == (i, j):
        return grid
    lam = float(np.interp(x, np.arange(nl), lam_axis))
    lim = float(np.exp(np.interp(z, np.arange(nm), np.log(lim_axis))))
    cand = at(p, y, delay, lam, offset, lim)
    return cand if cand.rss < grid.rss else grid


def search(
    p: model.Prepared,
    y: np.ndarray,
    delays: np.ndarray,
    space: Space,
    offset: bool,
    refine_below: float | None = None,
) -> tuple[Best, np.ndarray]:
    """The best (d, shape, gain, offset) over the delay grid and the shapes (grid, then
    refined), and the grid's RSS (len(shapes), len(delays)): exact near the best delay,
    elsewhere from the thinned samples scaled to the whole log; at the delays refined, the
    refined RSS replaces its grid point's. With `refine_below`, a grid whose best RSS is not
    below it returns its best point unrefined (a search not worth finishing)."""
    stride = p.samples // COARSE_SAMPLES
    size = len(space.shapes) * (p.pad + len(p.u)) * 4
    if space.outputs is None and space.limited and size <= CACHE_BYTES:
        # The limited filters are the search's cost: run them once for both passes.
        out = np.concatenate([outputs(p, space.shapes[i : i + CHUNK]).astype(np.float32)
                              for i in range(0, len(space.shapes), CHUNK)])  # fmt: skip
        space = Space(space.shapes, out)
    if stride > 1 and len(delays) > 2 * NEAR + 1:
        sel = slice(None, None, stride)
        grid = rss_grid(p.take(sel), y[sel], delays, space, offset) * (p.samples / len(y[sel]))
        di = int(np.argmin(grid.min(axis=0)))
        near = np.abs(delays - delays[di]) <= NEAR
        grid[:, near] = rss_grid(p, y, delays[near], space, offset)
    else:
        grid = rss_grid(p, y, delays, space, offset)
    ki, di = np.unravel_index(np.argmin(grid), grid.shape)
    if refine_below is not None and grid[ki, di] >= refine_below:
        lam, lim = (float(x) for x in space.shapes[ki])
        return at(p, y, int(delays[di]), lam, offset, lim), grid
    # The grid's best delay may shift by one once the shape is refined: try its neighbours too.
    cands = []
    for j in range(max(di - 1, 0), min(di + 2, len(delays))):
        cands.append(best_at(p, y, int(delays[j]), space, grid[:, j], offset))
        # Where refined, the grid holds the refined RSS: a shared delay is chosen on it.
        k = int(np.argmin(grid[:, j]))
        grid[k, j] = min(grid[k, j], cands[-1].rss)
    return min(cands, key=lambda b: b.rss), grid


def best_at(
    p: model.Prepared, y: np.ndarray, delay: int, space: Space, column: np.ndarray, offset: bool
) -> Best:
    """The refined best shape at one delay, from that delay's column of the grid."""
    if space.mesh is not None:
        return interpolate(p, y, delay, space, column, offset)
    return refine(p, y, delay, space, int(np.argmin(column)), offset)


def mesh_around(p: model.Prepared, fits: list[Best], lams: np.ndarray) -> Space:
    """A fine (λ, limit) mesh covering the limited fits `fits`, its outputs computed once:
    what the bootstrap's refits search instead of refining."""
    lo_l, hi_l = min(b.lam for b in fits), max(b.lam for b in fits)
    if lo_l <= lams[1]:
        lam_axis = np.concatenate([[0.0], np.geomspace(lams[1], max(hi_l * 2, lams[3]), 6)])
    else:
        lam_axis = np.geomspace(lo_l / 2, hi_l * 2, 7)
    lo_m, hi_m = min(b.limit for b in fits), max(b.limit for b in fits)
    lim_axis = np.geomspace(lo_m / 1.15, hi_m * 1.15, 7)
    shp = shapes(lam_axis, lim_axis)
    return Space(shp, outputs(p, shp), (len(lam_axis), len(lim_axis)))
