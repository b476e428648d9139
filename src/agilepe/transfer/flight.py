"""A match flown in MuJoCo through the deployment runtime, in lockstep on a shared clock.

Per agent one unchanged `agilepe.deploy.runtime.Runtime` (its `tick`: safety checks, the
estimator's velocity from mocap poses, the shared observation builder, the policy backend —
ONNX or a cone-limited script — the command limits and the ENU/FLU → NED/FRD and thrust
mapping), talking to its `PlantVehicle` and reading its `MocapFeed`. The loop advances the
plant in physics steps, samples the mocap, delivers setpoints, and ticks every runtime at the
policy's control period. The flight sequence is the runtime's own, shortened: each vehicle
starts hovering at its start pose, the runtime streams setpoints for 0.1 s, arms, switches to
OFFBOARD, and every runtime hands over to its policy at the same tick.

The match ends as the environment's episode does — the true state leaves the arena, enters an
obstacle or two drones collide, or the episode's steps are flown — or when a runtime's safety
layer takes its policy out (configured with the fence at the arena's walls and no tilt limit,
the environment's own rules; counted as that agent leaving).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.deploy.runtime import FlightConfig, MocapConfig, Runtime
from agilepe.deploy.safety import SafetyConfig
from agilepe.env import PursuitEvasion, arena
from agilepe.transfer.mujoco_plant import MujocoPlant
from agilepe.transfer.params import PlantConfig
from agilepe.transfer.score import Batch, pad
from agilepe.transfer.vehicle import Mocap, PlantVehicle

HANDOVER = 0.2
"""Seconds from the start to the policies' handover (the runtime's preflight, arming and
OFFBOARD take 0.1 s and three ticks)."""
T0 = 100.0
"""Clock reading at the start (any positive time: the runtime treats 0 as "unset")."""


class Clock:
    """A settable clock every runtime, vehicle and mocap feed reads."""

    def __init__(self, t: float = T0):
        self.t = t

    def __call__(self) -> float:
        """The current time (s)."""
        return self.t


@dataclass
class FlightRecord:
    """What a match in MuJoCo flew, per policy step k (0 … steps − 1)."""

    pos: np.ndarray
    """True positions (steps + 1, A, 3) at the start of every step and after the last."""
    quat: np.ndarray
    """True attitudes (steps + 1, A, 4)."""
    vel: np.ndarray
    """True velocities (steps + 1, A, 3)."""
    action: np.ndarray
    """Normalized actions (steps, A, 4) the policies sent."""
    stopped: np.ndarray
    """Agents (A,) whose policy the runtime's safety layer took out at the end."""
    events: list[str] = field(default_factory=list)
    """Safety and vehicle events, timestamped from the handover."""

    @property
    def steps(self) -> int:
        """Policy steps flown."""
        return len(self.action)


def safety_like_env() -> SafetyConfig:
    """The safety layer set to the environment's rules: fence at the walls, no tilt limit.

    The stopping point still leads the position by v·|v| / 200 (the largest braking the
    layer allows): at 3 m/s it trips 4.5 cm before the wall."""
    return SafetyConfig(geofence_margin=0.0, brake_accel=100.0, brake_delay=0.0, tilt_max=180.0)


def fly(
    policies: list,
    start_pos: np.ndarray,
    start_yaw: np.ndarray,
    obstacles: np.ndarray | None = None,
    plant_cfg: PlantConfig | None = None,
    seed: int = 0,
    steps: int | None = None,
    hover_thrust: float | None = None,
) -> FlightRecord:
    """One match in MuJoCo: `policies` (runtime backends, agent order) from start poses (A, 3)
    and headings (A,); `steps` policy steps at most (the episode's by default); `hover_thrust`
    the runtimes' calibrated hover thrust (PX4-normalized; the plant's exact one by default)."""
    if not policies:
        raise ValueError("fly needs one runtime policy per agent, got none")
    env = PursuitEvasion(policies[0].info.env_config)
    a = env.num_agents
    if len(policies) != a:
        raise ValueError(f"{len(policies)} policies for a {a}-agent environment")
    start_pos = np.asarray(start_pos, np.float64).reshape(a, 3)
    start_yaw = np.asarray(start_yaw, np.float64).reshape(a)
    cyl = np.zeros((0, 4)) if obstacles is None else np.asarray(obstacles, np.float64)
    steps = env.cfg.episode_steps if steps is None else steps
    plant_cfg = plant_cfg or PlantConfig()
    sim_cfg = env.cfg.sim
    plant = MujocoPlant(plant_cfg, n=a, gravity=sim_cfg.gravity, seed=seed)
    half = 0.5 * start_yaw
    quat = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], -1)
    plant.reset(start_pos, quat)
    clock = Clock()
    bodies = list(range(1, a + 1))
    mocap = Mocap(plant, plant_cfg.mocap, bodies, clock, seed=seed + 1)
    vehicles = [PlantVehicle(plant, k, clock, sim_cfg) for k in range(a)]
    handover = T0 + HANDOVER
    hover = plant.airframe.hover_thrust(sim_cfg.gravity) if hover_thrust is None else hover_thrust
    runtimes = [
        Runtime(
            policies[k],
            FlightConfig(
                agent=k,
                hover_thrust=hover,
                start=tuple(start_pos[k]),
                start_yaw=float(start_yaw[k]),
                duration=steps * sim_cfg.control_dt + 1.0,
                settle=0.0,
                handover_at=handover,
                preflight_stream=0.1,
                obstacles=tuple(tuple(c) for c in cyl),
                mocap=MocapConfig(bodies=tuple(bodies)),
                safety=safety_like_env(),
            ),
            mocap.feed(),
            vehicles[k],
            clock=clock,
        )
        for k in range(a)
    ]
    period = sim_cfg.control_dt
    per_tick = physics_steps_per_tick(plant_cfg, period)
    rows: dict[str, list] = {"pos": [], "quat": [], "vel": [], "action": []}
    stopped = np.zeros(a, bool)
    tick = 0
    while len(rows["action"]) < steps:
        now = T0 + tick * period
        clock.t = now
        recs = [rt.tick(now) for rt in runtimes]
        flying = [r["sent"] == "rates" for r in recs]
        if any(flying):
            if not all(flying):  # a policy was taken out (or has not started with the rest)
                stopped = ~np.array(flying)
                break
            rows["pos"].append(plant.pos)
            rows["quat"].append(plant.quat)
            rows["vel"].append(plant.vel)
            rows["action"].append(np.stack([r["action"] for r in recs]))
        elif now > handover + 2 * period:
            stopped = np.array([rt.phase != "policy" for rt in runtimes])
            break
        advance(plant, per_tick, clock, mocap, vehicles)
        tick += 1
        if rows["action"] and _terminal(env, plant.pos, cyl):
            break
    rows["pos"].append(plant.pos)
    rows["quat"].append(plant.quat)
    rows["vel"].append(plant.vel)
    if not rows["action"]:
        raise RuntimeError(f"no policy step flown: {_events(runtimes, vehicles, handover)}")
    return FlightRecord(
        pos=np.stack(rows["pos"]),
        quat=np.stack(rows["quat"]),
        vel=np.stack(rows["vel"]),
        action=np.stack(rows["action"]),
        stopped=stopped,
        events=_events(runtimes, vehicles, handover),
    )


def physics_steps_per_tick(plant_cfg: PlantConfig, period: float) -> int:
    """Physics steps per control period (ValueError unless `physics_dt` divides it)."""
    per_tick = round(period / plant_cfg.physics_dt)
    if per_tick < 1 or abs(per_tick * plant_cfg.physics_dt - period) > 1e-9:
        raise ValueError(
            f"physics_dt = {plant_cfg.physics_dt} must divide the control period {period}"
        )
    return per_tick


def advance(
    plant: MujocoPlant, steps: int, clock: Clock, mocap: Mocap, vehicles: list[PlantVehicle]
) -> None:
    """`steps` physics steps, the shared clock, the mocap and every vehicle's PX4 side with them."""
    for _ in range(steps):
        plant.step(1)
        t = clock.t = T0 + plant.time
        mocap.update(t)
        for v in vehicles:
            v.update(t)


def _terminal(env: PursuitEvasion, pos: np.ndarray, cyl: np.ndarray) -> bool:
    """The environment's termination on a true state: out of the arena, in an obstacle, or a
    collision."""
    left = _left(env, jnp.asarray(pos, jnp.float32), jnp.asarray(cyl, jnp.float32))
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    np.fill_diagonal(d, math.inf)
    return bool(np.any(np.asarray(left))) or bool(np.any(d < env.cfg.collision_distance))


@functools.partial(jax.jit, static_argnums=0)
def _left(env: PursuitEvasion, pos: jax.Array, cyl: jax.Array) -> jax.Array:
    """Per agent: out of the arena or inside an obstacle (the environment's own test)."""
    return arena.out_of_bounds(pos, env.cfg) | arena.inside_obstacle(
        pos, cyl.reshape(-1, 4), env.cfg.drone_radius
    )


def _events(runtimes: list[Runtime], vehicles: list[PlantVehicle], handover: float) -> list[str]:
    out = []
    for k, rt in enumerate(runtimes):
        out += [
            f"{e.t - handover:+.3f} s agent {k}: {e.fault} {e.detail}" for e in rt.safety.events
        ]
    for k, v in enumerate(vehicles):
        out += [f"{t - handover:+.3f} s vehicle {k}: {what}" for t, what in v.events]
    return out


def fly_batch(
    policies: list,
    start_pos: np.ndarray,
    start_yaw: np.ndarray,
    obstacles: np.ndarray,
    plant_cfg: PlantConfig | None = None,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    hover_thrust: float | None = None,
) -> tuple[Batch, list[FlightRecord]]:
    """Episodes from starts (E, A, 3), (E, A), (E, K, 4), one `fly` each (seed + e), as a
    padded `Batch` for `transfer.score`; `progress(e)` is called after each; `hover_thrust`
    as in `fly`."""
    env = PursuitEvasion(policies[0].info.env_config)
    horizon = env.cfg.episode_steps
    rows: dict[str, list] = {"pos": [], "quat": [], "action": [], "length": [], "stopped": []}
    records = []
    for e in range(len(start_pos)):
        rec = fly(
            policies, start_pos[e], start_yaw[e], obstacles[e], plant_cfg, seed + e,
            hover_thrust=hover_thrust,
        )  # fmt: skip
        p, q, act = pad(rec.pos, rec.quat, rec.action, horizon)
        for k, v in (("pos", p), ("quat", q), ("action", act), ("length", rec.steps)):
            rows[k].append(v)
        rows["stopped"].append(rec.stopped)
        records.append(rec)
        if progress is not None:
            progress(e)
    batch = Batch(
        pos=np.stack(rows["pos"]),
        quat=np.stack(rows["quat"]),
        action=np.stack(rows["action"]),
        length=np.asarray(rows["length"]),
        obstacles=np.asarray(obstacles),
        stopped=np.stack(rows["stopped"]),
    )
    return batch, records
