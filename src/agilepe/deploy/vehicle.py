"""A simulated PX4 vehicle on MAVLink: the project's simulator in real time behind PX4's contract.

What it enforces, as PX4 does: heartbeats (1 Hz, PX4 custom mode, armed flag), a COMMAND_ACK
for every COMMAND_LONG, arming checks (refused when configured to, or in flight), OFFBOARD only
while setpoints are arriving (one within COM_OF_LOSS_T, as PX4 checks), the offboard-loss failsafe (no
setpoint for `offboard_loss_timeout` → AUTO.LAND, PX4's COM_OF_LOSS_T / COM_OBL_RC_ACT = 4, Land),
landing with auto-disarm on touchdown, a forced disarm that drops the vehicle.

What it flies: `sim.step_ctbr` with the actuator model on (delay, smoothing), in steps of
`step` seconds (8 ms: 5 RK4 sub-steps of 1.6 ms, the training sub-step). An attitude-rate
setpoint is converted back to the simulator's frames (FRD → FLU rates, PX4 thrust → m/s² through
the airframe's true hover thrust); position setpoints and AUTO modes fly the project's geometric
controller. It publishes telemetry (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, EXTENDED_SYS_STATE)
and its pose in the mocap UDP format (`deploy.mocap`) every step.
"""

from __future__ import annotations

import functools
import math
import time
from collections import deque
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from agilepe import sim
from agilepe.config import Validated, bounded, choice
from agilepe.control.geometric import ControllerConfig, track
from agilepe.deploy import frames as F
from agilepe.deploy.mavlink import PX4_MAIN_MODE, custom_mode, mavlink, mavutil
from agilepe.deploy.mocap import UdpMocapSender
from agilepe.sim import quaternion as Q
from agilepe.sim.commands import action_to_ctbr
from agilepe.sim.config import RandomizationConfig, SimConfig

ON_GROUND, IN_AIR, LANDING = (
    mavlink.MAV_LANDED_STATE_ON_GROUND,
    mavlink.MAV_LANDED_STATE_IN_AIR,
    mavlink.MAV_LANDED_STATE_LANDING,
)


@dataclass(frozen=True)
class VehicleConfig(Validated):
    """The simulated airframe and its PX4 parameters."""

    system_id: int = bounded(1, 1, 250)
    """MAVLink system id (also the mocap body id it publishes)."""
    start: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), -100.0, 100.0)
    """Where it stands at power-up (m, ENU; z = 0 is the floor)."""
    start_yaw: float = bounded(0.0, -math.pi, math.pi)
    """Heading at power-up (rad, ENU)."""
    hover_thrust: float = bounded(0.45, 0.05, 0.95)
    """The airframe's true normalized hover thrust (what PX4's MPC_THR_HOVER should be)."""
    step: float = bounded(0.008, 0.0016, 0.05)
    """Simulation step (s); a whole number of 1.6 ms RK4 sub-steps."""
    offboard_loss_timeout: float = bounded(1.0, 0.05, 60.0)
    """COM_OF_LOSS_T: seconds without a setpoint before the offboard-loss failsafe."""
    offboard_loss_action: str = choice("land", "land", "hold")
    """COM_OBL_RC_ACT: what the failsafe does (PX4: 4 = Land, 5 = Hold)."""
    land_speed: float = bounded(0.7, 0.1, 3.0)
    """MPC_LAND_SPEED (m/s; PX4's default 0.7, its minimum 0.6)."""
    refuse_arming: bool = False
    """Fail the arming checks (fault injection)."""
    telemetry_rate: float = bounded(30.0, 1.0, 250.0)
    """LOCAL_POSITION_NED and ATTITUDE_QUATERNION per second."""


@functools.partial(jax.jit, static_argnums=(3,))
def _plant(state, thrust, rates, cfg: SimConfig):
    return sim.step_ctbr(state, thrust, rates, cfg)


@functools.partial(jax.jit, static_argnums=(6, 7))
def track_ctbr(pos, vel, quat, pos_ref, vel_ref, yaw, cfg: SimConfig, ctrl: ControllerConfig):
    """The geometric controller's CTBR command toward a position and velocity reference."""
    return action_to_ctbr(track(pos, vel, quat, pos_ref, vel_ref, yaw, cfg, ctrl), cfg)


def heading(q: np.ndarray) -> float:
    """Heading (rad, ENU) of a (w, x, y, z) attitude; NumPy, since eager JAX costs ~1 ms a call."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class SimVehicle:
    """One simulated PX4 vehicle; call `step()` at `cfg.step` intervals (or `run`)."""

    def __init__(
        self,
        cfg: VehicleConfig,
        url: str = "udpout:127.0.0.1:14540",
        mocap_to: list[tuple[str, int]] | None = None,
        clock=None,
        actuator: bool = True,
    ):
        self.cfg = cfg
        self.clock = clock or time.monotonic
        base = SimConfig()
        n = max(1, round(cfg.step / base.sub_dt))
        self.sim_cfg = SimConfig(
            control_dt=n * base.sub_dt,
            substeps=n,
            actuator=base.actuator.__class__(enabled=actuator),
            randomization=RandomizationConfig(enabled=False),
        )
        self.ctrl = ControllerConfig()
        self.conn = mavutil.mavlink_connection(url, source_system=cfg.system_id, source_component=1)
        self.mocap = [UdpMocapSender(a) for a in (mocap_to or [])]
        q0 = Q.from_euler(jnp.float32(0), jnp.float32(0), jnp.float32(cfg.start_yaw))
        self.state = sim.reset(jax.random.PRNGKey(0), self.sim_cfg, jnp.asarray(cfg.start), q0)
        self.armed = False
        self.mode = "posctl"
        self.landed = ON_GROUND
        self.setpoint: tuple[str, object] | None = None
        self.setpoint_times: deque[float] = deque(maxlen=64)
        self.hold_target: np.ndarray | None = None
        self.touchdown: float | None = None
        self.events: list[tuple[float, str]] = []
        self.t0 = self.clock()
        self.sim_time: float | None = None
        """Simulated time (s, on the clock's scale) of the state: it advances one step per
        step, so a pose's timestamp always matches its physics, even when the process falls
        behind the wall clock (then the poses are old, and the runtime sees it)."""
        self._next = {"hb": 0.0, "tel": 0.0, "ext": 0.0}
        self.gcs_heartbeat: float | None = None
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the plant and the controller now: a first step that compiles takes seconds,
        and the vehicle would stop publishing its pose meanwhile."""
        z3 = jnp.zeros(3, jnp.float32)
        _plant(self.state, jnp.float32(0.0), z3, self.sim_cfg)
        track_ctbr(
            self.state.pos, z3, self.state.quat, z3, z3, jnp.float32(0), self.sim_cfg, self.ctrl
        )

    # ----- state -------------------------------------------------------------------------

    @property
    def pos(self) -> np.ndarray:
        """Position (m, ENU)."""
        return np.asarray(self.state.pos, np.float64)

    @property
    def vel(self) -> np.ndarray:
        """Velocity (m/s, ENU)."""
        return np.asarray(self.state.vel, np.float64)

    @property
    def quat(self) -> np.ndarray:
        """Attitude (w, x, y, z), FLU → ENU."""
        return np.asarray(self.state.quat, np.float64)

    def log(self, what: str) -> None:
        """Note an event (tests and the demo read them)."""
        self.events.append((self.clock() - self.t0, what))

    # ----- MAVLink in ----------------------------------------------------------------------

    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.gcs_heartbeat = now
        elif kind == "SET_ATTITUDE_TARGET":
            if msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
                rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
                self.setpoint = ("rates", (float(msg.thrust), rates))
                self.setpoint_times.append(now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            pos = F.ned_to_enu(np.array([msg.x, msg.y, msg.z]))
            self.setpoint = ("position", (pos, float(F.yaw_ned_to_enu(msg.yaw))))
            self.setpoint_times.append(now)
        elif kind == "COMMAND_LONG":
            self._command(msg, now)

    def _command(self, msg, now: float) -> None:
        c = msg.command
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1:
                if self.cfg.refuse_arming or self.landed != ON_GROUND:
                    self.log("arming refused")
                    return self._ack(c, mavlink.MAV_RESULT_DENIED)
                self.armed, self.touchdown = True, None
                self.log("armed")
            elif int(msg.param2) == 21196:
                self.armed = False
                self.log("force disarm")
            else:
                if self.landed != ON_GROUND:
                    self.log("disarm refused in flight")
                    return self._ack(c, mavlink.MAV_RESULT_DENIED)
                self.armed = False
                self.log("disarmed")
            return self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            main = int(msg.param2)
            if main == PX4_MAIN_MODE["offboard"]:
                # PX4 engages OFFBOARD while its offboard signal is present: a setpoint within
                # COM_OF_LOSS_T (the >2 Hz stream keeps it present afterwards).
                last = self.setpoint_times[-1] if self.setpoint_times else -math.inf
                if now - last >= self.cfg.offboard_loss_timeout:
                    self.log("offboard refused: no setpoint stream")
                    return self._ack(c, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                self._set_mode("offboard")
                return self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            if main == PX4_MAIN_MODE["posctl"]:
                self._set_mode("posctl")
                return self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            sub = int(msg.param3)
            if main == PX4_MAIN_MODE["auto"] and sub in (3, 6):  # AUTO.LOITER (hold), AUTO.LAND
                self._set_mode("auto.loiter" if sub == 3 else "auto.land")
                return self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            return self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
        if c == mavlink.MAV_CMD_NAV_LAND:
            if not self.armed:
                return self._ack(c, mavlink.MAV_RESULT_DENIED)
            self._set_mode("auto.land")
            return self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self.log(f"mode {mode}")
        self.mode = mode
        if mode in ("auto.loiter", "posctl", "auto.land"):
            self.hold_target = self.pos.copy()

    # ----- control ----------------------------------------------------------------------

    def _command_ctbr(self, now: float) -> tuple[float, np.ndarray]:
        """(thrust m/s², rates FLU) the vehicle applies this step."""
        g = self.sim_cfg.gravity
        if self.mode == "offboard":
            age = now - self.setpoint_times[-1] if self.setpoint_times else math.inf
            if age > self.cfg.offboard_loss_timeout:
                self.log("offboard lost: failsafe " + self.cfg.offboard_loss_action)
                self._set_mode(
                    "auto.land" if self.cfg.offboard_loss_action == "land" else "auto.loiter"
                )
            elif self.setpoint[0] == "rates":
                thrust_norm, rates_frd = self.setpoint[1]
                t = F.thrust_from_px4(thrust_norm, self.cfg.hover_thrust, g)
                return float(t), F.frd_to_flu(rates_frd)
            else:
                pos_ref, yaw = self.setpoint[1]
                return self._fly_to(pos_ref, np.zeros(3), yaw)
        yaw = heading(self.quat)
        if self.mode == "auto.land":
            ref = self.hold_target if self.hold_target is not None else self.pos
            target = np.array([ref[0], ref[1], self.pos[2]])
            return self._fly_to(target, np.array([0.0, 0.0, -self.cfg.land_speed]), yaw)
        ref = self.hold_target if self.hold_target is not None else self.pos
        return self._fly_to(ref, np.zeros(3), yaw)

    def _fly_to(self, pos_ref, vel_ref, yaw) -> tuple[float, np.ndarray]:
        thrust, rates = track_ctbr(
            self.state.pos, self.state.vel, self.state.quat,
            jnp.asarray(pos_ref, jnp.float32), jnp.asarray(vel_ref, jnp.float32),
            jnp.float32(yaw), self.sim_cfg, self.ctrl,
        )  # fmt: skip
        return float(thrust), np.asarray(rates, np.float64)

    def _ground(self, now: float) -> None:
        """Floor contact: the vehicle rests on z = 0; a landing ends in an auto-disarm."""
        pos, vel = self.pos, self.vel
        if pos[2] > 0.0 or (vel[2] > 0.0 and self.armed):
            if self.landed == ON_GROUND and pos[2] > 0.05:
                self.landed = IN_AIR
            return
        yaw = heading(self.quat)
        level = jnp.asarray([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], jnp.float32)
        self.state = self.state.replace(
            pos=jnp.asarray([pos[0], pos[1], 0.0], jnp.float32),
            vel=jnp.zeros(3, jnp.float32),
            quat=level,
        )
        if self.landed != ON_GROUND:
            self.landed = ON_GROUND
            self.touchdown = now
            self.log(
                f"touchdown at {np.round(pos[:2], 2).tolist()} speed {np.linalg.norm(vel):.2f}"
            )
        if self.armed and self.mode == "auto.land" and now - (self.touchdown or now) > 0.5:
            self.armed = False
            self.log("auto-disarm after landing")
            self._set_mode("posctl")

    # ----- one step ------------------------------------------------------------------------

    def step(self) -> None:
        """Read MAVLink, fly one simulation step, publish telemetry and the mocap pose."""
        now = self.clock()
        if self.sim_time is None or now - self.sim_time > 0.1:
            self.sim_time = now  # start, or frozen for a while: resume from the wall clock
        else:
            self.sim_time += self.sim_cfg.control_dt
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                self._handle(msg, now)
        if self.armed:
            thrust, rates = self._command_ctbr(now)
        else:
            thrust, rates = 0.0, np.zeros(3)
        self.state = _plant(
            self.state, jnp.float32(thrust), jnp.asarray(rates, jnp.float32), self.sim_cfg
        )
        self._ground(now)
        if self.landed == IN_AIR and self.mode == "auto.land":
            self.landed = LANDING
        self._publish(now)

    def _publish(self, now: float) -> None:
        pos, quat = self.pos, self.quat
        for m in self.mocap:
            m.send(self.cfg.system_id, self.sim_time, pos, quat)
        ms = int((now - self.t0) * 1e3) & 0xFFFFFFFF
        if now >= self._next["hb"]:
            self._next["hb"] = now + 1.0
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            main, _, sub = self.mode.partition(".")
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base,
                custom_mode(main, sub or None),
                status,
            )
        if now >= self._next["tel"]:
            self._next["tel"] = now + 1.0 / self.cfg.telemetry_rate
            p, v = F.enu_to_ned(pos), F.enu_to_ned(self.vel)
            self.conn.mav.local_position_ned_send(ms, *p, *v)
            q = F.quat_enu_flu_to_ned_frd(quat)
            self.conn.mav.attitude_quaternion_send(ms, *q, 0.0, 0.0, 0.0)
        if now >= self._next["ext"]:
            self._next["ext"] = now + 0.2
            self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_MC, self.landed)

    def run(self, duration: float, stop=None) -> None:
        """Step in real time for `duration` seconds (or until `stop()` is true)."""
        period = self.sim_cfg.control_dt
        end = self.clock() + duration
        deadline = self.clock()
        while self.clock() < end and not (stop and stop()):
            self.step()
            deadline += period
            delay = deadline - self.clock()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                deadline = self.clock()  # far behind: do not try to catch up in a burst

    def close(self) -> None:
        """Close the sockets."""
        self.conn.close()
        for m in self.mocap:
            m.close()
