"""PX4 offboard over MAVLink (pymavlink): the companion computer's side, and PX4's constants.

The contract (PX4 offboard mode, as PX4 documents it and the simulated vehicle enforces it):
both sides send HEARTBEAT at 1 Hz; the companion streams setpoints (> 2 Hz) *before* asking for
OFFBOARD and never stops while in it (PX4 leaves offboard after COM_OF_LOSS_T without one);
arming is MAV_CMD_COMPONENT_ARM_DISARM (param1 1 / 0, param2 21196 forces a disarm in flight);
the mode switch is MAV_CMD_DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and
param2 = PX4 custom main mode 6 (OFFBOARD); every command is answered by COMMAND_ACK. CTBR
goes as SET_ATTITUDE_TARGET with the attitude ignored (type_mask bit 7), FRD body rates and
PX4-normalized thrust. Every message is built by pymavlink; nothing is packed by hand.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

PX4_MAIN_MODE = {"manual": 1, "altctl": 2, "posctl": 3, "auto": 4, "acro": 5, "offboard": 6}
"""PX4 custom main modes (the upper 16 bits of HEARTBEAT.custom_mode are main << 16)."""
PX4_AUTO_SUB_MODE = {"ready": 1, "takeoff": 2, "loiter": 3, "mission": 4, "rtl": 5, "land": 6}
"""PX4 AUTO sub modes (custom_mode bits 24..31)."""
FORCE_DISARM = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms even in flight (flight termination)."""
RATES_ONLY = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
"""SET_ATTITUDE_TARGET type_mask: use body rates and thrust, ignore the attitude (bit 7)."""
POSITION_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw used, the rest ignored."""


def custom_mode(main: str, sub: str | None = None) -> int:
    """HEARTBEAT.custom_mode of a PX4 mode, e.g. ('offboard') or ('auto', 'land')."""
    value = PX4_MAIN_MODE[main] << 16
    if sub is not None:
        value |= PX4_AUTO_SUB_MODE[sub] << 24
    return value


def mode_name(custom: int) -> str:
    """Readable PX4 mode of a HEARTBEAT.custom_mode ('offboard', 'auto.land', …)."""
    main = (custom >> 16) & 0xFF
    sub = (custom >> 24) & 0xFF
    names = {v: k for k, v in PX4_MAIN_MODE.items()}
    name = names.get(main, f"main{main}")
    if name == "auto":
        subs = {v: k for k, v in PX4_AUTO_SUB_MODE.items()}
        name += "." + subs.get(sub, f"sub{sub}")
    return name


class Px4Link:
    """The companion computer's MAVLink connection to one PX4 vehicle (non-blocking)."""

    def __init__(
        self, url: str, system: int = 245, component: int = 190, target_system: int = 1, clock=None
    ):
        self.clock = clock or time.monotonic
        self.conn = mavutil.mavlink_connection(
            url, source_system=system, source_component=component, autoreconnect=True
        )
        self.target = (target_system, 1)
        self.t0 = self.clock()
        self.last_heartbeat: float | None = None
        self.armed = False
        self.mode = "unknown"
        self.landed: int | None = None
        self.acks: dict[int, int] = {}
        self.position_ned = None
        self.received = 0
        self._next_hb = 0.0

    def time_boot_ms(self) -> int:
        """Milliseconds since this link started (the setpoints' timestamps)."""
        return int((self.clock() - self.t0) * 1e3) & 0xFFFFFFFF

    def poll(self) -> None:
        """Read everything that arrived; send our heartbeat when one is due."""
        now = self.clock()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            self.received += 1
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == self.target[0]:
                if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                    continue  # another companion or a GCS, not the vehicle
                self.last_heartbeat = self.clock()
                self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = mode_name(msg.custom_mode)
            elif kind == "COMMAND_ACK":
                self.acks[msg.command] = msg.result
            elif kind == "EXTENDED_SYS_STATE":
                self.landed = msg.landed_state
            elif kind == "LOCAL_POSITION_NED":
                self.position_ned = (msg.x, msg.y, msg.z)

    def heartbeat_age(self) -> float:
        """Seconds since the vehicle's last heartbeat (inf before the first)."""
        return float("inf") if self.last_heartbeat is None else self.clock() - self.last_heartbeat

    def command(self, command: int, *params: float) -> None:
        """Send a COMMAND_LONG (its COMMAND_ACK lands in `acks`)."""
        self.acks.pop(command, None)
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(*self.target, command, 0, *p)

    def arm(self) -> None:
        """Ask to arm."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self, force: bool = False) -> None:
        """Ask to disarm; `force` disarms in flight (the motors stop: the vehicle falls)."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM if force else 0)

    def set_offboard(self) -> None:
        """Ask for OFFBOARD: custom mode enabled, main mode 6."""
        self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            PX4_MAIN_MODE["offboard"],
        )

    def land(self) -> None:
        """Ask PX4 to land where it is (AUTO.LAND)."""
        self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"))

    def send_rates(self, thrust_norm: float, rates_frd) -> None:
        """CTBR setpoint: PX4-normalized thrust in [0, 1], body rates (rad/s) in FRD."""
        r = [float(x) for x in rates_frd]
        self.conn.mav.set_attitude_target_send(
            self.time_boot_ms(), *self.target, RATES_ONLY, [1.0, 0.0, 0.0, 0.0], *r,
            float(thrust_norm),
        )  # fmt: skip

    def send_position(self, pos_ned, yaw_ned: float) -> None:
        """Position setpoint (m, NED) with a heading (rad, NED)."""
        x, y, z = (float(v) for v in pos_ned)
        self.conn.mav.set_position_target_local_ned_send(
            self.time_boot_ms(), *self.target, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
            x, y, z, 0, 0, 0, 0, 0, 0, float(yaw_ned), 0,
        )  # fmt: skip

    def close(self) -> None:
        """Close the socket."""
        self.conn.close()
