"""The calibration manoeuvre (`agilepe deploy --policy calibration`) end to end, in lockstep.

The runtime flies it on the simulated PX4 vehicle over loopback MAVLink and UDP mocap, writes
its MCAP log, and `agilepe calibrate` fits that log. The simulated vehicle flies the
simulator's default actuator (45 ms thrust and 30 ms rate delay, λ = 6.4 ms, gain 1), or none,
and hovers at 0.45 where the runtime assumes FlightConfig's default 0.5.
"""

import numpy as np
import pytest
import yaml
from deploy_support import FakeClock

from agilepe.cli import main
from agilepe.config import ConfigError
from agilepe.deploy.calibration_flight import CalibrationPolicy, deviations, parse_spec
from agilepe.deploy.demo import free_ports
from agilepe.deploy.flightlog import FlightLog, read_log
from agilepe.deploy.mavlink import Px4Link
from agilepe.deploy.mocap import UdpMocap
from agilepe.deploy.runtime import FlightConfig, MocapConfig, Runtime
from agilepe.deploy.scripted import load_policy
from agilepe.deploy.vehicle import SimVehicle, VehicleConfig
from agilepe.sim.config import SimConfig

START = (0.5, -0.5, 1.5)
SECONDS = 20.0


def fly_calibration(log, actuator: bool, spec: str = "calibration") -> Runtime:
    """One calibration flight of SECONDS under the runtime, logged to `log`."""
    clock = FakeClock()
    mav, moc = free_ports(2)
    cfg = FlightConfig(
        mavlink=f"udpin:127.0.0.1:{mav}",
        start=START,
        start_yaw=0.3,
        duration=SECONDS,
        takeoff_speed=1.5,
        settle=0.5,
        log=str(log),
        mocap=MocapConfig(port=moc, bodies=(1,)),  # one vehicle: solo needs one body
    )
    policy = load_policy(spec)
    link = Px4Link(cfg.mavlink, target_system=1, clock=clock)
    rt = Runtime(
        policy, cfg, UdpMocap(port=moc, clock=clock), link, FlightLog(log, {}), clock=clock
    )
    vehicle = SimVehicle(
        VehicleConfig(start=(START[0], START[1], 0.0), start_yaw=0.3),
        f"udpout:127.0.0.1:{mav}",
        [("127.0.0.1", moc)],
        clock,
        actuator=actuator,
    )
    for k in range(round((SECONDS + 20.0) / 0.008)):
        clock.t += 0.008
        vehicle.step()
        if k % 2 == 1:
            rt.tick()
        if rt.phase == "done":
            break
    for x in (rt.log, rt.link, rt.mocap, vehicle):
        x.close()
    return rt


@pytest.mark.parametrize("actuator", [True, False], ids=["actuator", "no-actuator"])
def test_the_calibration_flight_measures_the_vehicles_actuator(tmp_path, actuator, capsys):
    log = tmp_path / "cal.mcap"
    rt = fly_calibration(log, actuator)
    assert rt.phase == "done" and not rt.safety.events  # flown to the end, landed, no fault
    ticks, _, _ = read_log(log)
    flown = [r for r in ticks if r["sent"] == "rates"]
    assert len(flown) == round(SECONDS / rt.period)
    pos = np.array([r["pos"] for r in flown])
    assert np.abs(pos - START).max() < 0.5  # the hold keeps it near its start pose
    cmd = np.array([r["ctbr"] for r in flown])
    assert np.std(cmd[:, 1:], axis=0).min() > 0.5  # every rate axis excited

    out = tmp_path / "drone.yaml"
    assert main(["calibrate", str(log), "--out", str(out), "--bootstrap", "4"]) == 0
    capsys.readouterr()
    act = yaml.safe_load(out.read_text())["env"]["sim"]["actuator"]
    sub = SimConfig().sub_dt
    default = SimConfig().actuator
    if actuator:  # the vehicle's actuator: the delays to a sub-step, λ and gains within 5 %
        assert act["thrust_delay"] == pytest.approx(default.thrust_delay, abs=sub)
        assert act["rate_delay"] == pytest.approx(default.rate_delay, abs=sub)
        assert np.allclose(act["channel_smoothing"], default.smoothing_per_channel, rtol=0.05)
    else:  # commands act at once: no delay, no lag
        assert act["thrust_delay"] <= sub and act["rate_delay"] <= sub
        assert max(act["channel_smoothing"]) < 1e-3
    # The runtime maps thrust with FlightConfig's hover thrust, 0.5, the vehicle hovers at
    # 0.45: every command arrives 0.5 / 0.45 times too strong, and the fit says so.
    assert act["thrust_gain"] == pytest.approx(0.5 / 0.45, rel=0.02)
    assert np.allclose(act["rate_gain"], 1.0, rtol=0.05)
    assert act["rate_accel_limit"] == [0.0, 0.0, 0.0]  # the vehicle's torque is not limited


def test_the_excitation_is_the_calibration_flights_and_options_shape_it():
    dt, g = 0.016, 9.81
    stock = deviations(30.0, dt, g, parse_spec("calibration"))
    assert stock.shape == (round(30.0 / dt), 4)
    assert abs(stock[:, 0]).max() == pytest.approx(0.3 * g, rel=0.02)  # steps of up to ±30 %
    assert abs(stock[:, 1:]).max() <= 2.0
    half = deviations(30.0, dt, g, parse_spec("calibration:scale=0.5"))
    assert np.allclose(half, 0.5 * stock)
    slow = deviations(30.0, dt, g, parse_spec("calibration:yaw_hold=4,yaw_scale=0.5"))
    assert np.allclose(slow[:, :3], stock[:, :3])
    runs = np.diff(np.flatnonzero(np.diff(slow[:, 3]) != 0))
    assert runs.min() >= 4 and abs(slow[:, 3]).max() <= 1.0  # held 4 steps, half amplitude
    other = deviations(30.0, dt, g, parse_spec("calibration:seed=1"))
    assert not np.allclose(other, stock)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("calibration:scale=2", "scale = 2 is outside (0, 1]"),
        ("calibration:scale=0", "scale = 0 is outside (0, 1]"),
        ("calibration:yaw_hold=0", "yaw_hold = 0 is outside 1..16"),
        ("calibration:seed=x", "seed = 'x' is not an integer"),
        ("calibration:speed=1", "'speed=1' is not an option KEY=VALUE"),
        ("calibration:scale", "'scale' is not an option"),
    ],
)
def test_bad_calibration_options_are_refused_by_name(spec, message, capsys):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("]", r"\]")):
        CalibrationPolicy(spec)
    assert main(["deploy", "--policy", spec]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_only_a_solo_policy_may_name_fewer_bodies_than_agents():
    cfg = FlightConfig(mocap=MocapConfig(port=0, bodies=(3,)))
    mocap = UdpMocap(port=0)
    try:
        rt = Runtime(CalibrationPolicy(), cfg, mocap, link=None)
        assert rt.bodies == [3, 3] and rt.agent == 0  # the one vehicle stands for both agents
        with pytest.raises(ConfigError, match=r"must name 2 bodies"):
            Runtime(load_policy("scripted:hover"), cfg, mocap, link=None)
    finally:
        mocap.close()
