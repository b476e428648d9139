"""The runtime against the simulated PX4 vehicle over loopback MAVLink and UDP mocap, in lockstep.

A fake clock advances 8 ms per vehicle step and the runtime ticks every second step, so the
flights are deterministic and independent of the machine's load; the packets are real (UDP on
127.0.0.1, pymavlink on both sides). Each fault ends in its defined failsafe, with a log entry.
"""

import socket

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from deploy_support import FakeClock, FaultyMocap, random_params

from agilepe.deploy.export import export_policy
from agilepe.deploy.mavlink import Px4Link
from agilepe.deploy.mocap import UdpMocap, UdpMocapSender
from agilepe.deploy.policy import OnnxPolicy
from agilepe.deploy.runtime import FlightConfig, MocapConfig, Runtime
from agilepe.deploy.safety import SafetyConfig
from agilepe.deploy.vehicle import SimVehicle, VehicleConfig
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.networks import NetworkConfig
from agilepe.rl.config import PPOConfig

NET = NetworkConfig(actor_hidden=(32, 32))
ENV = PursuitEvasion(EnvConfig())


def make_policy(head_scale=1.0, bias=None):
    """A fresh random pursuer; `bias` pins the actor's raw output (e.g. full thrust)."""
    params = random_params(jax.random.PRNGKey(0), ENV, NET, head_scale=head_scale)
    if bias is not None:
        params["actor"]["Dense_0"]["kernel"] = params["actor"]["Dense_0"]["kernel"] * 0.0
        params["actor"]["Dense_0"]["bias"] = jnp.asarray(bias, jnp.float32)
    return OnnxPolicy(export_policy(params, NET, PPOConfig(), ENV.cfg, "pursuer"))


@pytest.fixture(scope="module")
def hover_policy():
    return make_policy(head_scale=1.0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Flight:
    """One vehicle, one runtime and a hovering opponent body, stepped together."""

    def __init__(self, policy, vehicle=None, **flight):
        self.clock = clock = FakeClock()
        port = free_port()
        self.mocap = UdpMocap(port=0, clock=clock)
        self.link = Px4Link(f"udpin:127.0.0.1:{port}", clock=clock)
        vcfg = vehicle or VehicleConfig(start=(0.0, -1.5, 0.0))
        self.vehicle = SimVehicle(vcfg, f"udpout:127.0.0.1:{port}", [self.mocap.address], clock)
        self.faults = FaultyMocap(self.vehicle.mocap[0])
        self.vehicle.mocap = [self.faults]
        self.opponent = UdpMocapSender(self.mocap.address)
        self.opponent_pos = np.array([0.0, 1.0, 1.5])
        flight.setdefault("duration", 2.0)
        flight.setdefault("takeoff_speed", 1.5)  # a quicker take-off keeps the tests short
        flight.setdefault("settle", 0.5)
        flight.setdefault("hover_thrust", vcfg.hover_thrust)
        flight.setdefault("mocap", MocapConfig(bodies=(1, 2)))
        self.cfg = FlightConfig(**flight)
        self.runtime = Runtime(policy, self.cfg, self.mocap, self.link, clock=clock)
        self.records = []
        self.vehicle_running = True
        self.runtime_running = True

    def run(self, seconds, until=None):
        """Advance up to `seconds` (stops early once the runtime is done or `until(self)`)."""
        for k in range(round(seconds / 0.008)):
            self.clock.t += 0.008
            if self.vehicle_running:
                self.vehicle.step()
            self.opponent.send(2, self.clock.t, self.opponent_pos, [1.0, 0.0, 0.0, 0.0])
            if k % 2 == 1 and self.runtime_running:
                self.records.append(self.runtime.tick())
            if self.runtime.phase == "done" or (until is not None and until(self)):
                return self

    def phases(self):
        out = []
        for phase in [r["phase"] for r in self.records] + [self.runtime.phase]:
            if not out or out[-1] != phase:
                out.append(phase)
        return out

    def events(self):
        return [e.fault for e in self.runtime.safety.events]

    def vehicle_events(self):
        return [what for _, what in self.vehicle.events]

    def close(self):
        for x in (self.mocap, self.link, self.vehicle, self.opponent):
            x.close()


def test_full_flight_sequence(hover_policy):
    f = Flight(hover_policy)
    f.run(40.0)
    assert f.phases() == ["preflight", "arming", "offboard", "takeoff", "policy", "landing", "done"]
    assert f.events() == []  # no fault in a clean flight
    ve = f.vehicle_events()
    assert ve[:2] == ["armed", "mode offboard"]
    assert "mode auto.land" in ve and "auto-disarm after landing" in ve
    assert not f.vehicle.armed and f.vehicle.pos[2] == 0.0
    policy_ticks = [r for r in f.records if r["sent"] == "rates"]
    assert len(policy_ticks) == round(f.cfg.duration / hover_policy.info.control_dt)
    # Setpoints were streamed before the OFFBOARD request (PX4 refuses otherwise).
    first_offboard = next(i for i, r in enumerate(f.records) if r["phase"] == "offboard")
    assert all(r["sent"] == "position" for r in f.records[5:first_offboard])
    # The handover happened at the start pose.
    first = policy_ticks[0]
    assert np.linalg.norm(first["pos"] - np.array(f.cfg.start)) < f.cfg.settle_radius
    f.close()


def test_vehicle_flies_what_the_policy_commands(hover_policy):
    """The last CTBR setpoint the vehicle got, converted back, is the policy's command."""
    f = Flight(hover_policy, duration=5.0)
    f.run(30.0, until=in_policy)
    f.run(0.5)
    # The vehicle steps before the runtime ticks: it holds the setpoint of the tick before.
    rec = f.records[-2]
    assert rec["sent"] == "rates"
    kind, (thrust_norm, rates_frd) = f.vehicle.setpoint
    assert kind == "rates"
    from agilepe.deploy import frames as F

    assert np.allclose(F.frd_to_flu(rates_frd), rec["ctbr"][1:], atol=1e-6)
    t = F.thrust_from_px4(thrust_norm, f.vehicle.cfg.hover_thrust, 9.81)
    assert np.isclose(t, rec["ctbr"][0], atol=1e-5)
    f.close()


def test_arming_refused_ends_without_flight(hover_policy):
    f = Flight(hover_policy, vehicle=VehicleConfig(start=(0.0, -1.5, 0.0), refuse_arming=True))
    f.run(10.0)
    assert f.runtime.phase == "done"
    assert "arming_refused" in f.events()
    assert "arming refused" in f.vehicle_events() and not f.vehicle.armed
    assert all(r["sent"] != "rates" for r in f.records)
    f.close()


def test_offboard_refused_without_setpoint_stream():
    """The vehicle enforces the contract: OFFBOARD before any setpoint is rejected."""
    from agilepe.deploy.mavlink import mavlink

    clock = FakeClock()
    port = free_port()
    link = Px4Link(f"udpin:127.0.0.1:{port}", clock=clock)
    veh = SimVehicle(VehicleConfig(), f"udpout:127.0.0.1:{port}", [], clock)
    for _ in range(5):
        clock.t += 0.008
        veh.step()
        link.poll()
    link.set_offboard()
    for _ in range(3):
        clock.t += 0.008
        veh.step()
        link.poll()
    assert link.acks[mavlink.MAV_CMD_DO_SET_MODE] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert veh.mode == "posctl"
    link.close()
    veh.close()


def in_policy(f):
    return f.runtime.phase == "policy"


def test_geofence_breach_holds_then_lands():
    climb = make_policy(bias=[5.0, 0.0, 0.0, 0.0])  # full thrust: straight into the ceiling
    f = Flight(climb, duration=10.0, safety=SafetyConfig(hold_time=1.0))
    f.run(60.0)
    ev = f.events()
    assert ev[0] == "geofence" and "hold_timeout" in ev
    assert f.runtime.phase == "done" and not f.vehicle.armed
    assert f.vehicle.pos[2] == 0.0
    held = [r for r in f.records if r["response"] == "HOLD"]
    assert held and all(r["sent"] == "position" for r in held)
    # The fence is tested at the predicted stopping point: the ceiling (3 m) is never reached.
    assert max(r["pos"][2] for r in f.records if "pos" in r) < 3.0
    f.close()


def test_tilt_limit_holds():
    roll = make_policy(bias=[0.0, 3.0, 0.0, 0.0])  # full roll rate
    f = Flight(roll, duration=10.0, safety=SafetyConfig(tilt_max=30.0, hold_time=2.0))
    f.run(60.0)
    assert "tilt" in f.events() and f.runtime.phase == "done" and not f.vehicle.armed
    f.close()


def test_operator_kill_disarms_in_flight(hover_policy):
    f = Flight(hover_policy, duration=10.0)
    f.run(40.0, until=in_policy)
    f.run(0.5)
    f.runtime.safety.operator("operator_kill")
    f.run(5.0)
    assert "operator_kill" in f.events() and f.runtime.phase == "done"
    assert "force disarm" in f.vehicle_events() and not f.vehicle.armed
    f.close()


@pytest.mark.parametrize("fault", ["drop", "duplicate", "late"])
def test_mocap_packet_faults_are_absorbed(hover_policy, fault):
    """30 % dropped, every packet twice, or 30 % out of order: the flight goes on."""
    f = Flight(hover_policy, duration=3.0)
    f.run(40.0, until=in_policy)
    setattr(f.faults, fault, 0.3 if fault in ("drop", "late") else True)
    f.run(40.0)
    assert f.phases()[-2:] == ["landing", "done"]
    assert "mocap_stale" not in f.events()
    rejected = f.runtime.estimator.rejected()
    if fault == "duplicate":
        assert rejected["duplicate"] > 100
    if fault == "late":
        assert rejected["late"] > 20
    f.close()


def test_nan_pose_lands(hover_policy):
    f = Flight(hover_policy, duration=10.0)
    f.run(40.0, until=in_policy)
    f.faults.nan = True
    f.run(1.0)
    assert f.events()[0] == "mocap_stale" and f.runtime.safety.response.name == "LAND"
    assert f.runtime.estimator.rejected()["non_finite"] > 0
    f.faults.nan = False
    f.run(30.0)
    assert f.runtime.phase == "done" and not f.vehicle.armed
    f.close()


def test_heartbeat_loss_lands(hover_policy):
    f = Flight(hover_policy, duration=10.0)
    f.run(40.0, until=in_policy)
    # The vehicle's MAVLink goes silent (it keeps flying and its mocap keeps coming).
    send = f.vehicle.conn.mav.send
    f.vehicle.conn.mav.send = lambda *a, **k: None
    f.run(3.5)
    assert "heartbeat_lost" in f.events() and f.runtime.safety.response.name == "LAND"
    f.vehicle.conn.mav.send = send
    f.run(30.0)
    assert f.runtime.phase == "done" and "mode auto.land" in f.vehicle_events()
    f.close()


def test_offboard_loss_failsafe_on_the_vehicle(hover_policy):
    """The runtime stops (a crashed companion): PX4's failsafe lands the vehicle by itself."""
    f = Flight(hover_policy, duration=10.0)
    f.run(40.0, until=in_policy)
    f.run(0.5)
    f.runtime_running = False
    f.run(1.5)
    assert "offboard lost: failsafe land" in f.vehicle_events()
    f.run(20.0, until=lambda f: not f.vehicle.armed)
    assert not f.vehicle.armed and f.vehicle.pos[2] == 0.0
    f.close()


def test_opponent_lost_holds(hover_policy):
    f = Flight(hover_policy, duration=10.0)
    f.run(40.0, until=in_policy)
    f.opponent_pos = np.full(3, np.nan)  # the opponent's poses turn invalid
    f.run(0.5)
    assert "opponent_stale" in f.events() and f.runtime.safety.response.name == "HOLD"
    f.close()
