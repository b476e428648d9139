"""Actuator response (the paper's ResponseTool): sliding-window delay, smoothing, gain errors.

A command issued at control step k is held for one control step. Each channel sees it after
its delay d (whole RK4 sub-steps, per drone), then through a first-order filter with time
constant λ, then times its gain. Because commands only change at control steps, the delayed
command during step k is one of two history entries, switching at sub-step d mod n; so the
window is a short history of control commands, not of sub-steps.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.sim.config import SimConfig
from agilepe.sim.kinematics import Comps
from agilepe.sim.randomization import DroneParams, max_delay_substeps


@struct.dataclass
class ActuatorState:
    """Internal state of the actuator model."""

    history: Array
    """Past commands (…, H, 4) as [T, ωx, ωy, ωz], most recent first."""
    output: Array
    """Smoothed, pre-gain response (…, 4) at the end of the last sub-step."""


def history_length(cfg: SimConfig) -> int:
    """Number of control commands the delay window must remember."""
    return max_delay_substeps(cfg) // cfg.substeps + 2


def smoothing_alpha(cfg: SimConfig) -> float:
    """Per-sub-step gain of the exact zero-order-hold first-order filter."""
    lam = cfg.actuator.smoothing
    return 1.0 if lam <= 0.0 else 1.0 - math.exp(-cfg.sub_dt / lam)


def init(command: Array, cfg: SimConfig) -> ActuatorState:
    """Actuator at rest on `command` (…, 4) physical [T, ω], e.g. hover."""
    command = jnp.asarray(command, jnp.float32)
    h = history_length(cfg)
    hist = jnp.broadcast_to(command[..., None, :], (*command.shape[:-1], h, 4))
    return ActuatorState(history=hist, output=command)


def _select(history: Array, index: Array) -> Array:
    """history[..., index, :] for a per-drone index (…,).

    A chain of selects over the few window entries: it stays elementwise, so it fuses with
    the filter, where a gather or a one-hot reduction would each need a pass of their own.
    """
    out = history[..., 0, :]
    for i in range(1, history.shape[-2]):
        out = jnp.where((index == i)[..., None], history[..., i, :], out)
    return out


@struct.dataclass
class Window:
    """What the delay window feeds the filter during one control step, per channel [T, ωx, ωy, ωz]."""

    before: Comps
    """Delayed command until the switch sub-step."""
    after: Comps
    """Delayed command from the switch sub-step on."""
    switch: Comps
    """Sub-step index (0…n−1) at which `after` takes over, int32."""
    gain: Comps
    """Gain applied to the filter output."""


def begin_step(
    state: ActuatorState, command: Array, params: DroneParams, cfg: SimConfig
) -> tuple[Array, Window]:
    """Push one control command (…, 4) [T, ω] into the window; return the new history and window."""
    n = cfg.substeps
    command = jnp.asarray(command, jnp.float32)
    hist = jnp.concatenate([command[..., None, :], state.history[..., :-1, :]], axis=-2)
    gain = (params.thrust_gain, *split3(params.rate_gain))
    if not cfg.actuator.enabled:
        now = split4(command)
        zero = tuple(jnp.zeros(command.shape[:-1], jnp.int32) for _ in range(4))
        return hist, Window(before=now, after=now, switch=zero, gain=gain)
    q_t, r_t = params.thrust_delay // n, params.thrust_delay % n
    q_w, r_w = params.rate_delay // n, params.rate_delay % n
    before_t, after_t = _select(hist[..., :1], q_t + 1), _select(hist[..., :1], q_t)
    before_w, after_w = _select(hist[..., 1:], q_w + 1), _select(hist[..., 1:], q_w)
    return hist, Window(
        before=(before_t[..., 0], *split3(before_w)),
        after=(after_t[..., 0], *split3(after_w)),
        switch=(r_t, r_w, r_w, r_w),
        gain=gain,
    )


def substep(window: Window, output: Comps, j: Array | int, cfg: SimConfig) -> tuple[Comps, Comps]:
    """Advance the filter through sub-step j; return (new filter output, applied [T, ωx, ωy, ωz])."""
    if not cfg.actuator.enabled:
        return window.after, tuple(c * g for c, g in zip(window.after, window.gain))
    alpha = smoothing_alpha(cfg)
    out = tuple(
        o + alpha * (jnp.where(j >= s, b, a) - o)
        for o, a, b, s in zip(output, window.before, window.after, window.switch)
    )
    return out, tuple(o * g for o, g in zip(out, window.gain))


def split3(x: Array) -> Comps:
    """(…, 3) → three (…,) arrays."""
    return x[..., 0], x[..., 1], x[..., 2]


def split4(x: Array) -> Comps:
    """(…, 4) → four (…,) arrays."""
    return x[..., 0], x[..., 1], x[..., 2], x[..., 3]
