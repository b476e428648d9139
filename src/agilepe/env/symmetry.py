"""The arena's symmetries acting on observations and actions: mirror images and quarter turns.

The game looks the same in a world reflected across the x–z plane (y → −y) or turned by a
quarter turn about the vertical through the arena's centre, when the arena's floor is square
(a rectangle keeps only the half turn and the two mirrors). Element g ∈ [0, 8) is "reflect if
g is odd, then turn by (g // 2) quarter turns".

On an observation every world-frame vector (own position and velocity; each opponent's
relative position, velocity and body axes; teammates; obstacles) has its (x, y) part
reflected and turned, and the own attitude quaternion is mapped as the attitude it codes;
entries masked out (not visible, absent) keep their mask. In the heading frame
(`obs_frame: heading`) the vectors turn with the drone, so a turn acts on the own heading alone
(on nothing, with `observe_heading: false`), and a reflection mirrors every vector and the
order of the wall rays. On an action the thrust and the pitch rate are unchanged, and a
reflection flips the roll and yaw rates: angular velocity is a pseudovector, so the mirror
image of ω_B is −M ω_B with M = diag(1, −1, 1). A quarter turn leaves body-frame commands as
they are.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from agilepe.env.config import EnvConfig
from agilepe.env.observation import ATTITUDE, ENTRY, layout
from agilepe.sim import quaternion as Q

MIRRORED_RATES = (1, 3)
"""Action components (roll and yaw rate) whose sign a reflection flips."""


def elements(cfg: EnvConfig, group: str = "all") -> np.ndarray:
    """The elements of `group` in `cfg`'s arena. "all": eight on a square floor, else the four
    of a rectangle (identity, mirror, half turn, and the half turn of the mirror); "mirror":
    the identity and the mirror y → −y."""
    if group == "mirror":
        return np.array([0, 1])
    sx, sy, _ = cfg.arena
    return np.arange(8) if sx == sy else np.array([0, 1, 4, 5])


def _columns(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x columns, their y columns, the flag column that says each pair is valid or −1,
    command columns a reflection flips) of the observation."""
    lay = layout(cfg)
    xs: list[int] = []
    flags: list[int] = []

    def vectors(start: int, count: int, flag: int = -1) -> None:
        xs.extend(start + 3 * i for i in range(count))
        flags.extend([flag] * count)

    if "own_heading" in lay:
        vectors(lay["own_heading"].start, 1)
    vectors(lay["own_pos"].start, 1)
    if "own_attitude" in lay:
        vectors(lay["own_attitude"].start, 2)
    vectors(lay["own_vel"].start, 1)
    for o in range(cfg.max_opponents):
        hist, att = lay[f"opp{o}_history"].start, lay[f"opp{o}_attitude"].start
        for h in range(cfg.history):
            flag = hist + ENTRY * h + ENTRY - 1
            vectors(hist + ENTRY * h, 2, flag)
            vectors(att + ATTITUDE * h, 2, flag)
    for k in range(cfg.max_opponents - 1):
        start = lay[f"mate{k}"].start
        vectors(start, 2, start + 6)
    for k in range(cfg.observed_obstacles):
        start = lay[f"obstacle{k}"].start
        xs.append(start)
        flags.append(start + 4)
    cmd = lay["own_commands"].start
    flips = [cmd + 4 * c + r for c in range(cfg.command_history) for r in MIRRORED_RATES]
    x = np.asarray(xs, np.int32)
    return x, x + 1, np.asarray(flags, np.int32), np.asarray(flips, np.int32)


def _turn(x: Array, y: Array, g: Array) -> tuple[Array, Array]:
    """(x, y) reflected (odd g) and then turned by g // 2 quarter turns, elementwise."""
    y = jnp.where(g % 2 == 1, -y, y)
    k = g // 2
    turned_x = jnp.where(k == 0, x, jnp.where(k == 1, -y, jnp.where(k == 2, -x, y)))
    turned_y = jnp.where(k == 0, y, jnp.where(k == 1, x, jnp.where(k == 2, -y, -x)))
    return turned_x, turned_y


def transform_observation(obs: Array, g: Array, cfg: EnvConfig) -> Array:
    """Observations (n, obs_dim) as seen in the world transformed by elements g (n,)."""
    xc, yc, flag, flips = _columns(cfg)
    lay = layout(cfg)
    g = jnp.asarray(g)[:, None]
    # In the heading frame a turn of the world turns the heading and nothing else (every
    # vector turns with it); a reflection still mirrors every vector.
    framed = cfg.obs_frame == "heading"
    if cfg.heading_observed:
        per_pair = jnp.where(xc == lay["own_heading"].start, g, g % 2)
    else:  # without the heading a turn changes nothing the drone observes
        per_pair = g % 2 if framed else g
    x, y = obs[:, xc], obs[:, yc]
    tx, ty = _turn(x, y, per_pair)
    valid = jnp.where(flag >= 0, obs[:, np.maximum(flag, 0)] > 0.0, True)  # 0.5: remembered
    out = obs.at[:, xc].set(jnp.where(valid, tx, x)).at[:, yc].set(jnp.where(valid, ty, y))
    own_quat = lay.get("own_quat")
    if own_quat is not None:
        turn = g[:, 0] % 2 if framed else g[:, 0]
        out = out.at[:, own_quat].set(transform_quaternion(obs[:, own_quat], turn))
    if framed:  # a mirror sends the ray at +k·45° to the one at −k·45°
        walls = np.arange(lay["walls"].start, lay["walls"].stop)
        mirrored = walls[(-np.arange(len(walls))) % len(walls)]
        out = out.at[:, walls].set(jnp.where(g % 2 == 1, obs[:, mirrored], obs[:, walls]))
    return out.at[:, flips].set(jnp.where(g % 2 == 1, -obs[:, flips], obs[:, flips]))


def transform_action(action: Array, g: Array) -> Array:
    """Normalized actions (n, 4) in the world transformed by elements g (n,)."""
    flips = np.isin(np.arange(4), MIRRORED_RATES)
    return action * jnp.where((jnp.asarray(g)[:, None] % 2 == 1) & flips, -1.0, 1.0)


def transform_state_vectors(v: Array, g: Array) -> Array:
    """World vectors (…, 3) transformed by one element g (a scalar): z is left as it is."""
    x, y = _turn(v[..., 0], v[..., 1], jnp.asarray(g))
    return jnp.stack([x, y, v[..., 2]], -1)


def transform_quaternion(q: Array, g: Array) -> Array:
    """Attitudes (…, 4) transformed by one element g: R → M R M for the mirror (M = diag(1,
    −1, 1), so body x and z map like world vectors), then the quarter turns about z."""
    g = jnp.asarray(g)
    q = q * jnp.where((g % 2 == 1)[..., None], jnp.array([1.0, -1.0, 1.0, -1.0]), 1.0)
    half = (g // 2) * (jnp.pi / 4)
    zero = jnp.zeros_like(half)
    turn = jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], -1)
    return Q.multiply(turn, q)


def keep_hemisphere(transformed: Array, original: Array, cfg: EnvConfig) -> Array:
    """Transformed observations (n, obs_dim) whose own quaternion has the sign of the
    original's w: the same attitude, but where the rollouts put it. A turned quaternion
    otherwise lands in the w < 0 half about as often as not, which the policy meets in under
    0.1 % of its own steps (a drone that has turned past 180°)."""
    q = layout(cfg).get("own_quat")
    if q is None:
        return transformed
    flip = (transformed[:, q.start] < 0) != (original[:, q.start] < 0)
    return transformed.at[:, q].set(jnp.where(flip[:, None], -transformed[:, q], transformed[:, q]))
