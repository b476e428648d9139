"""Step responses: of the rotor-level plant and of the training simulator's actuator model.

One step per channel (collective thrust, roll, pitch, yaw rate) from hover; the measured
signal is what the airframe does: the mass-normalized rotor thrust and the true body rate
in MuJoCo, the applied thrust and rate (per 1.6 ms sub-step) in `agilepe.sim`. Numbers per
response: delay (time to 10 % of the step), rise time (10 → 90 %), overshoot (% of the step
beyond its end value) and the settled value's error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agilepe.sim.config import RandomizationConfig, SimConfig
from agilepe.transfer.mujoco_plant import MujocoPlant

CHANNELS = ("thrust", "roll", "pitch", "yaw")
"""Step channels, in CTBR order."""


@dataclass(frozen=True)
class StepMetrics:
    """Delay, rise time, overshoot and final error of one step response."""

    delay: float
    """Seconds from the step to 10 % of it (inf if never reached)."""
    rise: float
    """Seconds from 10 % to 90 % of the step (inf if 90 % is never reached)."""
    overshoot: float
    """Largest excursion beyond the end value, in % of the step (≥ 0)."""
    final_error: float
    """Mean over the last 10 % of the record minus the end value, in % of the step."""


def step_metrics(t: np.ndarray, y: np.ndarray, start: float, end: float) -> StepMetrics:
    """Metrics of a response y(t) (t from the step, s) to a step from `start` to `end`."""
    t, y = np.asarray(t, np.float64), np.asarray(y, np.float64)
    if t.shape != y.shape or t.ndim != 1 or len(t) < 10:
        raise ValueError(
            f"t and y must be equal 1-D arrays of ≥ 10 samples, got {t.shape}, {y.shape}"
        )
    span = end - start
    if span == 0:
        raise ValueError("a step needs start != end")
    frac = (y - start) / span  # 0 before, 1 at the end value, whichever the direction
    t10, t90 = _first(t, frac >= 0.1), _first(t, frac >= 0.9)
    tail = frac[int(0.9 * len(frac)) :]
    return StepMetrics(
        delay=t10,
        rise=t90 - t10,
        overshoot=max(0.0, float(np.max(frac)) - 1.0) * 100.0,
        final_error=(float(np.mean(tail)) - 1.0) * 100.0,
    )


def _first(t: np.ndarray, hit: np.ndarray) -> float:
    """First time `hit` holds, interpolated to within the sample (inf if never)."""
    idx = np.flatnonzero(hit)
    return float(t[idx[0]]) if len(idx) else float("inf")


Trace = tuple[np.ndarray, np.ndarray, float, float]
"""(t from the step (s), response, start value, end value) of one step."""


def plant_step(plant: MujocoPlant, channel: str, size: float, duration: float = 0.4) -> Trace:
    """(t, y, start, end) of a MuJoCo plant step from hover: thrust by `size` m/s², or one
    body rate by `size` rad/s; y is the rotor thrust / mass or the true body rate."""
    axis = _axis(channel)
    g = plant.gravity
    plant.reset(np.array([[0.0, 0.0, 2.0]]))
    thrust, rates = g, np.zeros(3)
    if axis < 0:
        thrust = g + size
    else:
        rates[axis] = size
    plant.command(0, thrust, rates)
    dt = plant.cfg.physics_dt
    n = round(duration / dt)
    t, y = np.zeros(n + 1), np.zeros(n + 1)
    y[0] = plant.thrust[0] if axis < 0 else 0.0
    for i in range(1, n + 1):
        plant.step(1)
        t[i] = i * dt
        y[i] = plant.thrust[0] if axis < 0 else plant.omega[0, axis]
    start = g if axis < 0 else 0.0
    return t, y, start, start + size


def sim_step(
    channel: str, size: float, duration: float = 0.4, cfg: SimConfig | None = None
) -> Trace:
    """(t, y, start, end) of the same step through the training simulator's actuator model
    (nominal: no randomization), y the applied thrust or rate per RK4 sub-step."""
    import jax
    import jax.numpy as jnp

    from agilepe import sim

    cfg = cfg or SimConfig(randomization=RandomizationConfig(enabled=False))
    axis = _axis(channel)
    g = cfg.gravity
    state = sim.reset(jax.random.PRNGKey(0), cfg, jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    thrust, rates = g, np.zeros(3)
    if axis < 0:
        thrust = g + size
    else:
        rates[axis] = size
    step = jax.jit(
        lambda s: sim.applied_response(s, jnp.float32(thrust), jnp.asarray(rates, jnp.float32), cfg)
    )
    ys = []
    for _ in range(round(duration / cfg.control_dt)):
        state, applied = step(state)
        ys.append(np.asarray(applied[:, 0 if axis < 0 else 1 + axis]))
    y = np.concatenate([[g if axis < 0 else 0.0], np.concatenate(ys)])
    t = np.arange(len(y)) * cfg.sub_dt
    start = g if axis < 0 else 0.0
    return t, y, start, start + size


def _axis(channel: str) -> int:
    """−1 for thrust, else the body axis of a rate channel."""
    if channel not in CHANNELS:
        raise ValueError(f"channel {channel!r} must be one of {', '.join(CHANNELS)}")
    return CHANNELS.index(channel) - 1
