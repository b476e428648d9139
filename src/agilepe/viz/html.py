"""Interactive 3-D replays in one self-contained HTML file (plotly, its JavaScript embedded).

The page holds one plotly figure per episode and a drop-down that shows one of them. Each
figure has the arena, both drones' whole trajectories, and an animation (play / pause and a
time slider) of the drones, the pursuer's FOV cone and the line of sight, coloured by the
visibility state of that frame (green: the evader is in the pursuer's view; grey: hidden),
which the title also names. Plotly's JavaScript is embedded in the page (as
`include_plotlyjs=True` would) and nothing is fetched when it opens, so it works offline.
Conventions as :mod:`agilepe.viz.replay` (ENU world, camera along body +x, (w, x, y, z)).
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.io.json import to_json_plotly
from plotly.offline import get_plotlyjs

from agilepe.viz.casestudy import cone_triangles
from agilepe.viz.replay import _body_x

MAX_FRAMES = 250
"""Animation frames per episode at most: longer episodes are shown every k-th step."""
CONE_LENGTH = 1.0
"""Length (m) of the drawn FOV cone."""
CONE_SIDES = 16
SEEN, HIDDEN = "#2ca02c", "#7f7f7f"
PURSUER, EVADER = "#d62728", "#1f77b4"


def _cone_mesh(apex, axis, half_angle: float) -> dict:
    """x, y, z of a cone's apex and rim (vertex 0 is the apex) for a Mesh3d trace."""
    tri = cone_triangles(apex, axis, half_angle, CONE_LENGTH, CONE_SIDES)
    pts = np.concatenate([tri[:1, 0], tri[:, 1]]).astype(np.float32)
    return {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}


def _arena_lines(arena) -> go.Scatter3d:
    x, y, z = arena[0] / 2, arena[1] / 2, arena[2]
    ring = [(-x, -y), (x, -y), (x, y), (-x, y), (-x, -y)]
    pts: list = []
    for h in (0.0, z):
        pts += [(a, b, h) for a, b in ring] + [(None, None, None)]
    for a, b in ring[:4]:
        pts += [(a, b, 0.0), (a, b, z), (None, None, None)]
    xs, ys, zs = zip(*pts)
    return go.Scatter3d(
        x=xs, y=ys, z=zs, mode="lines", line=dict(color="#aaaaaa", width=2, dash="dash"),
        hoverinfo="skip", showlegend=False, name="arena",
    )  # fmt: skip


def _xyz(points) -> dict:
    """x, y, z lists of (N, 3) points, to the millimetre (the page stays small)."""
    p = np.round(np.asarray(points, np.float64), 3)
    return {"x": p[:, 0].tolist(), "y": p[:, 1].tolist(), "z": p[:, 2].tolist()}


def _moving(pos_t, quat_p, seen: bool, num_pursuers: int, half: float) -> list[dict]:
    """The animated traces of one frame, as plain plotly specs: FOV cone, drones, LOS."""
    A = pos_t.shape[0]
    colors = [PURSUER] * num_pursuers + [SEEN if seen else EVADER] * (A - num_pursuers)
    cone = _cone_mesh(pos_t[0], _body_x(quat_p), half)
    return [
        {"type": "mesh3d", **_xyz(np.stack([cone["x"], cone["y"], cone["z"]], -1))},
        {"type": "scatter3d", **_xyz(pos_t), "mode": "markers",
         "marker": {"size": 7, "color": colors, "line": {"color": "black", "width": 1}}},
        {"type": "scatter3d", **_xyz([pos_t[0], pos_t[num_pursuers]]), "mode": "lines",
         "line": {"color": SEEN if seen else HIDDEN, "width": 5 if seen else 2}},
    ]  # fmt: skip


def episode_spec(
    episode: dict, dt: float, arena: Sequence[float], fov_half_angle_deg: float
) -> dict:
    """The plotly figure (as its JSON-able spec: data, layout, frames) of one episode
    {title, pos (T, A, 3), quat (T, A, 4), visible (T,), num_pursuers}; `dt` is the control
    step (s). Frames are plain dicts: plotly.py's validation of hundreds of frame objects
    cost seconds, for nothing plotly.js does not check itself."""
    pos = np.asarray(episode["pos"], np.float32)
    quat = np.asarray(episode["quat"], np.float32)
    vis = np.asarray(episode["visible"], bool)
    n = int(episode.get("num_pursuers", 1))
    T, A = pos.shape[:2]
    if pos.ndim != 3 or T < 1 or quat.shape != (T, A, 4) or vis.shape != (T,) or not 1 <= n < A:
        raise ValueError(
            f"episode needs pos (T, A, 3), quat (T, A, 4), visible (T,) and 1 ≤ num_pursuers "
            f"< A; got {pos.shape}, {quat.shape}, {vis.shape}, {n}"
        )
    half = math.radians(fov_half_angle_deg)
    stride = max(1, math.ceil(T / MAX_FRAMES))
    steps = list(range(0, T, stride))
    if steps[-1] != T - 1:
        steps.append(T - 1)
    title = episode.get("title", "episode")

    def label(t: int) -> str:
        state = "evader IN VIEW" if vis[t] else "evader hidden"
        return f"{html.escape(title)}: t = {(t + 1) * dt:5.2f} s, {state}"

    static = [_arena_lines(arena)]
    for a in range(A):
        static.append(
            go.Scatter3d(
                x=pos[:, a, 0], y=pos[:, a, 1], z=pos[:, a, 2], mode="lines",
                line=dict(color=PURSUER if a < n else EVADER, width=3), opacity=0.45,
                name="pursuer" if a < n else "evader", hoverinfo="skip",
            )
        )  # fmt: skip
    first = _moving(pos[0], quat[0, 0], bool(vis[0]), n, half)
    k = len(static)
    first[0].update(i=[0] * CONE_SIDES, j=list(range(1, CONE_SIDES + 1)),
                    k=[s % CONE_SIDES + 1 for s in range(1, CONE_SIDES + 1)],
                    color=PURSUER, opacity=0.25, name="FOV cone", hoverinfo="skip")  # fmt: skip
    first[1].update(name="drones", showlegend=False)
    first[2].update(name="line of sight", showlegend=False, hoverinfo="skip")
    frames = [
        {
            "name": str(t),
            "data": _moving(pos[t], quat[t, 0], bool(vis[t]), n, half),
            "traces": [k, k + 1, k + 2],
            "layout": {"title": {"text": label(t)}},
        }
        for t in steps
    ]
    ms = int(round(stride * dt * 1000))
    play = dict(frame=dict(duration=ms, redraw=True), transition=dict(duration=0), fromcurrent=True)
    still = dict(frame=dict(duration=0, redraw=True), transition=dict(duration=0), mode="immediate")
    slider = dict(
        active=0, currentvalue=dict(prefix="step "), pad=dict(t=30),
        steps=[dict(method="animate", label=str(t + 1), args=[[str(t)], still]) for t in steps],
    )  # fmt: skip
    buttons = [
        dict(label="▶ play", method="animate", args=[None, play]),
        dict(label="❚❚ pause", method="animate", args=[[None], still]),
    ]
    sx, sy, sz = (float(v) for v in arena)
    fig = go.Figure(data=static)
    fig.update_layout(
        title=dict(text=label(0)),
        height=720,
        margin=dict(l=0, r=0, t=50, b=0),
        legend=dict(x=0.01, y=0.98),
        scene=dict(
            xaxis=dict(range=[-sx / 2, sx / 2], title="x (m)"),
            yaxis=dict(range=[-sy / 2, sy / 2], title="y (m)"),
            zaxis=dict(range=[0.0, sz], title="z (m)"),
            aspectmode="manual",
            aspectratio=dict(x=sx / max(sx, sy), y=sy / max(sx, sy), z=sz / max(sx, sy)),
        ),
        updatemenus=[dict(type="buttons", direction="left", x=0.0, y=0.0, buttons=buttons)],
        sliders=[slider],
    )
    spec = fig.to_plotly_json()
    spec["data"] = [*spec["data"], *first]
    spec["frames"] = frames
    return spec


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:12px}} .episode{{display:none}}
.episode.shown{{display:block}} .plotly-graph-div{{height:720px;width:100%}}</style>
<script>{plotlyjs}</script></head>
<body><h2>{title}</h2>
<p><label for="episode-select">episode </label><select id="episode-select">{options}</select>
 &nbsp; green: the evader is in the pursuer's {fov:g}° cone and unoccluded; grey: hidden.</p>
{figures}
<script>
(function () {{
  var select = document.getElementById("episode-select");
  // An episode's figure is drawn the first time it is shown: each 3-D scene is a WebGL
  // context, costly to start, and a hidden one would be drawn at the wrong size anyway.
  function show(i) {{
    document.querySelectorAll(".episode").forEach(function (d) {{ d.classList.remove("shown"); }});
    document.getElementById("episode-" + i).classList.add("shown");
    var div = document.getElementById("plot-" + i);
    if (div.dataset.drawn) {{ Plotly.Plots.resize(div); return div.drawn; }}
    div.dataset.drawn = "1";
    var spec = JSON.parse(document.getElementById("figure-" + i).textContent);
    div.drawn = Plotly.newPlot(div, spec.data, spec.layout, {{responsive: true}})
      .then(function () {{ return Plotly.addFrames(div, spec.frames); }});
    return div.drawn;
  }}
  window.agilepeShow = show;
  select.addEventListener("change", function () {{ show(select.value); }});
  show(0);
}})();
</script></body></html>
"""


def replay_html(
    episodes: Sequence[dict],
    dt: float,
    arena: Sequence[float] = (6.0, 6.0, 3.0),
    fov_half_angle_deg: float = 45.0,
    title: str = "AgilePE replay",
) -> str:
    """The HTML text of a page with one animated figure per episode (:func:`episode_spec`)
    and a drop-down to choose among them; plotly's JavaScript is embedded, once."""
    if not episodes:
        raise ValueError("replay_html needs at least one episode")
    if not dt > 0:
        raise ValueError(f"dt = {dt} must be positive")
    parts, options = [], []
    for i, ep in enumerate(episodes):
        spec = to_json_plotly(episode_spec(ep, dt, arena, fov_half_angle_deg))
        spec = spec.replace("</", "<\\/")  # JSON inside <script>: never close the element
        shown = " shown" if i == 0 else ""
        parts.append(
            f'<div class="episode{shown}" id="episode-{i}"><div class="plotly-graph-div" '
            f'id="plot-{i}"></div></div>\n'
            f'<script type="application/json" id="figure-{i}">{spec}</script>'
        )
        name = html.escape(str(ep.get("title", f"episode {i}")))
        options.append(f'<option value="{i}">{name}</option>')
    return PAGE.format(
        title=html.escape(title),
        plotlyjs=get_plotlyjs(),
        options="".join(options),
        figures="\n".join(parts),
        fov=2 * fov_half_angle_deg,
    )


def write_replay_html(path: str | os.PathLike, episodes: Sequence[dict], *args, **kwargs) -> Path:
    """Write :func:`replay_html` (same arguments, after `path`) to `path`; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(replay_html(episodes, *args, **kwargs), encoding="utf-8")
    return path


def recorded_episodes(result: dict, visible: Sequence, num_pursuers: int, dt: float) -> list:
    """The episodes of a `play(..., record=k)` result as :func:`replay_html` takes them, with
    the per-step `visible` states (k arrays) and a title naming each one's in-FOV rate."""
    traj = result["trajectory"]
    out = []
    for e, seen in enumerate(visible):
        n = int(traj["lengths"][e])
        end = " captured" if result["capture"][e] else ""
        end = " out of bounds" if result["out_of_bounds"][e] else end
        out.append(
            {
                "title": f"episode {e} (in-FOV {result['in_fov_rate'][e]:.2f}, "
                f"{n * dt:.1f} s{end})",
                "pos": traj["pos"][e, :n],
                "quat": traj["quat"][e, :n],
                "visible": np.asarray(seen, bool)[:n],
                "num_pursuers": num_pursuers,
            }
        )
    return out
