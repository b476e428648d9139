"""The MuJoCo plant behind the deployment runtime's interfaces, in one process.

Two stand-ins, so that `agilepe.deploy.runtime.Runtime` flies the plant unchanged:

- `PlantVehicle`: one drone of the plant behind the `Px4Link` surface the runtime talks to
  (poll, arm, set_offboard, land, disarm, send_rates, send_position; armed, mode, acks,
  last_heartbeat). Its PX4 side accepts CTBR setpoints after `command_latency`, takes the
  normalized thrust as PX4 does (collective of all rotors at full thrust; the runtime maps T
  through its calibrated hover thrust) and FRD rates, and flies position setpoints and the
  hold / land modes with the project's geometric controller feeding the same rate loop
  (standing in for PX4's position and attitude controllers). It starts armed, hovering at its
  start pose in position hold: an episode begins in the air, as a training episode does.
- `Mocap` / `MocapFeed`: the plant's poses as a motion-capture system delivers them, sampled
  at 120 Hz with white position and attitude noise, `latency` late; every runtime reads its own
  feed of the same samples, in the `deploy.mocap.Sample` format.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from agilepe.control.geometric import ControllerConfig
from agilepe.deploy import frames as F
from agilepe.deploy.mavlink import mavlink
from agilepe.deploy.mocap import Sample
from agilepe.deploy.vehicle import heading, track_ctbr
from agilepe.sim.config import SimConfig
from agilepe.transfer.mujoco_plant import MujocoPlant
from agilepe.transfer.params import MocapConfig

_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
_LAND = mavlink.MAV_CMD_NAV_LAND
POSITION_PERIOD = 0.008
"""Seconds between updates of the position controller (PX4's runs at 50–100 Hz and more)."""


class PlantVehicle:
    """Drone `index` of a plant as a PX4 vehicle: the `Px4Link` surface and PX4's side of it."""

    def __init__(
        self,
        plant: MujocoPlant,
        index: int,
        clock: Callable[[], float],
        sim_cfg: SimConfig | None = None,
        offboard_loss_timeout: float = 1.0,
        land_speed: float = 0.7,
    ):
        self.plant, self.index, self.clock = plant, index, clock
        self.sim_cfg = sim_cfg or SimConfig()
        self.ctrl = ControllerConfig()
        self.latency = plant.cfg.command_latency
        self.offboard_loss_timeout, self.land_speed = offboard_loss_timeout, land_speed
        # The runtime's view (Px4Link's attributes).
        self.last_heartbeat: float | None = None
        self.armed = True
        self.mode = "posctl"
        self.acks: dict[int, int] = {}
        # PX4's side.
        self._inbox: deque[tuple[float, str, object]] = deque()
        self.setpoint: tuple[str, object] | None = None
        self.setpoint_time = -math.inf
        self.hold = plant.pos[index].copy()
        self.hold_yaw = heading(plant.quat[index])
        self._next_position = -math.inf
        self.events: list[tuple[float, str]] = []
        track_ctbr(*(jnp.zeros(3),) * 2, jnp.array([1.0, 0, 0, 0]), *(jnp.zeros(3),) * 2,
               jnp.float32(0), self.sim_cfg, self.ctrl)  # fmt: skip  # compile before flying

    # ----- the runtime's side (Px4Link) ---------------------------------------------------

    def poll(self) -> None:
        """PX4's heartbeat is always fresh in process."""
        self.last_heartbeat = self.clock()

    def heartbeat_age(self) -> float:
        """Seconds since the last heartbeat (inf before the first poll)."""
        return math.inf if self.last_heartbeat is None else self.clock() - self.last_heartbeat

    def arm(self) -> None:
        """Arm (already armed, hovering: accepted)."""
        self.acks[_ARM] = _ACCEPTED

    def disarm(self, force: bool = False) -> None:
        """Disarm: the motors stop (in flight only when forced, as PX4)."""
        if force:
            self.armed = False
            self.plant.disarm(self.index)
            self._log("force disarm")
        self.acks[_ARM] = _ACCEPTED if force else mavlink.MAV_RESULT_DENIED

    def set_offboard(self) -> None:
        """OFFBOARD, granted while setpoints are arriving (PX4's offboard signal)."""
        self._receive(self.clock())
        if self.clock() - self.setpoint_time < self.offboard_loss_timeout:
            self._set_mode("offboard")
            self.acks[_SET_MODE] = _ACCEPTED
        else:
            self.acks[_SET_MODE] = _REJECTED

    def land(self) -> None:
        """AUTO.LAND where it is."""
        self._set_mode("auto.land")
        self.acks[_LAND] = _ACCEPTED

    def send_rates(self, thrust_norm: float, rates_frd) -> None:
        """A CTBR setpoint: PX4-normalized thrust, FRD body rates (rad/s)."""
        rates = F.frd_to_flu(np.asarray(rates_frd, np.float64))
        self._inbox.append((self.clock() + self.latency, "rates", (float(thrust_norm), rates)))

    def send_position(self, pos_ned, yaw_ned: float) -> None:
        """A position setpoint (m, NED) with a heading (rad, NED)."""
        pos = F.ned_to_enu(np.asarray(pos_ned, np.float64))
        yaw = float(F.yaw_ned_to_enu(yaw_ned))
        self._inbox.append((self.clock() + self.latency, "position", (pos, yaw)))

    # ----- PX4's side ------------------------------------------------------------------------

    def update(self, now: float) -> None:
        """Take the setpoints that have arrived and command the plant (call every physics step)."""
        self._receive(now)
        if not self.armed:
            return
        if self.mode == "offboard" and now - self.setpoint_time > self.offboard_loss_timeout:
            self._log("offboard lost: failsafe land")
            self._set_mode("auto.land")
        if self.mode == "offboard" and self.setpoint is not None and self.setpoint[0] == "rates":
            thrust_norm, rates = self.setpoint[1]
            self.plant.command_px4(self.index, thrust_norm, rates)
            return
        if now < self._next_position:
            return
        self._next_position = now + POSITION_PERIOD
        if self.mode == "offboard" and self.setpoint is not None:
            target, yaw, vel_ref = *self.setpoint[1], np.zeros(3)
        elif self.mode == "auto.land":
            target = np.array([*self.hold[:2], self.plant.pos[self.index, 2]])
            yaw, vel_ref = self.hold_yaw, np.array([0.0, 0.0, -self.land_speed])
        else:
            target, yaw, vel_ref = self.hold, self.hold_yaw, np.zeros(3)
        self._fly_to(target, vel_ref, yaw)

    def _receive(self, now: float) -> None:
        while self._inbox and self._inbox[0][0] <= now:
            t, kind, payload = self._inbox.popleft()
            self.setpoint, self.setpoint_time = (kind, payload), t

    def _fly_to(self, target: np.ndarray, vel_ref: np.ndarray, yaw: float) -> None:
        p = self.plant
        k = self.index
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        thrust, rates = track_ctbr(
            f32(p.pos[k]), f32(p.vel[k]), f32(p.quat[k]), f32(target), f32(vel_ref),
            jnp.float32(yaw), self.sim_cfg, self.ctrl,
        )  # fmt: skip
        p.command(k, float(thrust), np.asarray(rates, np.float64))

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self._log(f"mode {mode}")
            if mode in ("auto.land", "auto.loiter", "posctl"):
                self.hold = self.plant.pos[self.index].copy()
                self.hold_yaw = heading(self.plant.quat[self.index])
        self.mode = mode

    def _log(self, what: str) -> None:
        self.events.append((self.clock(), what))


class MocapFeed:
    """One runtime's copy of the mocap stream (`poll` like `deploy.mocap.UdpMocap`)."""

    def __init__(self, clock: Callable[[], float]):
        self.clock = clock
        self._queue: deque[Sample] = deque()

    def push(self, sample: Sample) -> None:
        """A sample on its way (it arrives at `sample.received`)."""
        self._queue.append(sample)

    def poll(self) -> list[Sample]:
        """Every sample that has arrived by now, in order."""
        now, out = self.clock(), []
        while self._queue and self._queue[0].received <= now:
            out.append(self._queue.popleft())
        return out


class Mocap:
    """Motion capture of a plant's drones: noisy poses at `cfg.rate`, `cfg.latency` late."""

    def __init__(
        self,
        plant: MujocoPlant,
        cfg: MocapConfig,
        bodies: list[int],
        clock: Callable[[], float],
        seed: int = 0,
    ):
        if len(bodies) != plant.n:
            raise ValueError(f"{len(bodies)} mocap bodies for {plant.n} drones")
        self.plant, self.cfg, self.bodies, self.clock = plant, cfg, list(bodies), clock
        self.rng = np.random.default_rng(seed)
        self.feeds: list[MocapFeed] = []
        self.next_sample = clock()
        self.seq = 0

    def feed(self) -> MocapFeed:
        """A new reader of the stream."""
        f = MocapFeed(self.clock)
        self.feeds.append(f)
        return f

    def update(self, now: float) -> None:
        """Capture the poses when a sample is due (call every physics step)."""
        if now < self.next_sample:
            return
        self.next_sample += 1.0 / self.cfg.rate
        if self.next_sample <= now:  # far behind (a long step): resume the grid from now
            self.next_sample = now + 1.0 / self.cfg.rate
        self.seq += 1
        c, n = self.cfg, self.plant.n
        pos = self.plant.pos + c.position_noise * self.rng.standard_normal((n, 3))
        quat = _perturb(self.plant.quat, c.attitude_noise * self.rng.standard_normal((n, 3)))
        arrive = now + c.latency
        for k, body in enumerate(self.bodies):
            s = Sample(body, self.seq, now, pos[k], quat[k], True, arrive)
            for f in self.feeds:
                f.push(s)


def _perturb(quat: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """q ⊗ exp(angle / 2): attitudes (N, 4) rotated by small body-frame rotation vectors (N, 3)."""
    theta = np.linalg.norm(angle, axis=-1, keepdims=True)
    half = 0.5 * theta
    axis = np.where(theta > 1e-12, angle / np.maximum(theta, 1e-12), 0.0)
    dq = np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)
    return F.quat_multiply(quat, dq)
