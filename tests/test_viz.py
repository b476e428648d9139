"""Replay and payoff figures: valid PNGs, the drawn content reacts to its inputs, shape checks."""

import math

import matplotlib.image
import numpy as np
import pytest
from matplotlib.patches import Circle, Rectangle, Wedge

from agilepe.viz import replay
from agilepe.viz.replay import payoff_figure, plot_payoff, plot_replay, replay_figure

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
E, T, A = 2, 40, 3


def _yaw_quat(yaw):
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], -1)


@pytest.fixture
def episode():
    """Two pursuers and one evader circling the arena centre, cameras facing along the track."""
    t = np.linspace(0.0, 4.0, T)
    phase = t[None, :, None] + np.array([0.0, 0.5, 2.0])[None, None, :]
    pos = np.stack([2 * np.cos(phase), 2 * np.sin(phase), 1.0 + 0.1 * phase], -1)
    pos = np.broadcast_to(pos, (E, T, A, 3)).copy()
    vel = np.gradient(pos, t, axis=1)
    quat = np.broadcast_to(_yaw_quat(phase + np.pi / 2), (E, T, A, 4)).copy()
    return {"pos": pos, "vel": vel, "quat": quat, "num_pursuers": 2}


def _read_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 1000
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4) and min(image.shape[:2]) > 200
    return image


OBSTACLES = np.array(
    [[[1.0, 1.0, 0.3, 2.0], [-1.5, 0.5, 0.4, 1.5]], [[0, 0, 0.3, 2.5], [0, 0, 0, 0]]]
)


@pytest.mark.parametrize("obstacles", [None, OBSTACLES], ids=["no-obstacles", "obstacles"])
@pytest.mark.parametrize("lengths", [None, np.array([40, 12])], ids=["full", "lengths"])
def test_replay_writes_a_png(tmp_path, episode, obstacles, lengths):
    out = tmp_path / "figs" / "replay.png"
    assert (
        plot_replay(out, **episode, obstacles=obstacles, lengths=lengths, titles=["a", "b"]) == out
    )
    _read_png(out)


def test_replay_content_follows_the_inputs(tmp_path, episode):
    base = _read_png(plot_replay(tmp_path / "base.png", **episode))
    variants = {
        "obstacles": dict(obstacles=OBSTACLES),
        "lengths": dict(lengths=[40, 12]),
        "fov": dict(fov_half_angle_deg=80.0),
    }
    for name, kwargs in variants.items():
        other = _read_png(plot_replay(tmp_path / f"{name}.png", **episode, **kwargs))
        assert other.shape == base.shape
        assert np.abs(other - base).sum() > 50, f"{name} did not change the figure"
    # One row per episode: a single episode makes a much shorter figure.
    first = {k: v[:1] if isinstance(v, np.ndarray) else v for k, v in episode.items()}
    one = _read_png(plot_replay(tmp_path / "one.png", **first))
    assert base.shape[0] > 1.5 * one.shape[0]


def test_replay_figure_draws_each_element(episode):
    lengths = [40, 12]
    fig = replay_figure(**episode, obstacles=OBSTACLES, lengths=lengths)
    assert len(fig.axes) == 2 * E
    for e in range(E):
        top, side = fig.axes[2 * e : 2 * e + 2]
        real = int((OBSTACLES[e, :, 2] > 0).sum())  # zero radius is padding
        assert sum(isinstance(p, Circle) for p in top.patches) == real
        # Arena outline plus one rectangle per cylinder in the side view.
        assert sum(isinstance(p, Rectangle) for p in side.patches) == 1 + real
        wedges = [p for p in top.patches if isinstance(p, Wedge)]
        assert len(wedges) == 2 * replay.FOV_SNAPSHOTS  # pursuers only
        # Pursuer 0 starts at phase 0 facing yaw 90°: a level camera gives a 45..135° wedge.
        assert wedges[0].center == pytest.approx(tuple(episode["pos"][e, 0, 0, :2]))
        assert (wedges[0].theta1, wedges[0].theta2) == pytest.approx((45.0, 135.0))
        for ax in (top, side):
            tracks = [line for line in ax.lines if len(line.get_xdata()) > 1]
            assert len(tracks) == A
            assert all(len(line.get_xdata()) == lengths[e] for line in tracks)
            red, _, blue, _ = np.array([line.get_color() for line in tracks]).T
            assert list(red > blue) == [True, True, False]  # pursuers red, evader blue
            assert len(ax.collections) == A  # one velocity quiver per agent


def test_body_x_axis_and_fov_footprint():
    np.testing.assert_allclose(replay._body_x(np.array([1.0, 0, 0, 0])), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(
        replay._body_x(_yaw_quat(np.array(np.pi / 2))), [0, 1, 0], atol=1e-12
    )
    # Pitch down by 30° about body y (FLU: +pitch tilts +x towards −z).
    pitch = np.radians(30.0)
    down = replay._body_x(np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0]))
    np.testing.assert_allclose(down, [np.cos(pitch), 0, -np.sin(pitch)], atol=1e-12)

    level = replay._fov_wedge(np.zeros(3), np.array([0.0, 1.0, 0.0]), math.radians(45), "r")
    assert (level.theta1, level.theta2) == pytest.approx((45.0, 135.0))
    tilted = replay._fov_wedge(np.zeros(3), down, math.radians(45), "r")
    spread = math.degrees(math.asin(math.sin(math.radians(45)) / math.cos(pitch)))
    assert (tilted.theta1, tilted.theta2) == pytest.approx((-spread, spread))
    steep = np.array([math.cos(math.radians(60)), 0.0, -math.sin(math.radians(60))])
    full = replay._fov_wedge(np.zeros(3), steep, math.radians(45), "r")
    assert full.theta2 - full.theta1 == pytest.approx(360.0)


@pytest.mark.parametrize(
    "override, message",
    [
        ({"pos": np.zeros((E, T, 3))}, r"pos must have shape \(E, T, A, 3\), got \(2, 40, 3\)"),
        ({"pos": np.zeros((E, T, A, 2))}, r"pos must have shape \(E, T, A, 3\)"),
        (
            {"vel": np.zeros((E, T - 1, A, 3))},
            r"vel must have shape \(E, T, A, 3\) = \(2, 40, 3, 3\)",
        ),
        ({"quat": np.zeros((E, T, A, 3))}, r"quat must have shape \(E, T, A, 4\)"),
        ({"num_pursuers": 4}, r"num_pursuers = 4 must be an integer in \[0, A\] = \[0, 3\]"),
        ({"obstacles": np.zeros((E, 2, 3))}, r"obstacles must have shape \(E, K, 4\)"),
        ({"obstacles": np.zeros((1, 2, 4))}, r"obstacles must have shape \(E, K, 4\) with E = 2"),
        ({"lengths": np.array([40])}, r"lengths must have shape \(E,\) = \(2,\)"),
        ({"lengths": np.array([41, 3])}, r"lengths must be integers in \[1, T\] = \[1, 40\]"),
        ({"lengths": np.array([0, 3])}, r"lengths must be integers"),
        ({"titles": ["only one"]}, r"titles must have E = 2 entries, got 1"),
        ({"arena": (6, 6)}, r"arena must have shape \(3,\)"),
        ({"fov_half_angle_deg": 0.0}, r"fov_half_angle_deg = 0.0 must be in \(0, 180\]"),
    ],
)
def test_replay_rejects_bad_shapes(tmp_path, episode, override, message):
    with pytest.raises(ValueError, match=message):
        plot_replay(tmp_path / "bad.png", **(episode | override))
    assert not (tmp_path / "bad.png").exists()


def test_payoff_heatmap(tmp_path):
    matrix = np.array([[0.62, 0.31, np.nan], [0.9, 0.05, 0.44]])
    out = plot_payoff(
        tmp_path / "payoff.png",
        matrix,
        ["MAPPO", "self-play"],
        ["static", "zigzag", "MAPPO"],
        "In-FOV",
    )
    image = _read_png(out)
    other = plot_payoff(tmp_path / "other.png", matrix[::-1], ["a", "b"], ["c", "d", "e"], "In-FOV")
    assert _read_png(other).shape == image.shape
    assert np.abs(_read_png(other) - image).sum() > 50


def test_payoff_figure_annotates_every_cell():
    matrix = np.array([[0.62, 0.31, np.nan], [0.9, 0.05, 0.44]])
    fig = payoff_figure(matrix, ["MAPPO", "self-play"], ["static", "zigzag", "MAPPO"], "In-FOV")
    ax, colorbar = fig.axes
    assert [t.get_text() for t in ax.texts] == ["0.62", "0.31", "–", "0.90", "0.05", "0.44"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["MAPPO", "self-play"]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("evader", "pursuer")
    assert colorbar.get_ylabel() == "pursuer in-FOV rate"
    assert ax.images[0].get_clim() == (0.0, 1.0)  # rates: the full [0, 1] scale
    # Other payoffs (outside [0, 1]) get their own colour range.
    other = payoff_figure(np.array([[-3.0, 12.5]]), ["p"], ["e1", "e2"], "Return", "return")
    assert other.axes[0].images[0].get_clim() == (-3.0, 12.5)


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.zeros(3), ["a"], ["b"]), r"matrix must have shape \(R, C\)"),
        ((np.zeros((2, 3)), ["a"], ["b", "c", "d"]), "row_labels has 1 labels, matrix has 2 rows"),
        ((np.zeros((2, 3)), ["a", "b"], ["c"]), "col_labels has 1 labels, matrix has 3 columns"),
    ],
)
def test_payoff_rejects_bad_shapes(tmp_path, args, message):
    with pytest.raises(ValueError, match=message):
        plot_payoff(tmp_path / "bad.png", *args, "t")
