"""Read a PX4 ULog into calibration channels: rate and thrust setpoints against gyro and accel.

Topics (uORB names and fields as PX4 logs them):

    vehicle_rates_setpoint     roll, pitch, yaw (rad/s, FRD), thrust_body[3] (normalized, FRD:
                               thrust_body[2] = −throttle): the command, whatever flight mode
                               produced it (offboard CTBR, acro, or the attitude loop)
    vehicle_thrust_setpoint    xyz[3]: the thrust command, when vehicle_rates_setpoint has none
    vehicle_angular_velocity   xyz[3] (rad/s, FRD), timestamp_sample: the gyro, filtered and
                               bias-corrected; else sensor_combined.gyro_rad[3]
    vehicle_acceleration       xyz[3] (m/s², FRD): the specific force; else
                               sensor_combined.accelerometer_m_s2[3]
    vehicle_land_detected      landed: samples on the ground are not scored (on the ground the
                               accelerometer reads g whatever the thrust command)
    MPC_THR_HOVER (parameter) / hover_thrust_estimate.hover_thrust: the thrust map's reference

Frames become the simulator's through `agilepe.deploy.frames`: FRD → FLU for the rates, and
the normalized thrust → m/s² by PX4's own offboard map T = throttle · g / hover.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilepe.calibrate.series import CalibrationError, Channel, Recording
from agilepe.deploy import frames

TOPICS = (
    "vehicle_rates_setpoint",
    "vehicle_thrust_setpoint",
    "vehicle_angular_velocity",
    "vehicle_acceleration",
    "sensor_combined",
    "vehicle_land_detected",
    "hover_thrust_estimate",
)
"""The topics read (pyulog parses nothing else, which keeps big logs quick)."""

MAGIC = b"ULog\x01\x12\x35"
"""The first bytes of every ULog file."""


def _load(path: Path):
    from pyulog import ULog

    try:
        return ULog(str(path), message_name_filter_list=list(TOPICS))
    except Exception as e:  # pyulog raises a handful of types on a damaged file
        raise CalibrationError(f"{path}: not a readable PX4 ULog ({e})") from None


def _topic(ulog, name: str) -> dict[str, np.ndarray] | None:
    """The first instance of a topic's fields, or None when the log lacks it."""
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0 and len(d.data.get("timestamp", ())):
            return d.data
    return None


def _times(data: dict[str, np.ndarray]) -> np.ndarray:
    """Seconds: the sensor's sample time where the topic has one, else its publish time."""
    t = data.get("timestamp_sample")
    return (t if t is not None and np.all(t > 0) else data["timestamp"]).astype(np.float64) * 1e-6


def _vec(data: dict[str, np.ndarray], field: str) -> np.ndarray:
    """A float[3] field as (N, 3)."""
    return np.stack([data[f"{field}[{i}]"] for i in range(3)], -1).astype(np.float64)


def _hover(ulog, data_hte, given: float | None) -> tuple[float | None, str]:
    """The thrust map's reference hover thrust and where it came from."""
    if given is not None:
        return given, "given (--hover-thrust)"
    value = ulog.initial_parameters.get("MPC_THR_HOVER")
    if value is not None and 0.0 < float(value) < 1.0:
        return float(value), "the log's MPC_THR_HOVER parameter"
    if data_hte is not None and len(data_hte.get("hover_thrust", ())):
        valid = data_hte.get("valid", np.ones(len(data_hte["hover_thrust"])))
        h = data_hte["hover_thrust"][np.asarray(valid, bool)]
        if len(h) and 0.0 < float(np.median(h)) < 1.0:
            return float(np.median(h)), "the log's hover_thrust_estimate (median)"
    return None, ""


PROVISIONAL_HOVER = 0.5
"""Hover thrust the commands are converted with when the log names none: the fitted gain then
gives the vehicle's own hover thrust, and the config's thrust gain is 1 relative to it."""


def read_ulog(
    path: str | Path,
    hover_thrust: float | None = None,
    gravity: float = 9.81,
    start: float | None = None,
    end: float | None = None,
) -> Recording:
    """Calibration channels of a PX4 ULog, in FLU and m/s² (times in s since boot)."""
    path = Path(path)
    ulog = _load(path)
    rates = _topic(ulog, "vehicle_rates_setpoint")
    gyro = _topic(ulog, "vehicle_angular_velocity")
    accel = _topic(ulog, "vehicle_acceleration")
    combined = _topic(ulog, "sensor_combined")
    thrust_sp = _topic(ulog, "vehicle_thrust_setpoint")
    notes: list[str] = []
    missing = []
    if rates is None:
        missing.append("vehicle_rates_setpoint (the rate commands)")
    if gyro is None and combined is None:
        missing.append("vehicle_angular_velocity or sensor_combined (the gyro)")
    if accel is None and combined is None:
        missing.append("vehicle_acceleration or sensor_combined (the accelerometer)")
    has_thrust = rates is not None and "thrust_body[2]" in rates
    if not has_thrust and thrust_sp is None:
        missing.append("vehicle_rates_setpoint.thrust_body or vehicle_thrust_setpoint (thrust)")
    if missing:
        raise CalibrationError(
            f"{path}: missing topics: {'; '.join(missing)}. PX4's default logger profile logs "
            "them; add the high-rate profile (SDLOG_PROFILE bit 4) for full-rate samples"
        )
    t_cmd = _times(rates)
    cmd = frames.frd_to_flu(np.stack([rates["roll"], rates["pitch"], rates["yaw"]], -1))
    if has_thrust:
        t_thr, throttle = t_cmd, -rates["thrust_body[2]"].astype(np.float64)
    else:
        t_thr, throttle = _times(thrust_sp), -thrust_sp["xyz[2]"].astype(np.float64)
        notes.append("thrust command from vehicle_thrust_setpoint")
    if gyro is not None:
        t_gyro, omega = _times(gyro), frames.frd_to_flu(_vec(gyro, "xyz"))
    else:
        t_gyro, omega = _times(combined), frames.frd_to_flu(_vec(combined, "gyro_rad"))
        notes.append("gyro from sensor_combined (not bias-corrected: the offset absorbs it)")
    if accel is not None:
        t_acc, f_body = _times(accel), frames.frd_to_flu(_vec(accel, "xyz"))
    else:
        t_acc = _times(combined)
        if "accelerometer_timestamp_relative" in combined:
            t_acc = t_acc + combined["accelerometer_timestamp_relative"] * 1e-6
        f_body = frames.frd_to_flu(_vec(combined, "accelerometer_m_s2"))
        notes.append("accelerometer from sensor_combined")
    hover, source = _hover(ulog, _topic(ulog, "hover_thrust_estimate"), hover_thrust)
    if hover is None:
        hover, source = PROVISIONAL_HOVER, "none"
        notes.append("no hover thrust in the log: the fit measures it")
    thrust = frames.thrust_from_px4(throttle, hover, gravity)
    airborne_gyro = _airborne(ulog, t_gyro)
    airborne_acc = _airborne(ulog, t_acc)
    if airborne_acc is not None:
        notes.append(f"{np.mean(~airborne_acc):.0%} of samples on the ground, not scored")

    def window(t: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        ok = np.ones(len(t), bool) if mask is None else mask.copy()
        if start is not None:
            ok &= t >= start
        if end is not None:
            ok &= t <= end
        return ok

    cg, ca, cc, ct = (
        window(t_gyro, airborne_gyro),
        window(t_acc, airborne_acc),
        window(t_cmd),
        window(t_thr),
    )
    channels = {"thrust": Channel("thrust", t_thr[ct], thrust[ct], t_acc[ca], f_body[ca, 2])}
    for i, name in enumerate(("roll", "pitch", "yaw")):
        channels[name] = Channel(name, t_cmd[cc], cmd[cc, i], t_gyro[cg], omega[cg, i])
    return Recording(
        source=f"PX4 ULog {path.name}",
        channels=channels,
        hover_thrust=hover,
        hover_source=source,
        notes=tuple(notes),
    )


def _airborne(ulog, t: np.ndarray) -> np.ndarray | None:
    """Whether the vehicle was in the air at each time (None: the log does not say)."""
    land = _topic(ulog, "vehicle_land_detected")
    if land is None or "landed" not in land:
        return None
    tl = land["timestamp"].astype(np.float64) * 1e-6
    i = np.searchsorted(tl, t, side="right") - 1
    landed = np.asarray(land["landed"], bool)
    # Before the first land-detector message the state is unknown: treat it as on the ground.
    return (i >= 0) & ~landed[np.clip(i, 0, None)]
