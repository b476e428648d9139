"""Interop: MAVSDK (a MAVLink client nobody here wrote) flies the simulated vehicle.

mavsdk ≥ 4 is the native C++ MAVSDK behind ctypes: no separate mavsdk_server, nothing to
download, so it runs offline. It connects, arms, starts offboard with an attitude-rate setpoint,
and stops offboard; the vehicle must follow PX4's contract closely enough for all of that.
"""

import math
import socket
import threading
import time

import numpy as np
import pytest

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk is a dev dependency (requirements.lock)")

from agilepe.deploy import frames as F  # noqa: E402
from agilepe.deploy.vehicle import SimVehicle, VehicleConfig  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk_arms_and_flies_offboard_rates():
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import AttitudeRate, Offboard

    port = free_port()
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
        mavsdk.ComponentType.COMPANION_COMPUTER))  # fmt: skip
    assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
    vehicle = SimVehicle(VehicleConfig(start=(0.0, 0.0, 0.0)), f"udpout:127.0.0.1:{port}")
    stop = threading.Event()
    runner = threading.Thread(target=vehicle.run, args=(60.0, stop.is_set), daemon=True)
    runner.start()
    try:
        system = sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK saw no autopilot heartbeat"
        action, offboard = Action(system), Offboard(system)
        action.arm()
        assert vehicle.armed
        # Hover thrust and a slow yaw to the right (FRD +z), as MAVSDK users command it.
        rate = AttitudeRate(0.0, 0.0, 30.0, vehicle.cfg.hover_thrust + 0.05)
        offboard.set_attitude_rate(rate)
        offboard.start()
        assert vehicle.mode == "offboard"
        time.sleep(1.5)
        kind, (thrust, rates_frd) = vehicle.setpoint
        assert kind == "rates" and math.isclose(
            thrust, vehicle.cfg.hover_thrust + 0.05, rel_tol=1e-6
        )
        assert np.allclose(rates_frd, [0.0, 0.0, math.radians(30.0)], atol=1e-6)
        assert vehicle.pos[2] > 0.05  # it climbs: thrust above hover
        yaw_rate_flu = F.frd_to_flu(rates_frd)[2]
        assert yaw_rate_flu < 0  # right in FRD is clockwise seen from above: −z in FLU
        offboard.stop()
        assert vehicle.mode == "auto.loiter"
    finally:
        stop.set()
        runner.join(5)
        vehicle.close()
        sdk.destroy()
