"""The rotor-level MuJoCo plant against analytic expectations, and flown through the runtime."""

import math

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco")

from agilepe.config import ConfigError, override  # noqa: E402
from agilepe.deploy.export import export_policy  # noqa: E402
from agilepe.deploy.policy import OnnxPolicy  # noqa: E402
from agilepe.deploy.scripted import ScriptedRuntimePolicy  # noqa: E402
from agilepe.env import EnvConfig, PursuitEvasion  # noqa: E402
from agilepe.policies import normalize as N  # noqa: E402
from agilepe.policies.learned import LearnedPolicy  # noqa: E402
from agilepe.policies.networks import NetworkConfig, init_actor  # noqa: E402
from agilepe.rl.config import PPOConfig  # noqa: E402
from agilepe.transfer import training_sim as TS  # noqa: E402
from agilepe.transfer.flight import fly, fly_batch  # noqa: E402
from agilepe.transfer.mujoco_plant import MujocoPlant  # noqa: E402
from agilepe.transfer.params import (  # noqa: E402
    AirframeConfig,
    MocapConfig,
    PlantConfig,
    RateControlConfig,
)
from agilepe.transfer.rate_controller import Mixer, RateController  # noqa: E402
from agilepe.transfer.response import plant_step, sim_step, step_metrics  # noqa: E402
from agilepe.transfer.score import score  # noqa: E402
from agilepe.transfer.vehicle import Mocap, PlantVehicle  # noqa: E402

G = 9.81
QUIET = PlantConfig(rate_control=RateControlConfig(gyro_noise=0.0))
"""The plant without gyro noise: what analytic expectations hold exactly for."""
NO_DRAG = AirframeConfig(rotor_drag=0.0, drag_area=(0.0, 0.0, 0.0))


def tilt_deg(q: np.ndarray) -> float:
    """Angle between body z and world up (degrees)."""
    return math.degrees(math.acos(min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))


# ----- the model ------------------------------------------------------------------------------


def test_mujoco_model_carries_the_airframes_mass_inertia_and_rotor_layout():
    plant = MujocoPlant(PlantConfig(), n=2)
    a = plant.airframe
    body = plant.model.body("drone1")
    assert body.mass[0] == pytest.approx(0.68 + 4 * 0.009)
    np.testing.assert_allclose(body.inertia, a.inertia, rtol=1e-5)
    # RotorS's hummingbird: T/W = 4 k_f ω_max² / (m g) ≈ 3.42, hover at 29 % of full thrust.
    assert a.thrust_to_weight == pytest.approx(4 * 8.54858e-6 * 838**2 / (0.716 * 9.81))
    assert a.hover_thrust(G) * a.thrust_to_weight == pytest.approx(1.0)
    # Thrust along body +z at each rotor, reaction torque ±κ about it (cw rotors push +z).
    gear = plant.model.actuator_gear[:4]
    np.testing.assert_allclose(gear[:, 2], 1.0)
    np.testing.assert_allclose(gear[:, 5], 0.016 * np.array([1, -1, 1, -1]))


def test_bad_plant_configs_fail_with_a_clear_message():
    with pytest.raises(ConfigError, match="rate_control.rate"):
        PlantConfig(physics_dt=0.002, rate_control=RateControlConfig(rate=300.0))
    with pytest.raises(ConfigError, match="rotor_speed_idle"):
        AirframeConfig(rotor_speed_idle=900.0)
    with pytest.raises(ConfigError, match="layout"):
        AirframeConfig(layout="hex")
    with pytest.raises(ValueError, match="at least one"):
        MujocoPlant(n=0)
    with pytest.raises(ValueError, match="pos must hold 2 × 3"):
        MujocoPlant(n=2).reset(np.zeros(3))
    with pytest.raises(ValueError, match="one runtime policy per agent"):
        fly([], np.zeros((2, 3)), np.zeros(2))


# ----- analytic checks ---------------------------------------------------------------------


def test_hover_holds_exactly_without_noise_and_drifts_little_with_it():
    quiet = MujocoPlant(QUIET)
    quiet.command(0, G, np.zeros(3))
    quiet.step(1500)  # 3 s
    np.testing.assert_allclose(quiet.pos[0], [0.0, 0.0, 1.0], atol=1e-6)
    assert quiet.thrust[0] == pytest.approx(G, rel=1e-9)
    noisy = MujocoPlant(PlantConfig(), seed=3)
    noisy.command(0, G, np.zeros(3))
    noisy.step(1500)
    # The motors' asymmetric time constants rectify gyro noise into a small climb.
    assert np.linalg.norm(noisy.pos[0, :2]) < 0.02
    assert abs(noisy.pos[0, 2] - 1.0) < 0.1
    assert tilt_deg(noisy.quat[0]) < 0.5


def test_free_fall_without_thrust_follows_the_analytic_laws():
    # No drag: z = z0 − g t² / 2.
    plant = MujocoPlant(PlantConfig(airframe=NO_DRAG))
    plant.reset(np.array([[0.0, 0.0, 10.0]]), rotor_speed=np.zeros((1, 4)))
    plant.disarm(0)
    plant.step(500)  # 1 s
    assert plant.pos[0, 2] == pytest.approx(10.0 - G / 2, abs=1e-6)
    assert plant.vel[0, 2] == pytest.approx(-G, abs=1e-6)
    # Quadratic body drag only (rotors stopped): z = z0 − (v_t² / g) ln cosh(g t / v_t).
    area = 0.04
    plant = MujocoPlant(PlantConfig(airframe=AirframeConfig(drag_area=(0.0, 0.0, area))))
    plant.reset(np.array([[0.0, 0.0, 10.0]]), rotor_speed=np.zeros((1, 4)))
    plant.disarm(0)
    plant.step(1000)  # 2 s
    m = plant.airframe.mass
    v_t = math.sqrt(m * G / (0.5 * 1.2 * area))
    t = 2.0
    # The drag is held over each 2 ms step (from the velocity at its start): 0.1 % slack.
    z = 10.0 - v_t**2 / G * math.log(math.cosh(G * t / v_t))
    assert plant.pos[0, 2] == pytest.approx(z, abs=0.01)
    assert plant.vel[0, 2] == pytest.approx(-v_t * math.tanh(G * t / v_t), abs=0.01)
    assert plant.pos[0, 2] > 10.0 - G * t**2 / 2 + 0.5  # the drag is not negligible here


def test_thrust_step_is_the_motors_first_order_response():
    plant = MujocoPlant(PlantConfig(airframe=NO_DRAG, rate_control=QUIET.rate_control))
    a = plant.airframe
    t, y, start, end = plant_step(plant, "thrust", 0.5 * G, duration=0.2)
    # Open loop: ω(t) = ω_c + (ω_0 − ω_c) e^(−t/τ_up), thrust 4 k_f ω² / m.
    c = math.sqrt(1.5 * a.mass * G / (4 * a.thrust_coefficient))
    d, tau = plant.hover_rotor_speed() - c, a.motor_tau_up
    omega = c + d * np.exp(-t / tau)
    np.testing.assert_allclose(y, 4 * a.thrust_coefficient * omega**2 / a.mass, rtol=1e-9)
    # Each step applies the exact mean of ω² over it: the climb rate is the exact integral.
    s = t[-1]
    integral = c * c * s + 2 * c * d * tau * (1 - math.exp(-s / tau))
    integral += d * d * tau / 2 * (1 - math.exp(-2 * s / tau))
    climb = 4 * a.thrust_coefficient / a.mass * integral - G * s
    assert plant.vel[0, 2] == pytest.approx(climb, rel=1e-6)
    m = step_metrics(t, y, start, end)
    assert m.overshoot == 0.0 and abs(m.final_error) < 0.1
    assert m.delay < 0.005 and 0.010 < m.rise < 0.030


def test_rate_steps_are_fast_well_damped_and_settle_on_the_setpoint():
    plant = MujocoPlant(PlantConfig(), seed=1)
    for channel, delay, rise in (
        ("roll", 0.012, 0.040),
        ("pitch", 0.012, 0.040),
        ("yaw", 0.040, 0.15),
    ):
        m = step_metrics(*plant_step(plant, channel, 1.0, duration=0.6))
        assert m.delay < delay and m.rise < rise, (channel, m)
        assert m.overshoot < 10.0 and abs(m.final_error) < 3.0, (channel, m)
    # Yaw is the weak axis: reaction torque only, and hover leaves 29 % of the rotors' range
    # below them, so a 3 rad/s yaw step is authority-limited where roll is not.
    roll = step_metrics(*plant_step(plant, "roll", 3.0, duration=0.6))
    yaw = step_metrics(*plant_step(plant, "yaw", 3.0, duration=0.6))
    assert yaw.rise > 4 * roll.rise


def test_the_training_actuator_model_step_is_its_delay_then_first_order():
    t, y, start, end = sim_step("roll", 1.0, duration=0.3)
    m = step_metrics(t, y, start, end)
    # 30 ms delay resolved to 19 sub-steps of 1.6 ms, then λ = 6.4 ms: 10 % after λ ln(10/9).
    assert m.delay == pytest.approx(0.0304 + 0.0064 * math.log(10 / 9), abs=0.0017)
    assert m.rise == pytest.approx(0.0064 * math.log(9), abs=0.0017)
    assert m.overshoot == 0.0


def test_a_pure_yaw_rate_keeps_the_thrust_axis_vertical_and_the_altitude():
    plant = MujocoPlant(PlantConfig(), seed=2)
    plant.command(0, G, np.array([0.0, 0.0, 2.0]))
    plant.step(500)
    assert plant.omega[0, 2] == pytest.approx(2.0, abs=0.1)
    assert tilt_deg(plant.quat[0]) < 0.5
    # Nothing holds the altitude, and while the rotors spin up and down for the yaw torque the
    # collective thrust (∝ ω², τ_up ≠ τ_down) is off for a moment: a few centimetres.
    assert abs(plant.pos[0, 2] - 1.0) < 0.05


def test_rates_are_body_frame_flu_and_thrust_is_along_body_z():
    plant = MujocoPlant(QUIET)
    plant.command(0, G, np.array([0.5, 0.0, 0.0]))  # roll right: body +y (left) goes up
    plant.step(100)
    q = plant.quat[0]
    body_y_up = 2.0 * (q[2] * q[3] + q[0] * q[1])
    assert body_y_up > 0.05
    # A tilted thrust accelerates the drone toward its tilt: left side up → toward −y.
    plant.command(0, G, np.zeros(3))
    plant.step(100)
    assert plant.vel[0, 1] < -0.05
    # Body rates from attitudes match MuJoCo's angular velocity (body frame, not world).
    plant.reset(np.array([[0.0, 0.0, 1.0]]), np.array([[math.cos(0.6), 0.0, math.sin(0.6), 0.0]]))
    plant.command(0, G, np.array([0.0, 0.0, 1.0]))
    plant.step(300)
    q0, w = plant.quat[0], plant.omega[0]
    plant.step(1)
    dq = _quat_mul(_conj(q0), plant.quat[0])
    np.testing.assert_allclose(2.0 * dq[1:] / plant.cfg.physics_dt, w, atol=0.02)


def _conj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip


# ----- rate controller and mixer ----------------------------------------------------------------


def test_mixer_realizes_torques_and_prioritizes_roll_pitch_over_yaw():
    a = AirframeConfig()
    mix = Mixer(a)
    u = np.array([[0.1, -0.05, 0.2]])
    t, pos, neg = mix(np.array([0.5]), u)
    f = t[0] * a.rotor_thrust_max
    np.testing.assert_allclose(mix.effectiveness @ f, u[0] * mix.torque_max, rtol=1e-9)
    assert f.sum() == pytest.approx(4 * 0.5 * a.rotor_thrust_max)
    assert not pos.any() and not neg.any()
    # Too much yaw at hover: roll stays whole, yaw is cut (and flagged), no rotor out of range.
    hover = a.hover_thrust(G)
    t, pos, neg = mix(np.array([hover]), np.array([[0.3, 0.0, 1.0]]))
    f = t[0] * a.rotor_thrust_max
    tau = mix.effectiveness @ f
    assert tau[0] == pytest.approx(0.3 * mix.torque_max[0])
    assert 0 < tau[2] < mix.torque_max[2]
    assert pos[0].tolist() == [False, False, True] and not neg.any()
    assert t.min() >= 0.0 and t.max() <= 1.0
    # An upper saturation lowers the collective instead of cutting roll.
    t, pos, _ = mix(np.array([0.9]), np.array([[0.3, 0.0, 0.0]]))
    assert t.max() == pytest.approx(1.0) and t.mean() < 0.9 and not pos.any()


def test_rate_controller_feed_forward_and_anti_windup():
    cfg = RateControlConfig(p=(0.5, 0.5, 1.0), i=(1.0, 1.0, 1.0), d=(0.0, 0.0, 0.0),
                            ff=(0.1, 0.0, 0.0), gyro_noise=0.0)  # fmt: skip
    ctrl = RateController(cfg, n=1)
    no = np.zeros((1, 3), bool)
    sp = np.array([[1.0, 0.0, 0.0]])
    u = ctrl.update(sp, np.zeros((1, 3)), no, no)
    assert u[0, 0] == pytest.approx(0.5 * 1.0 + 0.1 * 1.0)  # P + FF, the integral still empty
    for _ in range(10):
        ctrl.update(sp, np.zeros((1, 3)), no, no)
    grown = ctrl.integral[0, 0]
    assert grown > 0
    sat = np.array([[True, False, False]])
    for _ in range(10):
        ctrl.update(sp, np.zeros((1, 3)), sat, no)  # saturated the way the error pushes
    assert ctrl.integral[0, 0] == pytest.approx(grown)
    for _ in range(2000):
        ctrl.update(sp, np.zeros((1, 3)), no, no)
    assert ctrl.integral[0, 0] == pytest.approx(cfg.integrator_limit[0])


# ----- runtime interfaces ------------------------------------------------------------------------


def test_mocap_delivers_noisy_poses_at_its_rate_and_latency():
    plant = MujocoPlant(QUIET)
    clock = type("C", (), {"t": 0.0, "__call__": lambda self: self.t})()
    cfg = MocapConfig(position_noise=0.002, latency=0.004)
    mocap = Mocap(plant, cfg, [7], clock, seed=0)
    feed = mocap.feed()
    got = []
    for _ in range(1200):  # 2.4 s of physics steps
        plant.command(0, G, np.zeros(3))
        plant.step(1)
        clock.t = plant.time
        mocap.update(clock.t)
        got += feed.poll()
    assert 285 <= len(got) <= 288  # 120 Hz
    assert all(s.body == 7 and s.received == pytest.approx(s.t + 0.004) for s in got)
    assert all(s.received <= clock.t for s in got)
    err = np.stack([s.pos for s in got]) - np.array([0.0, 0.0, 1.0])
    assert np.std(err) == pytest.approx(0.002, rel=0.15)
    assert np.all(np.diff([s.seq for s in got]) == 1)


def test_vehicle_failsafe_lands_when_setpoints_stop():
    plant = MujocoPlant(QUIET)
    clock = type("C", (), {"t": 0.0, "__call__": lambda self: self.t})()
    v = PlantVehicle(plant, 0, clock)
    v.send_rates(plant.airframe.hover_thrust(G), np.zeros(3))
    clock.t = 0.01
    v.set_offboard()
    assert v.mode == "offboard"
    for _ in range(700):  # 1.4 s without a setpoint
        plant.step(1)
        clock.t = 0.01 + plant.time
        v.update(clock.t)
    assert v.mode == "auto.land"
    assert plant.vel[0, 2] < -0.2  # descending


ENV_CFG = EnvConfig(episode_steps=120)
"""Short episodes: every runtime test shares this config, so its compiled functions too."""


def _random_learned(role: str, gain: float = 1.0):
    """(LearnedPolicy, params, its ONNX export) of a fresh random network of `role`."""
    env = PursuitEvasion(ENV_CFG)
    net = NetworkConfig(actor_hidden=(32, 32))
    actor = init_actor(jax.random.PRNGKey(0 if role == "pursuer" else 1), env.obs_dim, 4, net)
    # The 0.01 head makes a fresh policy hover; a larger one gives it a path of its own.
    actor["Dense_0"]["kernel"] = actor["Dense_0"]["kernel"] * gain
    params = {"actor": actor, "obs_stats": N.init((env.obs_dim,))}
    onnx = OnnxPolicy(export_policy(params, net, PPOConfig(), ENV_CFG, role, source="random"))
    return LearnedPolicy(role, net, PPOConfig()), params, onnx


def test_runtime_plant_loop_flies_seconds_without_nan():
    pursuer = _random_learned("pursuer", gain=1.0)[2]
    evader = ScriptedRuntimePolicy("scripted:flee", ENV_CFG)
    rec = fly(
        [pursuer, evader],
        np.array([[0.0, -1.5, 1.5], [0.0, 1.5, 1.5]]),
        np.array([math.pi / 2, math.pi / 2]),
        steps=188,  # 3 s
    )
    assert rec.steps == 188 and not rec.stopped.any()
    for x in (rec.pos, rec.quat, rec.vel, rec.action):
        assert np.all(np.isfinite(x))
    assert np.all(np.abs(rec.action) <= 1.0)
    assert not any(": " in e and "agent" in e for e in rec.events), rec.events  # no faults
    # Both flew from their start poses; the evader moved away (it flees).
    np.testing.assert_allclose(rec.pos[0], [[0.0, -1.5, 1.5], [0.0, 1.5, 1.5]], atol=0.02)
    assert np.linalg.norm(rec.pos[-1, 1] - rec.pos[0, 1]) > 0.2


def test_a_heavier_plant_than_the_runtime_is_calibrated_for_sinks_as_newton_says():
    # A constant command (a zero network), flown once with the runtime calibrated to the plant
    # and once to the nominal airframe, whose body is 20 % lighter: T·(h_believed / h_true) − g
    # is the heavy vehicle's climb acceleration, T the command the calibrated flight shows
    # (the tolerance holds the motors' lag of about 25 ms at the start).
    hover = _random_learned("pursuer", gain=0.0)[2]
    nominal = PlantConfig(rate_control=RateControlConfig(gyro_noise=0.0))
    heavy = override(nominal, ["airframe.body_mass=0.816"])  # 1.2 × 0.68 kg
    start, yaw, steps = np.array([[0.0, -1.5, 1.5], [0.0, 1.5, 1.5]]), np.zeros(2), 62
    twin = ScriptedRuntimePolicy("scripted:hover", ENV_CFG)
    exact = fly([hover, twin], start, yaw, plant_cfg=heavy, steps=steps)
    believed = nominal.airframe.hover_thrust(G)
    off = fly([hover, twin], start, yaw, plant_cfg=heavy, steps=steps, hover_thrust=believed)
    ratio = believed / heavy.airframe.hover_thrust(G)
    t = steps * ENV_CFG.sim.control_dt
    # In the air the pursuer's climb: z(t) − z(0) = ½ a t² (from hover, drag ≪ at ≤ 1 m/s).
    a_exact = 2.0 * (exact.pos[-1, 0, 2] - exact.pos[0, 0, 2]) / t**2
    a_off = 2.0 * (off.pos[-1, 0, 2] - off.pos[0, 0, 2]) / t**2
    thrust = a_exact + G
    assert abs(ratio - nominal.airframe.mass / heavy.airframe.mass) < 1e-9
    assert a_off < -1.0, a_off  # it sinks: about 1.6 m/s² at a hover command
    np.testing.assert_allclose(a_off, ratio * thrust - G, atol=0.15)


def test_same_starts_in_both_simulators_and_one_scorer_for_both():
    env = PursuitEvasion(ENV_CFG)
    states = TS.initial_states(env, jax.random.PRNGKey(4), 2, env.default_params())
    (pursuer, p_params, p_onnx), (evader, e_params, e_onnx) = (
        _random_learned("pursuer", 3.0),
        _random_learned("evader", 3.0),
    )
    batch, info = TS.fly(env, pursuer, evader, states, jax.random.PRNGKey(5), p_params, e_params)
    s_train = score(env, batch)
    # The scorer reproduces the environment's own episode numbers on its trajectories.
    np.testing.assert_allclose(s_train["in_fov_rate"], info["in_fov_rate"], atol=1e-6)
    np.testing.assert_array_equal(s_train["length"], info["length"])
    pos, yaw, cyl = TS.start_poses(states)
    mj, records = fly_batch([p_onnx, e_onnx], pos, yaw, cyl)
    for e, rec in enumerate(records):
        np.testing.assert_allclose(rec.pos[0], pos[e], atol=0.02)  # the same start poses
        np.testing.assert_allclose(rec.pos[0], batch.pos[e, 0], atol=0.02)
    # The same network in both simulators: the first commands agree (one observation apart at
    # most: mocap noise and the estimator's velocity).
    np.testing.assert_allclose(mj.action[:, 0], batch.action[:, 0], atol=0.05)
    s_mj = score(env, mj)
    assert set(s_mj) == set(s_train)
    for k in ("in_fov_rate", "pursuer_tracking", "pursuer_du"):
        assert np.all(np.isfinite(s_mj[k])) and np.all(s_mj[k] >= 0)
    assert np.all(s_mj["pursuer_tracking"] > 0)


def test_tracking_error_and_its_yaw_part_on_hand_made_rotations():
    """Still drones commanding zero rates: one yaws at 2 rad/s, the other rolls at 1 rad/s.
    Both errors are the flown rate; only the yawing drone's shows in the yaw part."""
    from agilepe.sim import quaternion as Q
    from agilepe.transfer.score import Batch

    env = PursuitEvasion(ENV_CFG)
    T, dt = ENV_CFG.episode_steps, ENV_CFG.sim.control_dt
    t = np.arange(T + 1) * dt
    pos = np.zeros((1, T + 1, 2, 3), np.float32)
    pos[..., 0, :], pos[..., 1, :] = (0.0, 0.0, 1.5), (2.0, 0.0, 1.5)
    yawing = np.asarray(Q.from_axis_angle(np.array([0.0, 0.0, 1.0]), 2.0 * t))
    rolling = np.asarray(Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), 1.0 * t))
    quat = np.stack([yawing, rolling], axis=1)[None].astype(np.float32)
    action = np.zeros((1, T, 2, 4), np.float32)  # zero commanded rates (and mid thrust)
    batch = Batch(
        pos=pos, quat=quat, action=action, length=np.array([T]),
        obstacles=np.zeros((1, 0, 4), np.float32), stopped=np.zeros((1, 2), bool),
    )  # fmt: skip
    s = score(env, batch)
    np.testing.assert_allclose(s["pursuer_tracking"], 2.0, rtol=1e-3)
    np.testing.assert_allclose(s["pursuer_yaw_tracking"], 2.0, rtol=1e-3)
    np.testing.assert_allclose(s["evader_tracking"], 1.0, rtol=1e-3)
    np.testing.assert_allclose(s["evader_yaw_tracking"], 0.0, atol=1e-4)


def _benchmark(name: str, monkeypatch):
    """benchmarks/NAME.py as a module (registered first: its dataclasses look it up)."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parent.parent / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_bench", path)
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, bench)
    spec.loader.exec_module(bench)
    return bench


@pytest.mark.parametrize(
    ("name", "argv"), [("sim2sim", ["--pursuer", "x"]), ("calibrate_plant", ["--train"])]
)
def test_benchmarks_refuse_a_bad_plant_override_naming_the_field(name, argv, capsys, monkeypatch):
    bench = _benchmark(name, monkeypatch)
    assert bench.main([*argv, "--plant-set", "airframe.bogus=1"]) == 2
    assert "airframe.bogus" in capsys.readouterr().err
    assert bench.main([*argv, "--plant-set", "airframe.body_mass=-1"]) == 2
    err = capsys.readouterr().err
    assert "airframe.body_mass" in err and "[0.005, 50]" in err


def test_calibrate_plant_reuse_checks_the_train_set_overrides(monkeypatch):
    """A reused run must carry each `--train-set` value; a missing or other value is named."""
    bench = _benchmark("calibrate_plant", monkeypatch)
    cfg = {"env": {"sim": {"randomization": {"enabled": False}}}, "frames": 10}
    off = "train.env.sim.randomization.enabled=false"
    assert bench.unlike_sets(cfg, [off]) == {}
    assert bench.unlike_sets(cfg, ["train.frames=10"]) == {}
    wrong = bench.unlike_sets(cfg, ["train.env.sim.randomization.enabled=true"])
    assert wrong == {"train.env.sim.randomization.enabled": (False, "true")}
    assert "train.env.sim.bogus" in bench.unlike_sets(cfg, ["train.env.sim.bogus=1"])


def test_calibrate_plant_over_seeds_measures_the_gap_s_size_too(monkeypatch):
    """Two seeds, hand-made: the signed change is averaged as given; the size change is
    |calibrated gap| − |default gap|, so a pessimistic default (−0.03) shrinking to +0.01
    counts as −0.02 where the signed change says +0.04."""
    bench = _benchmark("calibrate_plant", monkeypatch)
    one = lambda g0, g1: {"summary": {  # noqa: E731
        "default": {"gap": {"mean": g0}}, "calibrated": {"gap": {"mean": g1}},
        "change": {k: {"mean": g1 - g0} for k in ("gap", "gap_randomized", "mujoco_in_fov")},
    }}  # fmt: skip
    out = bench.over_seeds([one(-0.03, 0.01), one(0.05, 0.02)])
    np.testing.assert_allclose(out["gap"]["per_seed"], [0.04, -0.03])
    np.testing.assert_allclose(out["abs_gap"]["per_seed"], [-0.02, -0.03])
    np.testing.assert_allclose(out["abs_gap"]["mean"], -0.025)
    assert out["abs_gap"]["ci"] > 0


def _s2s_file(fov_train, fov_mj, oob_mj, role="pursuer"):
    """A `sim2sim.py --json` result of one match: the learned `role` against `scripted:flee`."""
    n = len(fov_train)
    per = lambda fov, oob: {"in_fov_rate": fov, f"{role}_oob": oob}  # noqa: E731
    p, e = ("runs/x@pursuer:refined", "scripted:flee")[:: 1 if role == "pursuer" else -1]
    match = {"pursuer": p, "evader": e, "learned": [role], "per_episode": {
        "training_sim": per(fov_train, [False] * n), "mujoco": per(fov_mj, oob_mj)}}  # fmt: skip
    return {"matches": [match]}


def test_sim2sim_seeds_pools_each_seeds_gaps_and_exits(monkeypatch, tmp_path, capsys):
    """Two seeds, hand-made: per-seed gaps, their mean and std, the paired pool and the exits
    summed over seeds with their Wilson bound; an evader's gap has the opposite sign."""
    bench = _benchmark("sim2sim_seeds", monkeypatch)
    s0 = _s2s_file([0.9, 0.8], [0.8, 0.8], [False, True])  # gaps 0.1, 0.0
    s1 = _s2s_file([0.5, 0.7], [0.6, 0.6], [False, False])  # gaps −0.1, 0.1
    (row,) = bench.pool({"full": [s0, s1]})
    np.testing.assert_allclose(row["gap_per_seed"], [0.05, 0.0])
    np.testing.assert_allclose(row["gap_seed_mean"], 0.025)
    np.testing.assert_allclose(row["gap_seed_std"], np.std([0.05, 0.0], ddof=1))
    np.testing.assert_allclose(row["gap_pooled"]["mean"], 0.025)
    assert row["mujoco_oob"]["count"] == 1 and row["mujoco_oob"]["episodes"] == 4
    assert row["training_oob"]["count"] == 0 and row["opponent"] == "scripted:flee"
    np.testing.assert_allclose(row["mujoco_oob"]["high"], bench.wilson(1, 4)[2])
    (ev,) = bench.pool({"full": [_s2s_file([0.9], [0.8], [False], role="evader")]})
    np.testing.assert_allclose(ev["gap_per_seed"], [-0.1])
    # The command line reads the files and prints one row; a bad argument is a clear error.
    for i, s in enumerate((s0, s1)):
        (tmp_path / f"s{i}.json").write_text(__import__("json").dumps(s))
    files = f"{tmp_path / 's0.json'},{tmp_path / 's1.json'}"
    assert bench.main([f"full={files}"]) == 0
    assert "| full | pursuer vs scripted:flee | 2 | +0.050 / +0.000 |" in capsys.readouterr().out
    assert bench.main(["full"]) == 2
    assert "expected NAME=FILE" in capsys.readouterr().err
    assert bench.main([f"full={tmp_path / 'missing.json'}"]) == 2
