"""The safety layer: checks outside the policy, each fault with one defined response.

| fault | when | response |
| --- | --- | --- |
| geofence | predicted stopping point outside the arena shrunk by `geofence_margin` | hold |
| mocap_stale | own pose older than `stale_after`, or none yet while flying | land |
| opponent_stale | an opponent's pose older than `stale_after` (policy input invalid) | hold |
| non_finite_obs / non_finite_cmd | NaN or inf in the observation or the command | hold |
| cmd_limits | command outside the exported limits | hold |
| heartbeat_lost | no vehicle heartbeat for `heartbeat_timeout` | land |
| loop_overrun | `max_overruns` consecutive ticks over `overrun_factor` periods | hold |
| tilt | estimated tilt above `tilt_max` | hold |
| operator_hold / operator_land / operator_kill | key h / l (or first SIGINT) / k (or second SIGINT) | hold / land / disarm |
| arming_refused / offboard_refused | the vehicle refused the command | abort (no flight) |
| internal_error | an exception in the loop | hold |

Responses only escalate (hold < land < disarm) and latch: once the policy is out it stays
out for the flight. A hold lasts `hold_time`, then becomes a land, so every failsafe ends on
the ground. Hold is a position setpoint at the current position clamped into the fence.
Every fault is an `Event` (time, fault, response, detail) that the runtime logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from agilepe.config import Validated, bounded


class Response(IntEnum):
    """What the runtime does instead of the policy, in order of severity."""

    NONE = 0
    HOLD = 1
    LAND = 2
    DISARM = 3


RESPONSES = {
    "geofence": Response.HOLD,
    "mocap_stale": Response.LAND,
    "opponent_stale": Response.HOLD,
    "non_finite_obs": Response.HOLD,
    "non_finite_cmd": Response.HOLD,
    "cmd_limits": Response.HOLD,
    "heartbeat_lost": Response.LAND,
    "loop_overrun": Response.HOLD,
    "tilt": Response.HOLD,
    "operator_hold": Response.HOLD,
    "operator_land": Response.LAND,
    "operator_kill": Response.DISARM,
    "internal_error": Response.HOLD,
    "hold_timeout": Response.LAND,
    "arming_refused": Response.DISARM,
    "offboard_refused": Response.DISARM,
    "overrun": Response.NONE,
    "mocap_rejected": Response.NONE,
}
"""Every fault the layer knows and its response (NONE: logged only)."""


@dataclass(frozen=True)
class SafetyConfig(Validated):
    """Limits of the safety layer."""

    geofence_margin: float = bounded(0.3, 0.0, 2.0)
    """Distance (m) inside the arena's walls, floor and ceiling where the fence lies."""
    stale_after: float = bounded(0.1, 0.005, 5.0)
    """Age (s) after which a mocap pose is stale (12 missed samples at 120 Hz)."""
    heartbeat_timeout: float = bounded(2.0, 0.1, 30.0)
    """Seconds without a vehicle heartbeat before the link counts as lost (PX4 sends 1 Hz, so
    two periods: one late heartbeat is not a lost link). Ours: PX4's offboard-loss failsafe
    watches the setpoint stream (COM_OF_LOSS_T), not heartbeats."""
    overrun_factor: float = bounded(1.5, 1.0, 100.0)
    """A tick that ends later than this many periods after its deadline is an overrun."""
    max_overruns: int = bounded(5, 1, 10_000)
    """Consecutive overruns that take the policy out."""
    tilt_max: float = bounded(60.0, 5.0, 180.0)
    """Largest tilt (degrees) of the body z axis from vertical under the policy."""
    hold_time: float = bounded(3.0, 0.0, 600.0)
    """Seconds a hold lasts before it becomes a land."""
    brake_accel: float = bounded(6.0, 0.5, 100.0)
    """Deceleration (m/s²) the hold can brake with: the fence is tested at the stopping point
    pos + v|v| / (2 a) plus `brake_delay` of flight, so a fast vehicle is caught early."""
    brake_delay: float = bounded(0.1, 0.0, 2.0)
    """Seconds before braking starts (loop, link and actuator delays)."""


@dataclass(frozen=True)
class Event:
    """One fault, when it happened and what was done."""

    t: float
    fault: str
    response: Response
    detail: str


class Safety:
    """Evaluates the checks every tick and holds the latched response."""

    def __init__(self, cfg: SafetyConfig, arena: tuple[float, float, float]):
        self.cfg = cfg
        m = cfg.geofence_margin
        self.fence_lo = np.array([-arena[0] / 2 + m, -arena[1] / 2 + m, m])
        self.fence_hi = np.array([arena[0] / 2 - m, arena[1] / 2 - m, arena[2] - m])
        self.response = Response.NONE
        self.since: float | None = None
        """When the current response began."""
        self.events: list[Event] = []
        self._overruns = 0
        self._pending: list[tuple[str, str]] = []
        self._active: set[str] = set()
        self._was_active: set[str] = set()

    def begin_tick(self) -> None:
        """Start a tick: a fault that persists from tick to tick is logged once, when it starts."""
        self._was_active, self._active = self._active, set()

    def fault(self, now: float, fault: str, detail: str = "") -> Response:
        """Record a fault, escalate the response if it is more severe; returns the response."""
        resp = RESPONSES[fault]
        if fault not in self._was_active and fault not in self._active:
            self.events.append(Event(now, fault, resp, detail))
        self._active.add(fault)
        if resp > self.response:
            self.response, self.since = resp, now
        return self.response

    def operator(self, fault: str) -> None:
        """Queue an operator command (safe to call from a signal handler or another thread)."""
        self._pending.append((fault, "operator"))

    def hold_point(self, pos: np.ndarray) -> np.ndarray:
        """Where to hold: the position clamped into the fence."""
        return np.clip(pos, self.fence_lo, self.fence_hi)

    def stopping_point(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Where the vehicle would come to rest if it started braking now (per axis)."""
        c = self.cfg
        return pos + vel * c.brake_delay + vel * np.abs(vel) / (2.0 * c.brake_accel)

    def outside(self, pos: np.ndarray, floor: bool = True) -> bool:
        """Whether `pos` is outside the fence (the floor counts only when `floor`)."""
        lo = self.fence_lo if floor else np.array([*self.fence_lo[:2], -np.inf])
        return bool(np.any(pos < lo) or np.any(pos > self.fence_hi))

    def check_inputs(
        self, now: float, own, opponents: list, heartbeat_age: float, under_policy: bool
    ) -> None:
        """Checks before the policy runs: operator, mocap, fence, tilt, heartbeat, hold time."""
        while self._pending:
            fault, detail = self._pending.pop(0)
            self.fault(now, fault, detail)
        c = self.cfg
        landing = self.response >= Response.LAND  # nothing below can change what is done
        if own is None:
            self.fault(now, "mocap_stale", "no pose of this vehicle yet")
        elif own.age > c.stale_after:
            self.fault(now, "mocap_stale", f"own pose {own.age * 1e3:.0f} ms old")
        elif not landing:
            stop = self.stopping_point(own.pos, own.vel)
            if self.outside(stop, floor=under_policy):
                where = f"at {np.round(own.pos, 2).tolist()}, stops at {np.round(stop, 2).tolist()}"
                self.fault(now, "geofence", where)
            if under_policy and tilt_deg(own.quat) > c.tilt_max:
                self.fault(now, "tilt", f"tilt {tilt_deg(own.quat):.0f} deg")
        if under_policy and not landing:
            for k, opp in enumerate(opponents):
                if opp is None or opp.age > c.stale_after:
                    age = "none" if opp is None else f"{opp.age * 1e3:.0f} ms old"
                    self.fault(now, "opponent_stale", f"opponent {k}: {age}")
        if heartbeat_age > c.heartbeat_timeout:
            self.fault(now, "heartbeat_lost", f"last heartbeat {heartbeat_age:.1f} s ago")
        if (
            self.response == Response.HOLD
            and self.since is not None
            and now - self.since > c.hold_time
        ):
            self.fault(now, "hold_timeout", f"held {c.hold_time:g} s")

    def check_obs(self, now: float, obs: np.ndarray) -> bool:
        """Whether the observation is finite (a fault if not)."""
        if np.all(np.isfinite(obs)):
            return True
        self.fault(now, "non_finite_obs", f"{int(np.sum(~np.isfinite(obs)))} entries")
        return False

    def check_cmd(self, now: float, ctbr: np.ndarray, thrust_limits, rate_max) -> bool:
        """Whether the command is finite and within the limits (a fault if not)."""
        if not np.all(np.isfinite(ctbr)):
            self.fault(now, "non_finite_cmd", str(ctbr.tolist()))
            return False
        lo, hi = thrust_limits
        eps = 1e-4
        if not (lo - eps <= ctbr[0] <= hi + eps) or np.any(
            np.abs(ctbr[1:]) > np.add(rate_max, eps)
        ):
            self.fault(now, "cmd_limits", str(np.round(ctbr, 3).tolist()))
            return False
        return True

    def check_timing(self, now: float, lateness: float, period: float) -> None:
        """Count a tick that ended `lateness` s after its deadline; persistent overruns hold."""
        if lateness > (self.cfg.overrun_factor - 1.0) * period:
            self._overruns += 1
            self.fault(now, "overrun", f"{lateness * 1e3:.1f} ms late")
            if self._overruns >= self.cfg.max_overruns:
                self.fault(now, "loop_overrun", f"{self._overruns} consecutive overruns")
        else:
            self._overruns = 0


def tilt_deg(quat: np.ndarray) -> float:
    """Angle (degrees) between the body z axis and world up, for a (w, x, y, z) quaternion."""
    w, x, y, z = np.asarray(quat, np.float64) / np.linalg.norm(quat)
    return math.degrees(math.acos(float(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))))
