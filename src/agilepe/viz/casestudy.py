"""Case-study figures like the paper's: one episode per pairing, in 3-D and from above.

Each row is one case (one episode of one pairing): a 3-D view and a top view of both drones'
trajectories, velocity arrows every `ARROW_INTERVAL` seconds (the distance covered in
`ARROW_SECONDS`), the pursuer's FOV cone every `CONE_INTERVAL` seconds, start (o) and end (X)
markers, and the evader's positions while it was seen (dots). Built on an Agg canvas, never
through pyplot (headless, no global state). Conventions as :mod:`agilepe.viz.replay`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from agilepe.viz.replay import _body_x, _fov_wedge

ARROW_INTERVAL = 0.5
"""Seconds between velocity arrows."""
ARROW_SECONDS = 0.25
"""An arrow is the distance its drone covers in this many seconds at that velocity."""
CONE_INTERVAL = 2.0
"""Seconds between drawn FOV cones."""
CONE_LENGTH = 0.8
"""Length (m) of a drawn cone: a sketch of the view direction, not the sensor's range."""
PURSUER, EVADER = "tab:red", "tab:blue"


def cone_triangles(apex, axis, half_angle: float, length: float = CONE_LENGTH, n: int = 24):
    """(n, 3, 3) triangles of a cone's mantle: apex, and a ring at `length` along `axis` whose
    rim is `half_angle` (radians, capped at 89°) off the axis."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    a = min(half_angle, math.radians(89.0))
    theta = np.linspace(0.0, 2 * math.pi, n + 1)
    ring = apex + length * (
        math.cos(a) * axis + math.sin(a) * (np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * w)
    )
    return np.stack([np.broadcast_to(apex, (n, 3)), ring[:-1], ring[1:]], axis=1)


def _arena_box(ax, arena) -> None:
    x, y, z = arena[0] / 2, arena[1] / 2, arena[2]
    corners = [(-x, -y), (x, -y), (x, y), (-x, y), (-x, -y)]
    xs, ys = zip(*corners)
    for h in (0.0, z):
        ax.plot(xs, ys, [h] * 5, color="0.6", lw=0.6, ls="--")
    for cx, cy in corners[:4]:
        ax.plot([cx, cx], [cy, cy], [0.0, z], color="0.6", lw=0.6, ls="--")


def _case_checked(case: dict) -> dict:
    pos = np.asarray(case["pos"], np.float64)
    if pos.ndim != 3 or pos.shape[0] < 1 or pos.shape[2] != 3:
        raise ValueError(f"case pos must have shape (T, A, 3) with T ≥ 1, got {pos.shape}")
    T, A, _ = pos.shape
    vel = np.asarray(case["vel"], np.float64)
    quat = np.asarray(case["quat"], np.float64)
    if vel.shape != pos.shape or quat.shape != (T, A, 4):
        raise ValueError(f"case vel {vel.shape} / quat {quat.shape} must match pos {pos.shape}")
    visible = np.asarray(case.get("visible", np.zeros(T, bool)), bool)
    if visible.shape != (T,):
        raise ValueError(f"case visible must have shape ({T},), got {visible.shape}")
    n = int(case.get("num_pursuers", 1))
    if not 1 <= n < A:
        raise ValueError(f"num_pursuers = {n} must leave at least one evader among A = {A}")
    return {**case, "pos": pos, "vel": vel, "quat": quat, "visible": visible, "num_pursuers": n}


def casestudy_figure(
    cases: Sequence[dict],
    dt: float,
    arena: Sequence[float] = (6.0, 6.0, 3.0),
    fov_half_angle_deg: float = 45.0,
) -> Figure:
    """Figure of the cases, one row each (3-D view, top view).

    A case is {title, pos, vel (T, A, 3), quat (T, A, 4), visible (T,) the pursuer's view of
    the first evader, num_pursuers (default 1)}, e.g. from
    :func:`agilepe.eval.casestudy.case_episodes`; `dt` is the control step in seconds.
    """
    if not cases:
        raise ValueError("casestudy_figure needs at least one case")
    if not dt > 0:
        raise ValueError(f"dt = {dt} must be positive")
    cases = [_case_checked(c) for c in cases]
    arena = np.asarray(arena, np.float64)
    half = math.radians(fov_half_angle_deg)
    fig = Figure(figsize=(12, 5.0 * len(cases) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    every = max(1, int(round(ARROW_INTERVAL / dt)))
    cone_every = max(1, int(round(CONE_INTERVAL / dt)))
    for row, case in enumerate(cases):
        ax3 = fig.add_subplot(len(cases), 2, 2 * row + 1, projection="3d")
        top = fig.add_subplot(len(cases), 2, 2 * row + 2)
        pos, vel, quat, n = case["pos"], case["vel"], case["quat"], case["num_pursuers"]
        T = pos.shape[0]
        arrows = np.arange(0, T, every)
        _arena_box(ax3, arena)
        x, y = arena[0] / 2, arena[1] / 2
        top.add_patch(Rectangle((-x, -y), 2 * x, 2 * y, fill=False, ls="--", lw=1.0, color="0.4"))
        for a in range(pos.shape[1]):
            color = PURSUER if a < n else EVADER
            p, v = pos[:, a], vel[:, a]
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=color, lw=1.3)
            top.plot(p[:, 0], p[:, 1], color=color, lw=1.3)
            for ax, pt in ((ax3, p[0]), (top, p[0, :2])):
                ax.plot(*pt, "o", color=color, ms=7, mec="k", mew=0.6)
            for ax, pt in ((ax3, p[-1]), (top, p[-1, :2])):
                ax.plot(*pt, "X", color=color, ms=9, mec="k", mew=0.6)
            q, d = p[arrows], v[arrows] * ARROW_SECONDS
            ax3.quiver(*q.T, *d.T, color=color, lw=1.0, arrow_length_ratio=0.3)
            top.quiver(
                q[:, 0], q[:, 1], d[:, 0], d[:, 1], color=color, angles="xy",
                scale_units="xy", scale=1.0, width=0.004,
            )  # fmt: skip
        e = pos[:, n]
        seen = case["visible"]
        top.plot(e[seen, 0], e[seen, 1], ".", color="gold", ms=4, zorder=3)
        ax3.plot(e[seen, 0], e[seen, 1], e[seen, 2], ".", color="gold", ms=3)
        for t in range(0, T, cone_every):
            axis = _body_x(quat[t, 0])
            mantle = cone_triangles(pos[t, 0], axis, half)
            ax3.add_collection3d(
                Poly3DCollection(mantle, facecolor=PURSUER, edgecolor="none", alpha=0.15)
            )
            top.add_patch(_fov_wedge(pos[t, 0], axis, half, PURSUER))
        ax3.set(xlim=(-x, x), ylim=(-y, y), zlim=(0.0, arena[2]))
        ax3.set_box_aspect(tuple(arena))
        ax3.set_xlabel("x (m)")
        ax3.set_ylabel("y (m)")
        ax3.set_zlabel("z (m)")
        ax3.view_init(elev=28, azim=-60)
        top.set(xlim=(-x - 0.3, x + 0.3), ylim=(-y - 0.3, y + 0.3), aspect="equal")
        top.set_xlabel("x (m)")
        top.set_ylabel("y (m)")
        secs = T * dt
        title = case.get("title", f"case {row}")
        ax3.set_title(f"{title}: 3-D, {secs:.1f} s", fontsize=10)
        top.set_title(case.get("subtitle", f"{title}: top view"), fontsize=9)
    handles = [
        Line2D([], [], color=PURSUER, label="pursuer"),
        Line2D([], [], color=EVADER, label="evader"),
        Line2D([], [], ls="", marker="o", color="0.5", mec="k", label="start"),
        Line2D([], [], ls="", marker="X", color="0.5", mec="k", label="end"),
        Line2D([], [], ls="", marker=".", color="gold", label="evader seen"),
        Patch(color=PURSUER, alpha=0.2, label=f"FOV ±{fov_half_angle_deg:g}° every {CONE_INTERVAL:g} s"),
        Line2D([], [], marker=r"$\rightarrow$", ls="", color="k", ms=10,
               label=f"velocity × {ARROW_SECONDS:g} s every {ARROW_INTERVAL:g} s"),
    ]  # fmt: skip
    fig.legend(handles=handles, loc="outside upper center", ncol=4, fontsize=9)
    return fig


def plot_casestudy(path: str | os.PathLike, *args, dpi: int = 90, **kwargs) -> Path:
    """PNG at `path` of :func:`casestudy_figure` (its arguments, after `path`); returns it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    casestudy_figure(*args, **kwargs).savefig(path, format="png", dpi=dpi)
    return path
