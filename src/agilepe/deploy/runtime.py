"""The onboard runtime: a fixed-rate loop from mocap poses to PX4 CTBR setpoints.

One tick (every control period of the exported policy, 16 ms):

    MAVLink in (heartbeat, acks) · mocap in → estimates → safety checks
    → observation (deploy.observe: the environment's own code) → ONNX policy → safety checks
    → frames (FLU → FRD, ENU → NED, T → PX4 thrust) → SET_ATTITUDE_TARGET → flight log

around a flight sequence: preflight (stream position setpoints on the ground) → arm → OFFBOARD
→ take-off to the start pose and hold it → the policy for `duration` seconds → land. Any
fault takes the policy out (deploy.safety): hold, land or disarm. Nothing in a tick may raise:
an exception is a fault (internal_error) and the loop goes on with the failsafe.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from agilepe.config import ConfigError, Validated, bounded, choice, nested
from agilepe.deploy import frames as F
from agilepe.deploy.estimate import Estimator
from agilepe.deploy.mavlink import mavlink
from agilepe.deploy.observe import ObservationBuilder
from agilepe.deploy.safety import Response, Safety, SafetyConfig

PHASES = ("preflight", "arming", "offboard", "takeoff", "policy", "landing", "done")


@dataclass(frozen=True)
class MocapConfig(Validated):
    """Where poses come from and which body is which agent."""

    source: str = choice("udp", "udp", "motioncapture")
    """`udp`: the AgilePE pose stream (deploy.mocap); `motioncapture`: Vicon, OptiTrack, …"""
    host: str = "127.0.0.1"
    """UDP: local address to receive on. motioncapture: the mocap server's host name."""
    port: int = bounded(5005, 0, 65535)
    """UDP port to receive on (0: any free port)."""
    system: str = "vicon"
    """motioncapture system type (vicon, optitrack, qualisys, vrpn, …)."""
    bodies: tuple[int, ...] = (1, 2)
    """Mocap body id of every agent, in agent order (pursuers first, then evaders)."""
    names: tuple[str, ...] = ()
    """motioncapture: rigid-body name of every agent, in agent order."""
    window: int = bounded(5, 2, 100)
    """Poses the velocity estimate is fitted to."""


@dataclass(frozen=True)
class FlightConfig(Validated):
    """One flight of the runtime (`agilepe deploy --config flight.yaml`)."""

    mavlink: str = "udpin:127.0.0.1:14540"
    """pymavlink connection to PX4 (udpin:HOST:PORT listens: PX4 SITL sends to 14540; or a serial
    port)."""
    target_system: int = bounded(1, 1, 255)
    """PX4's MAVLink system id."""
    agent: int = bounded(-1, -1, 15)
    """This vehicle's agent index; -1: the first agent of the policy's role."""
    hover_thrust: float = bounded(0.5, 0.05, 0.95)
    """Normalized thrust that hovers this vehicle, measured (`hover_thrust_estimate.hover_thrust`
    in the ULog); PX4's own MPC_THR_HOVER accepts only 0.1–0.8."""
    start: tuple[float, float, float] = bounded((0.0, -1.5, 1.5), -100.0, 100.0)
    """Start pose (m, ENU): take off to it and hold it before the policy takes over."""
    start_yaw: float = bounded(math.pi / 2, -math.pi, math.pi)
    """Heading at the start pose (rad, ENU; π/2 faces +y)."""
    duration: float = bounded(20.0, 0.1, 3600.0)
    """Seconds the policy flies (the training episode is 20 s)."""
    takeoff_speed: float = bounded(0.6, 0.05, 3.0)
    """Speed (m/s) of the take-off setpoint ramp."""
    settle: float = bounded(1.0, 0.0, 30.0)
    """Seconds within `settle_radius` of the start pose before the handover."""
    settle_radius: float = bounded(0.15, 0.01, 2.0)
    """Distance (m) to the start pose that counts as there."""
    handover_at: float = bounded(0.0, 0.0, 1e12)
    """Local monotonic time (s) before which the policy does not take over (0: at once). On one
    machine every runtime shares the clock, so several vehicles can start a match together."""
    takeoff_timeout: float = bounded(30.0, 1.0, 600.0)
    """Seconds from arming to the handover before the flight is given up (land)."""
    preflight_stream: float = bounded(1.0, 0.1, 30.0)
    """Seconds of setpoints streamed before arming and the OFFBOARD switch."""
    command_timeout: float = bounded(3.0, 0.1, 60.0)
    """Seconds to wait for a COMMAND_ACK."""
    mocap_timeout: float = bounded(10.0, 0.1, 600.0)
    """Seconds to wait in preflight for the vehicle's heartbeat and every body's pose."""
    obstacles: tuple[tuple[float, float, float, float], ...] = ()
    """Cylinders [x, y, radius, height] (m) in the arena, as the policy should see them."""
    log: str = ""
    """MCAP flight log path ('' for none)."""
    realtime_priority: int = bounded(0, 0, 99)
    """SCHED_FIFO priority of the loop (0: the normal scheduler). On a loaded 2-core machine it
    took the loop jitter p99 from ~5 ms to 0.03 ms; it needs root or CAP_SYS_NICE."""
    mocap: MocapConfig = nested(MocapConfig)
    """Pose source."""
    safety: SafetyConfig = nested(SafetyConfig)
    """Safety limits."""


class Runtime:
    """The runtime of one vehicle: `tick(now)` at the control period, or `run()`."""

    def __init__(self, policy, cfg: FlightConfig, mocap, link, log=None, clock=None):
        """`policy`: an OnnxPolicy or a ScriptedRuntimePolicy (anything with `info` and a call
        obs → (action, ctbr)); one with `solo = True` (the calibration manoeuvre) flies alone,
        on the first body of `mocap.bodies`, which stands for every agent."""
        info = policy.info
        env_cfg = info.env_config
        solo = getattr(policy, "solo", False)  # one vehicle: every agent is its own pose
        if len(cfg.mocap.bodies) != env_cfg.num_agents and not solo:
            raise ConfigError(
                f"mocap.bodies = {cfg.mocap.bodies!r} must name {env_cfg.num_agents} bodies "
                "(one per agent, pursuers first)"
            )
        self.policy, self.cfg, self.mocap, self.link, self.log = policy, cfg, mocap, link, log
        self.clock = clock or time.monotonic
        self.agent = info.agent_index if cfg.agent < 0 else cfg.agent
        if not 0 <= self.agent < env_cfg.num_agents:
            raise ConfigError(
                f"agent = {cfg.agent} is not an agent of a {env_cfg.num_agents}-agent env"
            )
        self.period = info.control_dt
        self.gravity = info.gravity
        self.bodies = list(cfg.mocap.bodies)
        if solo:
            if not self.bodies:
                raise ConfigError("mocap.bodies is empty: name the vehicle's mocap body")
            self.bodies = [self.bodies[0]] * env_cfg.num_agents
        self.estimator = Estimator(self.bodies, cfg.mocap.window)
        self.builder = ObservationBuilder(env_cfg, np.asarray(cfg.obstacles).reshape(-1, 4))
        self.safety = Safety(cfg.safety, env_cfg.arena)
        self.phase = "preflight"
        self.phase_since = self.clock()
        self.flight_start: float | None = None
        self.hold_point: np.ndarray | None = None
        self.takeoff_from: np.ndarray | None = None
        self.settled_since: float | None = None
        self.stream_since: float | None = None
        self._last_land_request = -math.inf
        self._kill_sent: float | None = None
        self._events_logged = 0
        self.ticks = 0
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the observation builder and run the policy once, before the first tick:
        a compile at the handover would overrun the loop by seconds."""
        a = self.builder.env.num_agents
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (a, 1))
        obs = self.builder.observe(np.zeros((a, 3)), quat, np.zeros((a, 3)))
        self.policy(obs[self.agent])
        self.builder.reset()

    # ----- helpers -----------------------------------------------------------------------

    def _enter(self, phase: str, now: float) -> None:
        self.phase, self.phase_since = phase, now

    def _estimates(self, now: float):
        est = [self.estimator.estimate(b, now) for b in self.bodies]
        own = est[self.agent]
        others = [e for i, e in enumerate(est) if i != self.agent]
        return est, own, others

    def _send_position(self, pos_enu: np.ndarray, yaw_enu: float) -> None:
        self.link.send_position(F.enu_to_ned(pos_enu), float(F.yaw_enu_to_ned(yaw_enu)))

    # ----- one tick -----------------------------------------------------------------------

    def tick(self, now: float | None = None) -> dict:
        """One control period; never raises (an error is an internal_error fault)."""
        now = self.clock() if now is None else now
        rec = {"t": now, "phase": self.phase, "sent": "none"}
        self.safety.begin_tick()
        try:
            self._tick(now, rec)
        except Exception as e:  # the runtime must not crash with a vehicle in the air
            self.safety.fault(now, "internal_error", f"{type(e).__name__}: {e}")
            try:
                self._failsafe(now, rec, None)
            except Exception as e2:
                rec["failsafe_error"] = f"{type(e2).__name__}: {e2}"
        rec["response"] = self.safety.response.name
        new = self.safety.events[self._events_logged :]
        self._events_logged = len(self.safety.events)
        rec["events"] = [f"{e.fault}: {e.detail}" for e in new]
        self.ticks += 1
        rec["tick_s"] = self.clock() - now
        if self.log is not None:
            try:
                self.log.write_tick(rec)
            except Exception as e:  # a full disk must not take the vehicle down with it
                rec["log_error"] = f"{type(e).__name__}: {e}"
        return rec

    def _tick(self, now: float, rec: dict) -> None:
        self.link.poll()
        self.estimator.add(self.mocap.poll())
        est, own, others = self._estimates(now)
        if own is not None:
            rec.update(pos=own.pos, quat=own.quat, vel=own.vel, mocap_age=own.age)
            rec["opponents"] = [None if e is None else e.pos for e in others]
        under_policy = self.phase == "policy"
        hb_age = self.link.heartbeat_age() if self.link.last_heartbeat is not None else 0.0
        if self.phase == "preflight":
            if self.link.last_heartbeat is None or any(e is None for e in est):
                if now - self.phase_since > self.cfg.mocap_timeout:
                    missing = "heartbeat" if self.link.last_heartbeat is None else "mocap"
                    fault = "heartbeat_lost" if missing == "heartbeat" else "mocap_stale"
                    self.safety.fault(now, fault, f"no {missing} before the flight")
                    self.safety.fault(now, "arming_refused", f"not armed: no {missing}")
                self._failsafe(now, rec, own)
                return
        if self.phase != "done":
            self.safety.check_inputs(now, own, others if under_policy else [], hb_age, under_policy)
        if self.safety.response != Response.NONE:
            self._failsafe(now, rec, own)
            return
        getattr(self, f"_phase_{self.phase}")(now, rec, est, own)

    # ----- phases -------------------------------------------------------------------------

    def _phase_preflight(self, now, rec, est, own) -> None:
        # PX4 refuses OFFBOARD unless setpoints are already streaming: stream the ground pose.
        self._send_position(own.pos, self.cfg.start_yaw)
        rec["sent"] = "position"
        if self.stream_since is None:
            self.takeoff_from = own.pos.copy()
            self.stream_since = now
        if now - self.stream_since >= self.cfg.preflight_stream:
            self.link.arm()
            self._enter("arming", now)

    def _phase_arming(self, now, rec, est, own) -> None:
        self._send_position(self.takeoff_from, self.cfg.start_yaw)
        rec["sent"] = "position"
        ack = self.link.acks.get(_ARM)
        if ack is None and now - self.phase_since < self.cfg.command_timeout:
            return
        if ack != 0:
            self.safety.fault(now, "arming_refused", f"COMMAND_ACK result {ack}")
            return
        self.link.set_offboard()
        self._enter("offboard", now)

    def _phase_offboard(self, now, rec, est, own) -> None:
        self._send_position(self.takeoff_from, self.cfg.start_yaw)
        rec["sent"] = "position"
        ack = self.link.acks.get(_SET_MODE)
        if ack is None and now - self.phase_since < self.cfg.command_timeout:
            return
        if ack != 0:
            self.safety.fault(now, "offboard_refused", f"COMMAND_ACK result {ack}")
            return
        self.flight_start = now
        self._enter("takeoff", now)

    def _phase_takeoff(self, now, rec, est, own) -> None:
        start = np.asarray(self.cfg.start, np.float64)
        # A setpoint that moves toward the start pose at takeoff_speed (a ramp, not a step).
        d = start - self.takeoff_from
        dist = float(np.linalg.norm(d))
        s = min(1.0, self.cfg.takeoff_speed * (now - self.phase_since) / max(dist, 1e-6))
        self._send_position(self.takeoff_from + s * d, self.cfg.start_yaw)
        rec["sent"] = "position"
        near = np.linalg.norm(own.pos - start) < self.cfg.settle_radius and s >= 1.0
        self.settled_since = (self.settled_since or now) if near else None
        ready = now >= self.cfg.handover_at
        if ready and self.settled_since is not None and now - self.settled_since >= self.cfg.settle:
            self.builder.reset()  # the policy starts as an episode starts
            if hasattr(self.policy, "reset"):
                self.policy.reset()  # a script's memory too
            self._enter("policy", now)
            self._phase_policy(now, rec, est, own)
        elif now - self.flight_start > self.cfg.takeoff_timeout and ready:
            self.safety.fault(now, "operator_land", "take-off timed out")
            self._failsafe(now, rec, own)

    def _phase_policy(self, now, rec, est, own) -> None:
        if now - self.phase_since >= self.cfg.duration:
            self._enter("landing", now)
            return self._phase_landing(now, rec, est, own)
        pos = np.stack([e.pos for e in est])
        quat = np.stack([e.quat for e in est])
        vel = np.stack([e.vel for e in est])
        obs = self.builder.observe(pos, quat, vel)[self.agent]
        rec["obs"] = obs
        if not self.safety.check_obs(now, obs):
            return self._failsafe(now, rec, own)
        action, ctbr = self.policy(obs)
        rec.update(action=action, ctbr=ctbr)
        info = self.policy.info
        if not self.safety.check_cmd(now, ctbr, info.thrust_limits, info.rate_max):
            return self._failsafe(now, rec, own)
        self.builder.commanded(action, self.agent)
        thrust = float(F.thrust_to_px4(ctbr[0], self.cfg.hover_thrust, self.gravity))
        rates = F.flu_to_frd(ctbr[1:])
        self.link.send_rates(thrust, rates)
        rec.update(sent="rates", thrust_px4=thrust, rates_frd=rates)
        rec["latency"] = self.clock() - est[self.agent].t

    def _phase_landing(self, now, rec, est, own) -> None:
        self._request_land(now, rec)
        # PX4 disarms itself after touchdown; its heartbeat then shows it.
        if self._disarmed_since(self._last_land_request):
            self._enter("done", now)

    def _phase_done(self, now, rec, est, own) -> None:
        pass

    # ----- failsafes ----------------------------------------------------------------------

    def _request_land(self, now: float, rec: dict) -> None:
        down = self.link.last_heartbeat is not None and not self.link.armed
        if self.link.mode != "auto.land" and not down and now - self._last_land_request > 1.0:
            self.link.land()
            self._last_land_request = now
            rec["sent"] = "land"

    def _disarmed_since(self, t: float) -> bool:
        """Whether a heartbeat that arrived after `t` shows the vehicle disarmed."""
        hb = self.link.last_heartbeat
        return hb is not None and hb > t and not self.link.armed

    def _failsafe(self, now: float, rec: dict, own) -> None:
        r = self.safety.response
        armed_ever = self.phase not in ("preflight", "arming") or self.link.armed
        if not armed_ever and r >= Response.LAND:
            self._enter("done", now)
            return
        if r == Response.HOLD:
            if self.hold_point is None:
                src = own.pos if own is not None else np.asarray(self.cfg.start)
                self.hold_point = self.safety.hold_point(src)
            self._send_position(self.hold_point, self.cfg.start_yaw)
            rec["sent"] = "position"
        elif r == Response.LAND:
            self._request_land(now, rec)
            if self._disarmed_since(self._last_land_request):
                self._enter("done", now)
        elif r == Response.DISARM:
            if self._kill_sent is None:
                self._kill_sent = now
            if self._disarmed_since(self._kill_sent):
                self._enter("done", now)
            elif now - self._kill_sent < 0.05 or self.link.armed:
                self.link.disarm(force=True)  # repeated until a heartbeat shows it disarmed
                rec["sent"] = "disarm"

    # ----- the loop -------------------------------------------------------------------------

    def run(self, max_seconds: float | None = None, operator: bool = True) -> None:
        """Tick at the control period until the flight is done (or `max_seconds`)."""
        if operator:
            self._install_operator()
        if self.cfg.realtime_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.cfg.realtime_priority))
            except (PermissionError, OSError, AttributeError) as e:
                print(f"warning: realtime_priority not applied ({e})", file=sys.stderr)
        start = self.clock()
        deadline = start
        while self.phase != "done":
            if max_seconds is not None and self.clock() - start > max_seconds:
                break
            self.tick()
            deadline += self.period
            end = self.clock()
            self.safety.check_timing(end, end - deadline, self.period)
            _sleep_until(deadline, self.clock)
            if self.clock() - deadline > self.period:
                deadline = self.clock()  # skip missed ticks rather than bursting to catch up

    def _install_operator(self) -> None:
        """SIGINT/SIGTERM: land, a second one disarms; on a terminal, keys h, l, k."""
        if threading.current_thread() is threading.main_thread():
            count = {"n": 0}

            def on_signal(signum, frame):
                count["n"] += 1
                self.safety.operator("operator_land" if count["n"] == 1 else "operator_kill")

            signal.signal(signal.SIGINT, on_signal)
            signal.signal(signal.SIGTERM, on_signal)
        if sys.stdin is not None and sys.stdin.isatty():
            keys = {"h": "operator_hold", "l": "operator_land", "k": "operator_kill"}

            def read_keys():
                for line in sys.stdin:
                    fault = keys.get(line.strip()[:1].lower())
                    if fault:
                        self.safety.operator(fault)

            threading.Thread(target=read_keys, daemon=True).start()


def _sleep_until(deadline: float, clock) -> None:
    """Sleep to `deadline`; the last half millisecond spins (sleep overshoots by ~0.1 ms)."""
    while True:
        left = deadline - clock()
        if left <= 0:
            return
        if left > 6e-4:
            time.sleep(left - 5e-4)


_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
