"""The full per-drone simulation pipeline: command map → actuator → RK4 kinematics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from agilepe.sim import actuator, randomization
from agilepe.sim.actuator import ActuatorState
from agilepe.sim.commands import action_to_ctbr
from agilepe.sim.config import SimConfig
from agilepe.sim.kinematics import join, rk4_substep, split
from agilepe.sim.randomization import DroneParams


@struct.dataclass
class DroneState:
    """One or many simulated drones: kinematics, actuator internals and sampled parameters."""

    pos: Array
    """Position (…, 3), m, world ENU."""
    quat: Array
    """Attitude (…, 4), (w, x, y, z), body → world."""
    vel: Array
    """Velocity (…, 3), m/s, world frame."""
    actuator: ActuatorState
    """Actuator delay window and filter state."""
    params: DroneParams
    """This episode's physical parameters (domain randomization)."""


def reset(
    key: Array,
    cfg: SimConfig,
    pos: Array,
    quat: Array,
    vel: Array | None = None,
    strength: Array | float = 1.0,
    params: DroneParams | None = None,
) -> DroneState:
    """Drones at the given pose, actuator settled on hover, parameters freshly sampled from
    `key` (or the given `params`)."""
    pos = jnp.asarray(pos, jnp.float32)
    shape = pos.shape[:-1]
    if params is None:
        params = randomization.sample(key, cfg, shape, strength)
    # Settled on the thrust that hovers *this* drone (its scale and gain), at zero rates.
    hover_t = cfg.gravity / (params.thrust_scale * params.thrust_gain)
    cmd = jnp.concatenate([hover_t[..., None], jnp.zeros((*shape, 3), jnp.float32)], -1)
    return DroneState(
        pos=pos,
        quat=jnp.asarray(quat, jnp.float32),
        vel=jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32),
        actuator=actuator.init(cmd, cfg, params),
        params=params,
    )


def _advance(state: DroneState, thrust: Array, rates: Array, cfg: SimConfig, record: bool):
    command = jnp.concatenate([thrust[..., None], rates], axis=-1)
    act, window = actuator.begin_step(state.actuator, command, state.params, cfg)
    scale = state.params.thrust_scale
    drag = split(state.params.drag) if cfg.randomization.enabled else None

    # A rolled loop over sub-steps: unrolled, XLA fuses each sub-step's filter chain into every
    # consumer and the work grows quadratically with the number of sub-steps.
    def substep(carry, j):
        p, q, v, out = carry
        out, u = actuator.substep(window, out, j, cfg)
        p, q, v = rk4_substep(p, q, v, u[0] * scale, u[1:], cfg.sub_dt, cfg.gravity, drag)
        return (p, q, v, out), (jnp.stack([u[0] * scale, *u[1:]], -1) if record else None)

    init = (split(state.pos), split(state.quat), split(state.vel), split(state.actuator.output))
    (p, q, v, out), applied = jax.lax.scan(substep, init, jnp.arange(cfg.substeps))
    new = state.replace(
        pos=join(p),
        quat=join(q),
        vel=join(v),
        actuator=act.replace(output=join(out)),
    )
    return new, applied


def step_ctbr(state: DroneState, thrust: Array, rates: Array, cfg: SimConfig) -> DroneState:
    """One control step from a commanded thrust (…,) and body rates (…, 3), physical units."""
    return _advance(state, thrust, rates, cfg, record=False)[0]


def step(state: DroneState, action: Array, cfg: SimConfig) -> DroneState:
    """One control step from a normalized action (…, 4) in [−1, 1] (clipped)."""
    thrust, rates = action_to_ctbr(action, cfg)
    return step_ctbr(state, thrust, rates, cfg)


def applied_response(
    state: DroneState, thrust: Array, rates: Array, cfg: SimConfig
) -> tuple[DroneState, Array]:
    """Like :func:`step_ctbr`, also returning the applied [T·s, ω] per sub-step (n, …, 4)."""
    return _advance(state, thrust, rates, cfg, record=True)
