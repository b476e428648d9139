"""Episode replays (top and side views) and payoff heatmaps as PNG files, rendered headless.

Figures are built on `matplotlib.figure.Figure` with an Agg canvas, never through pyplot, so
nothing needs a display and no global figure state leaks between calls (or threads).

Conventions match the simulator: the arena is centred on the origin in x and y with the floor
at z = 0; quaternions are (w, x, y, z), body → world, in the FLU body frame whose +x axis is the
camera axis; agents are ordered pursuers first, then evaders.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle, Wedge

FOV_RANGE = 1.0
"""Radius (m) of the drawn FOV wedges: a sketch of the view direction, not the sensor range."""
ARROW_SECONDS = 0.25
"""Velocity arrows are drawn as the distance travelled in this many seconds."""
VELOCITY_ARROWS = 8
"""About this many velocity arrows per trajectory."""
FOV_SNAPSHOTS = 4
"""FOV wedges drawn per pursuer, evenly spread over its trajectory."""


def _shaped(name: str, x, shape: tuple, text: str) -> np.ndarray:
    """`x` as a float array, checked against `shape` (None matches any size)."""
    a = np.asarray(x, np.float64)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        raise ValueError(f"{name} must have shape {text}, got {a.shape}")
    return a


def _body_x(quat: np.ndarray) -> np.ndarray:
    """World direction (…, 3) of the body +x (camera) axis of unit quaternions (…, 4)."""
    w, x, y, z = np.moveaxis(quat / np.linalg.norm(quat, axis=-1, keepdims=True), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1)


def _fov_wedge(center: np.ndarray, axis: np.ndarray, half_angle: float, color) -> Wedge:
    """Top-view footprint of the FOV cone about `axis` (azimuths only; radius FOV_RANGE)."""
    elevation = math.asin(float(np.clip(axis[2], -1.0, 1.0)))
    if half_angle >= math.pi / 2 - abs(elevation):
        # The cone contains the vertical: seen from above it covers every azimuth.
        lo, hi = 0.0, 360.0
    else:
        # Azimuthal half-width of a cone tilted by `elevation`: asin(sin α / cos el).
        spread = math.degrees(math.asin(math.sin(half_angle) / math.cos(elevation)))
        heading = math.degrees(math.atan2(axis[1], axis[0]))
        lo, hi = heading - spread, heading + spread
    return Wedge(tuple(center[:2]), FOV_RANGE, lo, hi, color=color, alpha=0.18, lw=0)


def _team_colors(num: int, cmap: str) -> list:
    return [matplotlib.colormaps[cmap](0.85 - 0.4 * i / max(num - 1, 1)) for i in range(num)]


def _draw_arena(top, side, arena: np.ndarray, obstacles: np.ndarray | None) -> None:
    x, y, z = arena
    style = dict(fill=False, ls="--", lw=1.0, color="0.4")
    top.add_patch(Rectangle((-x / 2, -y / 2), x, y, **style))
    side.add_patch(Rectangle((-x / 2, 0.0), x, z, **style))
    for ox, oy, r, h in [] if obstacles is None else obstacles:
        if r <= 0:
            continue  # padding slot of a batch with fewer obstacles
        top.add_patch(Circle((ox, oy), r, color="0.55", alpha=0.6, lw=0))
        side.add_patch(Rectangle((ox - r, 0.0), 2 * r, h, color="0.55", alpha=0.6, lw=0))
    pad = 0.3
    top.set_xlim(-x / 2 - pad, x / 2 + pad)
    top.set_ylim(-y / 2 - pad, y / 2 + pad)
    side.set_xlim(-x / 2 - pad, x / 2 + pad)
    side.set_ylim(-pad, z + pad)
    for ax, vertical in ((top, "y (m)"), (side, "z (m)")):
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel(vertical)


def replay_figure(
    pos,
    vel,
    quat,
    num_pursuers: int,
    arena: Sequence[float] = (6, 6, 3),
    obstacles=None,
    lengths=None,
    fov_half_angle_deg: float = 45.0,
    titles: Sequence[str] | None = None,
) -> Figure:
    """Figure of E episodes, one row each: top (x–y) and side (x–z) views with FOV wedges.

    pos, vel: (E, T, A, 3); quat: (E, T, A, 4); obstacles: (E, K, 4) cylinders [x, y, radius,
    height] (radius ≤ 0 marks padding); lengths: (E,) valid steps per episode (default T).
    Velocity arrows show the distance covered in ARROW_SECONDS.
    """
    pos = _shaped("pos", pos, (None, None, None, 3), "(E, T, A, 3)")
    E, T, A = pos.shape[:3]
    if min(E, T, A) == 0:
        raise ValueError(f"pos must have at least one episode, step and agent, got {pos.shape}")
    vel = _shaped("vel", vel, (E, T, A, 3), f"(E, T, A, 3) = {(E, T, A, 3)} like pos")
    quat = _shaped("quat", quat, (E, T, A, 4), f"(E, T, A, 4) = {(E, T, A, 4)} like pos")
    if int(num_pursuers) != num_pursuers or not 0 <= num_pursuers <= A:
        raise ValueError(f"num_pursuers = {num_pursuers} must be an integer in [0, A] = [0, {A}]")
    arena = _shaped("arena", arena, (3,), "(3,): x, y, z sizes in metres")
    if not np.all(arena > 0):
        raise ValueError(f"arena sizes must be positive, got {tuple(arena)}")
    if obstacles is not None:
        obstacles = _shaped("obstacles", obstacles, (E, None, 4), f"(E, K, 4) with E = {E}")
    if lengths is None:
        lengths = np.full(E, T)
    else:
        lengths = _shaped("lengths", lengths, (E,), f"(E,) = ({E},)")
        if np.any(lengths != np.round(lengths)) or np.any((lengths < 1) | (lengths > T)):
            raise ValueError(f"lengths must be integers in [1, T] = [1, {T}], got {lengths}")
        lengths = lengths.astype(int)
    if titles is not None and len(titles) != E:
        raise ValueError(f"titles must have E = {E} entries, got {len(titles)}")
    if not 0 < fov_half_angle_deg <= 180:
        raise ValueError(f"fov_half_angle_deg = {fov_half_angle_deg} must be in (0, 180]")
    half_angle = math.radians(fov_half_angle_deg)
    num_pursuers = int(num_pursuers)
    colors = _team_colors(num_pursuers, "Reds") + _team_colors(A - num_pursuers, "Blues")

    fig = Figure(figsize=(11, 4.4 * E + 0.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(E, 2, squeeze=False, width_ratios=[arena[1], arena[2] * 1.6])
    for e in range(E):
        top, side = axes[e]
        steps = int(lengths[e])
        _draw_arena(top, side, arena, None if obstacles is None else obstacles[e])
        title = f"episode {e}" if titles is None else titles[e]
        top.set_title(f"{title}: top view, {steps} steps", fontsize=10)
        side.set_title(f"{title}: side view", fontsize=10)
        stride = max(1, steps // VELOCITY_ARROWS)
        arrows = np.arange(0, steps, stride)
        snapshots = np.unique(np.linspace(0, steps - 1, FOV_SNAPSHOTS).round().astype(int))
        for a in range(A):
            p, v, c = pos[e, :steps, a], vel[e, :steps, a], colors[a]
            if a < num_pursuers:
                axis = _body_x(quat[e, snapshots, a])
                for t, d in zip(snapshots, axis):
                    top.add_patch(_fov_wedge(p[t], d, half_angle, "tab:red"))
            for ax, j in ((top, 1), (side, 2)):
                ax.plot(p[:, 0], p[:, j], color=c, lw=1.4)
                ax.plot(p[0, 0], p[0, j], "o", color=c, ms=6, mec="k", mew=0.6)
                ax.plot(p[-1, 0], p[-1, j], "X", color=c, ms=8, mec="k", mew=0.6)
                ax.quiver(
                    p[arrows, 0],
                    p[arrows, j],
                    v[arrows, 0],
                    v[arrows, j],
                    color=c,
                    angles="xy",
                    scale_units="xy",
                    scale=1.0 / ARROW_SECONDS,
                    width=0.004,
                )
    handles = [
        Line2D([], [], color=_team_colors(1, "Reds")[0], label="pursuer"),
        Line2D([], [], color=_team_colors(1, "Blues")[0], label="evader"),
        Line2D([], [], ls="", marker="o", color="0.5", mec="k", label="start"),
        Line2D([], [], ls="", marker="X", color="0.5", mec="k", label="end"),
        Patch(color="tab:red", alpha=0.18, label=f"FOV ±{fov_half_angle_deg:g}°"),
        Patch(color="0.55", alpha=0.6, label="obstacle"),
    ]
    fig.legend(handles=handles, loc="outside upper center", ncol=len(handles), fontsize=9)
    return fig


def plot_replay(path: str | os.PathLike, *args, **kwargs) -> Path:
    """PNG at `path` of :func:`replay_figure` (its arguments, after `path`); returns the path."""
    return _save(replay_figure(*args, **kwargs), path)


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=100)
    return path


def payoff_figure(
    matrix,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    title: str,
    value_label: str = "pursuer in-FOV rate",
) -> Figure:
    """Heatmap of a payoff matrix (rows pursuers, columns evaders) with annotated cells."""
    return payoff_panels([(matrix, row_labels, col_labels, title)], value_label)


def payoff_panels(panels: Sequence[tuple], value_label: str = "pursuer in-FOV rate") -> Figure:
    """Heatmaps side by side, one per (matrix, row_labels, col_labels, title) (e.g. FSP, PFSP)."""
    if not panels:
        raise ValueError("payoff_panels needs at least one matrix")
    shaped = [_payoff_checked(*p) for p in panels]
    width = sum(2.2 + 0.9 * m.shape[1] for m, *_ in shaped)
    height = max(1.6 + 0.6 * m.shape[0] for m, *_ in shaped)
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(shaped), squeeze=False)[0]
    for ax, panel in zip(axes, shaped, strict=True):
        _draw_payoff(fig, ax, *panel, value_label)
    return fig


def _payoff_checked(matrix, row_labels, col_labels, title) -> tuple:
    m = _shaped("matrix", matrix, (None, None), "(R, C): pursuers × evaders")
    rows, cols = m.shape
    if rows == 0 or cols == 0:
        raise ValueError(f"matrix must have at least one row and column, got {m.shape}")
    if len(row_labels) != rows:
        raise ValueError(f"row_labels has {len(row_labels)} labels, matrix has {rows} rows")
    if len(col_labels) != cols:
        raise ValueError(f"col_labels has {len(col_labels)} labels, matrix has {cols} columns")
    return m, row_labels, col_labels, title


def _draw_payoff(fig, ax, m, row_labels, col_labels, title, value_label) -> None:
    rows, cols = m.shape
    finite = m[np.isfinite(m)]
    # Rates get the full [0, 1] scale so figures compare; other payoffs use their own range.
    if finite.size == 0 or (finite.min() >= 0 and finite.max() <= 1):
        lo, hi = 0.0, 1.0
    else:
        lo, hi = float(finite.min()), float(finite.max())
        if lo == hi:
            lo, hi = lo - 0.5, hi + 0.5
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    image = ax.imshow(np.ma.masked_invalid(m), cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
    for i in range(rows):
        for j in range(cols):
            v = m[i, j]
            shade = (v - lo) / (hi - lo) if math.isfinite(v) else 1.0
            # viridis is dark at the low end: white text there, black on the bright end.
            ax.text(
                j,
                i,
                f"{v:.2f}" if math.isfinite(v) else "–",
                ha="center",
                va="center",
                fontsize=9,
                color="white" if shade < 0.6 else "black",
            )
    long_labels = max(len(str(s)) for s in col_labels) > 6
    ax.set_xticks(range(cols), [str(s) for s in col_labels], rotation=30 if long_labels else 0)
    if long_labels:
        for label in ax.get_xticklabels():
            label.set_horizontalalignment("right")
    ax.set_yticks(range(rows), [str(s) for s in row_labels])
    ax.set_xlabel("evader")
    ax.set_ylabel("pursuer")
    ax.set_title(title)
    fig.colorbar(image, ax=ax, label=value_label)


def plot_payoff(
    path: str | os.PathLike,
    matrix,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    title: str,
    value_label: str = "pursuer in-FOV rate",
) -> Path:
    """PNG at `path` of :func:`payoff_figure` (same arguments); returns the path."""
    return _save(payoff_figure(matrix, row_labels, col_labels, title, value_label), path)


def plot_payoff_panels(path: str | os.PathLike, panels: Sequence[tuple]) -> Path:
    """PNG at `path` of :func:`payoff_panels`; returns the path."""
    return _save(payoff_panels(panels), path)
