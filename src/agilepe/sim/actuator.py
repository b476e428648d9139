"""Actuator response (the paper's ResponseTool): sliding-window delay, smoothing, gain noise.

A command issued at control step k is held for one control step. Each channel sees it after
its delay d (whole RK4 sub-steps, per drone), then through a first-order filter with time
constant λ (one per channel, or one for all) whose body-rate outputs may change by at most a
configured angular acceleration (a torque limit, optionally scaled per episode), then times
its gain. Commands and delays
change only at control steps, so the delayed command during step k is one of two history
entries, switching at sub-step d mod n; the window is a short history of control commands,
not of sub-steps.

Both the gain and the delay vary in time (with randomization on; amplitudes from
:mod:`agilepe.sim.randomization`, scaled by the curriculum strength):

- gain = per-episode bias × (1 + a·ξ), ξ uniform in [−1, 1] per channel and control step:
  the paper's stochastic multiplicative noise, held for the step like the command itself.
- each channel's delay is its per-episode centre plus a lazy random walk: every control
  step −1, 0 or +1 sub-step, equally likely, held inside ± the fluctuation bound. Why a walk
  of single sub-steps and not a redraw every k steps: the window reads the command issued d
  sub-steps ago, and for those reads to stay in issue order (no command replayed after a
  newer one) the read time t − d may never go back, i.e. the delay may grow by at most one
  sub-step per control step. A walk keeps that by construction and symmetrically (a shrinking
  delay skips at most one sub-step of a command, never a whole burst), where a redraw would
  need its upward jumps cut into ramps anyway. Its stationary distribution is uniform over
  the range and each episode starts from it, so the delay statistics do not depend on the
  time in the episode; it crosses the range in the order of (2·bound + 1)² steps, about 5 s
  for the thrust delay (bound 8 sub-steps) and 1.3 s for the rates (4): latency that drifts
  within an episode, not white noise.

The noise is a counter-based hash of (the drone's per-episode seed, the step count, the
channel): pure, no PRNG key through `sim.step`, elementwise so it fuses with the rest, and
a resumed run replays it exactly.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.sim.config import SimConfig
from agilepe.sim.kinematics import Comps
from agilepe.sim.randomization import DroneParams, max_delay_substeps, mix32


@struct.dataclass
class ActuatorState:
    """Internal state of the actuator model."""

    history: Array
    """Past commands (…, H, 4) as [T, ωx, ωy, ωz], most recent first."""
    output: Array
    """Smoothed, pre-gain response (…, 4) at the end of the last sub-step."""
    walk: Array
    """Delay walk positions (…, 2) [thrust, rates] in sub-steps around the centres, int32."""
    step: Array
    """Control steps taken this episode (…,), uint32: the counter of the noise stream."""


def history_length(cfg: SimConfig) -> int:
    """Number of control commands the delay window must remember."""
    return max_delay_substeps(cfg) // cfg.substeps + 2


def smoothing_alpha(lam: float, sub_dt: float) -> float:
    """Per-sub-step gain of the exact zero-order-hold first-order filter of time constant λ."""
    return 1.0 if lam <= 0.0 else 1.0 - math.exp(-sub_dt / lam)


def smoothing_alphas(cfg: SimConfig) -> tuple[float, float, float, float]:
    """The filter gain of each channel [T, ωx, ωy, ωz]."""
    lams = cfg.actuator.smoothing_per_channel
    return tuple(smoothing_alpha(lam, cfg.sub_dt) for lam in lams)  # type: ignore[return-value]


def init(command: Array, cfg: SimConfig, params: DroneParams | None = None) -> ActuatorState:
    """Actuator at rest on `command` (…, 4) physical [T, ω], e.g. hover; the delay walks start
    from their stationary (uniform) distribution, drawn from `params.seed`."""
    command = jnp.asarray(command, jnp.float32)
    shape = command.shape[:-1]
    h = history_length(cfg)
    hist = jnp.broadcast_to(command[..., None, :], (*shape, h, 4))
    walk = jnp.zeros((*shape, 2), jnp.int32)
    if params is not None and cfg.randomization.enabled:
        bound = jnp.stack([params.thrust_walk, params.rate_walk], -1)
        u = uniforms(params.seed, jnp.zeros(shape, jnp.uint32), _START_STREAMS)
        walk = jnp.minimum(jnp.floor(u * (2 * bound + 1)).astype(jnp.int32), 2 * bound) - bound
    return ActuatorState(history=hist, output=command, walk=walk, step=jnp.zeros(shape, jnp.uint32))


_STEP_STREAMS = (0, 1, 2, 3, 4, 5)
"""Noise streams drawn every control step: gains [T, ωx, ωy, ωz], walk steps [T, ω]."""
_START_STREAMS = (6, 7)
"""Noise streams of the walks' starting points."""
_NUM_STREAMS = 8


def uniforms(seed: Array, counter: Array, streams: tuple[int, ...]) -> Array:
    """Uniform numbers (…, len(streams)) in [0, 1) for a drone's seed (…,) at step `counter`."""
    c = jnp.asarray(streams, jnp.uint32)
    x = mix32(counter.astype(jnp.uint32)[..., None] * jnp.uint32(_NUM_STREAMS) + c)
    h = mix32(x ^ seed.astype(jnp.uint32)[..., None])
    return (h >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def delays(walk: Array, params: DroneParams, cfg: SimConfig) -> tuple[Array, Array]:
    """Delays in effect (thrust, rates), sub-steps (…,) int32: centre + walk, inside the window."""
    hi = max_delay_substeps(cfg)
    return (
        jnp.clip(params.thrust_delay + walk[..., 0], 0, hi),
        jnp.clip(params.rate_delay + walk[..., 1], 0, hi),
    )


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
    limit: tuple[Array | float, ...]
    """Largest change per sub-step of each filter output; a static 0.0: none."""


def begin_step(
    state: ActuatorState, command: Array, params: DroneParams, cfg: SimConfig
) -> tuple[ActuatorState, Window]:
    """Push one control command (…, 4) [T, ω] into the window, advance the noise and the delay
    walks; return the new state (output not yet advanced) and this step's window."""
    n = cfg.substeps
    command = jnp.asarray(command, jnp.float32)
    hist = jnp.concatenate([command[..., None, :], state.history[..., :-1, :]], axis=-2)
    gain_t, gain_w, walk = params.thrust_gain, params.rate_gain, state.walk
    if cfg.randomization.enabled:
        u = uniforms(params.seed, state.step, _STEP_STREAMS)
        xi = 2.0 * u - 1.0
        gain_t = gain_t * (1.0 + params.thrust_noise * xi[..., 0])
        gain_w = gain_w * (1.0 + params.rate_noise[..., None] * xi[..., 1:4])
        step = jnp.minimum(jnp.floor(3.0 * u[..., 4:6]).astype(jnp.int32), 2) - 1
        bound = jnp.stack([params.thrust_walk, params.rate_walk], -1)
        walk = jnp.clip(walk + step, -bound, bound)
    new = state.replace(history=hist, walk=walk, step=state.step + jnp.uint32(1))
    gain = (gain_t, *split3(gain_w))
    if not cfg.actuator.enabled:
        now = split4(command)
        zero = tuple(jnp.zeros(command.shape[:-1], jnp.int32) for _ in range(4))
        return new, Window(before=now, after=now, switch=zero, gain=gain, limit=(0.0,) * 4)
    d_t, d_w = delays(walk, params, cfg)
    q_t, r_t = d_t // n, d_t % n
    q_w, r_w = d_w // n, d_w % n
    before_t, after_t = _select(hist[..., :1], q_t + 1), _select(hist[..., :1], q_t)
    before_w, after_w = _select(hist[..., 1:], q_w + 1), _select(hist[..., 1:], q_w)
    return new, Window(
        before=(before_t[..., 0], *split3(before_w)),
        after=(after_t[..., 0], *split3(after_w)),
        switch=(r_t, r_w, r_w, r_w),
        gain=gain,
        limit=episode_limits(params, cfg),
    )


def substep(window: Window, output: Comps, j: Array | int, cfg: SimConfig) -> tuple[Comps, Comps]:
    """Advance the filter through sub-step j; return (new filter output, applied [T, ωx, ωy, ωz])."""
    if not cfg.actuator.enabled:
        return window.after, tuple(c * g for c, g in zip(window.after, window.gain))
    out = tuple(
        o + _slew(alpha * (jnp.where(j >= s, b, a) - o), limit)
        for o, a, b, s, alpha, limit in zip(
            output, window.before, window.after, window.switch, smoothing_alphas(cfg),
            window.limit,
        )
    )  # fmt: skip
    return out, tuple(o * g for o, g in zip(out, window.gain))


def slew_limits(cfg: SimConfig) -> tuple[float, float, float, float]:
    """Largest change per sub-step of each channel's filter output [T, ωx, ωy, ωz]; 0: none.

    The limit acts before the gain, so the applied rate's slope spreads with the gain's
    randomization (bias and per-step noise) as a vehicle's torque authority does with its
    motors and inertia."""
    limits = cfg.actuator.rate_accel_limit
    return (0.0, *(a * cfg.sub_dt for a in limits))  # type: ignore[return-value]


def episode_limits(params: DroneParams, cfg: SimConfig) -> tuple[Array | float, ...]:
    """Each channel's slew limit per sub-step for this episode's drones: the configured one,
    times the episode's factor where the randomization spreads it (static floats otherwise,
    so a model without the spread compiles as before)."""
    base = slew_limits(cfg)
    if not cfg.randomization.spreads_limits:
        return base
    scale = split3(params.rate_accel_scale)
    return (base[0], *(b * f if b > 0.0 else b for b, f in zip(base[1:], scale)))


def _slew(delta: Array, limit: Array | float) -> Array:
    """`delta` clipped to ±`limit` (a static 0 adds nothing to the program)."""
    if isinstance(limit, float) and limit <= 0.0:
        return delta
    return jnp.clip(delta, -limit, limit)


def split3(x: Array) -> Comps:
    """(…, 3) → three (…,) arrays."""
    return x[..., 0], x[..., 1], x[..., 2]


def split4(x: Array) -> Comps:
    """(…, 4) → four (…,) arrays."""
    return x[..., 0], x[..., 1], x[..., 2], x[..., 3]
