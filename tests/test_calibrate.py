"""Actuator calibration: the model equals the simulator's, synthetic logs with known answers
are recovered (PX4 ULog and MCAP readers included), bad logs are refused, the CLI writes a
config the other commands take."""

import functools
import json
from dataclasses import replace

import numpy as np
import pytest
from ulog_support import write_ulog

from agilepe.calibrate import model
from agilepe.calibrate import synthetic as S
from agilepe.calibrate.calibration import calibrate
from agilepe.calibrate.fit import FitOptions
from agilepe.calibrate.series import CalibrationError, Channel
from agilepe.calibrate.ulog import read_ulog
from agilepe.cli import main
from agilepe.config import SECTIONS, load_yaml
from agilepe.deploy import frames
from agilepe.sim.config import SimConfig

DURATION = 30.0
"""Seconds of synthetic flight: at 30 s the thrust λ's own std is about 5 % (benchmark)."""
FAST = FitOptions(bootstrap=6)
"""Few bootstrap refits: the tests check the fit, the uncertainties only for being sane."""
LINEAR = FitOptions(bootstrap=6, rate_limit=False)
"""For the readers and refusals: no slew-limit search (the recovery tests cover it), as it
is most of a fit's time."""

SETS = S.PARAMETER_SETS


def check_recovery(cal, true: S.TrueActuator, cfg: SimConfig, gain_tol=0.05, lam_tol=0.05):
    """Every fitted figure within tolerance of the truth: delays ±1 sub-step, λ and gain 5 %."""
    fits = cal.shared
    assert abs(fits["thrust"].delay_steps - S.true_delay_steps(true.thrust_delay, cfg)) <= 1
    for c in ("roll", "pitch", "yaw"):
        assert abs(fits[c].delay_steps - S.true_delay_steps(true.rate_delay, cfg)) <= 1, c
    gains = (true.thrust_gain, *true.rate_gain)
    for c, lam, gain in zip(("thrust", "roll", "pitch", "yaw"), true.smoothing, gains):
        assert S.relative_error(fits[c].time_constant, lam) <= lam_tol, (c, fits[c])
        assert S.relative_error(fits[c].gain, gain) <= gain_tol, (c, fits[c])
        assert fits[c].gain_std > 0 and fits[c].time_constant_std > 0
    for c, limit in zip(("roll", "pitch", "yaw"), true.rate_accel_limit):
        if limit > 0:
            assert S.relative_error(fits[c].accel_limit, limit) <= 0.05, (c, fits[c])
            assert fits[c].accel_limit_std > 0
        else:  # a limit that never acts is not fitted
            assert fits[c].accel_limit == 0.0, (c, fits[c])


@functools.cache
def flight(name: str, noise: bool = True) -> S.SyntheticLog:
    """A synthetic calibration log of a parameter set (flown once per test session)."""
    return S.synthetic_log(SETS[name], DURATION, seed=3, noise=noise)


@functools.cache
def fitted(name: str):
    """The calibration of `flight(name)`."""
    log = flight(name)
    return calibrate(log.recording, log.cfg.sub_dt, FAST)


@pytest.mark.parametrize("name", ["slow", "torque"])
def test_model_reproduces_the_simulator_exactly(name):
    true = SETS[name]
    log = flight(name, noise=False)
    cfg = log.cfg
    for i, c in enumerate(("thrust", "roll", "pitch", "yaw")):
        ch = log.recording.channels[c]
        # The sensors' noise and bias are added after the simulator: take its own response.
        sampled = ch.response_t[:, 0] / cfg.sub_dt - 0.5
        truth = log.applied[np.rint(sampled).astype(int), i]
        ch = Channel(c, ch.command_t, ch.command, ch.response_t, truth)
        d = S.true_delay_steps(true.thrust_delay if i == 0 else true.rate_delay, cfg)
        p = model.prepare(ch, cfg.sub_dt, 40, 0.25)
        gain = (true.thrust_gain, *true.rate_gain)[i]
        limit = (0.0, *true.rate_accel_limit)[i]
        predicted = model.response(p, d, true.smoothing[i], gain, 0.0, limit)
        np.testing.assert_allclose(predicted, p.y, atol=1e-4 * np.abs(p.y).max(), err_msg=c)
        # One sub-step off is visibly wrong: the comparison can tell.
        off = model.response(p, d + 1, true.smoothing[i], gain, 0.0, limit)
        assert np.max(np.abs(off - p.y)) > 1e-2 * np.abs(p.y).max()
        if limit > 0:  # and so is the same channel without its limit
            free = model.response(p, d, true.smoothing[i], gain, 0.0)
            assert np.max(np.abs(free - p.y)) > 0.1 * np.abs(p.y).max()


@pytest.mark.parametrize("name", list(SETS))
def test_synthetic_logs_are_recovered(name):
    cal = fitted(name)
    check_recovery(cal, SETS[name], flight(name).cfg)
    sim = cal.sim_config()
    assert sim.actuator.rate_gain == pytest.approx(SETS[name].rate_gain, rel=0.05)
    assert sim.actuator.channel_smoothing == pytest.approx(SETS[name].smoothing, rel=0.05)
    assert sim.actuator.rate_accel_limit == pytest.approx(SETS[name].rate_accel_limit, rel=0.05)


def test_recovery_check_can_fail():
    true, cal, cfg = SETS["paper"], fitted("paper"), flight("paper").cfg
    with pytest.raises(AssertionError):
        check_recovery(cal, replace(true, rate_gain=(1.08, 1.0, 1.0)), cfg)
    with pytest.raises(AssertionError):
        check_recovery(cal, replace(true, thrust_delay=true.thrust_delay + 0.0035), cfg)
    with pytest.raises(AssertionError):
        check_recovery(cal, replace(true, smoothing=(0.0064, 0.0064, 0.0072, 0.0064)), cfg)


BOOT_US = 10_000_000
"""The synthetic flight starts 10 s after boot (PX4 timestamps are µs since boot)."""


def write_px4_log(log: S.SyntheticLog, path, hover: float, g: float = 9.81, **drop) -> None:
    """The synthetic flight as PX4 would log it: FRD, normalized thrust, µs since boot; the
    first second on the ground (the accelerometer reads g whatever the command)."""
    ch = log.recording.channels
    us = lambda t: (np.asarray(t) * 1e6).astype(np.int64) + BOOT_US
    rates = frames.flu_to_frd(np.stack([ch[c].command for c in ("roll", "pitch", "yaw")], -1))
    throttle = ch["thrust"].command * hover / g
    ts = ch["roll"].response_t[:, 0]
    omega = frames.flu_to_frd(np.stack([ch[c].response for c in ("roll", "pitch", "yaw")], -1))
    specific = ch["thrust"].response.copy()
    specific[ts < 1.0] = g
    topics = {
        "vehicle_rates_setpoint": {
            "timestamp": us(ch["roll"].command_t),
            "roll": rates[:, 0],
            "pitch": rates[:, 1],
            "yaw": rates[:, 2],
            "thrust_body": np.stack([0 * throttle, 0 * throttle, -throttle], -1),
        },
        "vehicle_angular_velocity": {
            "timestamp": us(ts) + 150,
            "timestamp_sample": us(ts),
            "xyz": omega,
        },
        "vehicle_acceleration": {
            "timestamp": us(ts) + 300,
            "timestamp_sample": us(ts),
            "xyz": frames.flu_to_frd(np.stack([0 * specific, 0 * specific, specific], -1)),
        },
        "vehicle_land_detected": {
            "timestamp": us([0.0, 1.0]),
            "landed": np.array([True, False]),
        },
    }
    for name in drop:
        topics.pop(name)
    write_ulog(path, topics, {"MPC_THR_HOVER": hover})


@pytest.fixture(scope="module")
def px4_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("ulog") / "flight.ulg"
    write_px4_log(flight("slow"), path, hover=0.40)
    return path


def test_ulog_is_read_in_simulator_frames_and_units(px4_log):
    from pyulog import ULog

    assert {d.name for d in ULog(str(px4_log)).data_list} >= {"vehicle_rates_setpoint"}
    rec = read_ulog(px4_log)
    ch = flight("slow").recording.channels
    assert rec.hover_thrust == pytest.approx(0.40) and "MPC_THR_HOVER" in rec.hover_source
    np.testing.assert_allclose(rec.channels["pitch"].command, ch["pitch"].command, atol=1e-5)
    np.testing.assert_allclose(rec.channels["thrust"].command, ch["thrust"].command, rtol=1e-5)
    np.testing.assert_allclose(
        rec.channels["roll"].command_t - BOOT_US * 1e-6, ch["roll"].command_t, atol=1e-6
    )
    on_air = ch["thrust"].response_t[:, 0] >= 1.0
    np.testing.assert_allclose(
        rec.channels["thrust"].response, ch["thrust"].response[on_air], atol=1e-4
    )
    np.testing.assert_allclose(rec.channels["yaw"].response, ch["yaw"].response[on_air], atol=1e-5)


def test_cli_calibrates_a_ulog_into_a_config_train_takes(px4_log, tmp_path, capsys):
    from agilepe.rl.config_train import load_config

    out, fig = tmp_path / "drone.yaml", tmp_path / "fit.png"
    argv = ["calibrate", str(px4_log), "--out", str(out), "--plot", str(fig), "--bootstrap", "4"]
    argv += ["--no-rate-limit"]
    assert main([*argv, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    true = SETS["slow"]
    sim = result["simulator"]
    assert sim["thrust"]["gain"] == pytest.approx(true.thrust_gain, rel=0.05)
    assert result["hover_thrust"]["value"] == pytest.approx(0.40 / true.thrust_gain, rel=0.05)
    assert sim["yaw"]["time_constant"] == pytest.approx(true.smoothing[3], rel=0.05)
    assert fig.stat().st_size > 10_000
    # The file is a config every command takes: train (on its preset), fly, `agilepe config`.
    cfg = load_config("quick", str(out)).env.sim
    assert cfg.actuator.rate_gain == pytest.approx(true.rate_gain, rel=0.05)
    assert cfg.actuator.thrust_delay == pytest.approx(true.thrust_delay, abs=1.6e-3)
    assert cfg.actuator.rate_accel_limit == (0.0, 0.0, 0.0)
    assert load_yaml(SimConfig, out, SECTIONS["sim"]).actuator == cfg.actuator
    assert main(["config", str(out)]) == 0
    assert "valid train config" in capsys.readouterr().out
    # No overwriting without --force.
    assert main(argv) == 2
    assert "pass --force" in capsys.readouterr().err


def write_flight_log(log: S.SyntheticLog, path, pose_noise: float) -> None:
    """The synthetic flight as `agilepe deploy` logs it (see `synthetic.mocap_ticks`)."""
    from agilepe.deploy.flightlog import FlightLog

    out = FlightLog(path, {"role": "pursuer"})
    for tick in S.mocap_ticks(log, hover=0.45, pose_noise=pose_noise):
        out.write_tick(tick)
    out.close()


def test_mcap_flight_log_is_calibrated_from_mocap_poses(tmp_path):
    from agilepe.calibrate.commands import read_recording

    path = tmp_path / "flight.mcap"
    write_flight_log(flight("paper"), path, pose_noise=1e-4)
    rec = read_recording(path)
    assert rec.channels["roll"].kind == "mean" and rec.hover_thrust == pytest.approx(0.45)
    assert any("62.5 Hz frame lattice" in n for n in rec.notes)
    cal = calibrate(rec, flight("paper").cfg.sub_dt, LINEAR)
    true = SETS["paper"]
    # A thrust from twice-differenced 0.1 mm pose noise pins λ only to a few ms at 62.5 Hz:
    # there the check is that the truth lies within the reported uncertainty.
    thrust = cal.shared["thrust"]
    assert abs(thrust.time_constant - true.smoothing[0]) < 3 * thrust.time_constant_std
    lam_thrust = thrust.time_constant
    check_recovery(
        cal, replace(true, smoothing=(lam_thrust, *true.smoothing[1:])), flight("paper").cfg
    )
    assert cal.hover_thrust[0] == pytest.approx(0.45 / true.thrust_gain, rel=0.05)


def test_noisy_mocap_poses_widen_the_thrust_stencil(tmp_path, capsys):
    from agilepe.calibrate.mcap import read_mcap

    path = tmp_path / "noisy.mcap"
    write_flight_log(flight("paper"), path, pose_noise=1e-3)  # 1 mm, a real mocap's noise
    true, sub = SETS["paper"], flight("paper").cfg.sub_dt
    # Neighbouring poses: the second difference is nearly all noise, and the fit refuses it.
    with pytest.raises(CalibrationError, match="thrust: poor fit"):
        calibrate(read_mcap(path, stride=1), sub, LINEAR)
    rec = read_mcap(path)
    assert any("5 poses apart" in n for n in rec.notes)
    thrust = calibrate(rec, sub, LINEAR).shared["thrust"]
    assert thrust.gain == pytest.approx(true.thrust_gain, rel=0.02)
    # A wider average resolves delay and λ less apart; where the response starts rising on
    # average (delay + λ) stays within two sub-steps of the truth.
    centroid = thrust.delay + thrust.time_constant
    assert centroid == pytest.approx(true.thrust_delay + true.smoothing[0], abs=2 * sub)
    out = tmp_path / "x.yaml"
    args = ["calibrate", str(path), "--out", str(out), "--bootstrap", "2", "--thrust-stride"]
    assert main([*args, "1"]) == 2 and "thrust: poor fit" in capsys.readouterr().err
    with pytest.raises(SystemExit) as bad:
        main([*args, "0"])
    assert bad.value.code == 2 and "must be in [1, 64]" in capsys.readouterr().err


def _with(rec, name, **change):
    """`rec` with one channel's fields replaced."""
    ch = rec.channels[name]
    fields = dict(command_t=ch.command_t, command=ch.command, response_t=ch.response_t,
                  response=ch.response, kind=ch.kind) | change  # fmt: skip
    return replace(rec, channels={**rec.channels, name: Channel(name, **fields)})


def test_bad_logs_are_refused_with_a_reason(px4_log, tmp_path):
    dt = SimConfig().sub_dt
    partial = tmp_path / "partial.ulg"
    write_px4_log(flight("slow"), partial, 0.4, vehicle_acceleration=True)
    with pytest.raises(CalibrationError, match="missing topics: .*accelerometer"):
        read_ulog(partial)
    short = read_ulog(px4_log, start=15.0, end=19.0)  # 4 s of the 30 s flight
    with pytest.raises(CalibrationError, match="thrust: too short"):
        calibrate(short, dt, LINEAR)
    rec = read_ulog(px4_log)
    still = _with(rec, "roll", command=np.zeros_like(rec.channels["roll"].command))
    with pytest.raises(CalibrationError, match="roll: no excitation"):
        calibrate(still, dt, LINEAR)
    shuffled = np.random.default_rng(0).permutation(rec.channels["pitch"].response)
    with pytest.raises(CalibrationError, match="pitch: poor fit"):
        calibrate(_with(rec, "pitch", response=shuffled), dt, LINEAR)
    flipped = _with(rec, "yaw", response=-rec.channels["yaw"].response)
    with pytest.raises(CalibrationError, match="yaw: the response opposes the command"):
        calibrate(flipped, dt, LINEAR)


def test_cli_refuses_bad_logs_with_exit_2(px4_log, tmp_path, capsys):
    from agilepe.deploy.flightlog import FlightLog

    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a flight log at all")
    broken = tmp_path / "broken.ulg"
    broken.write_bytes(px4_log.read_bytes()[:3000])  # the header and a few messages
    idle = tmp_path / "idle.mcap"
    log = FlightLog(idle)
    for k in range(50):
        log.write_tick({"t": 1.0 + 0.016 * k, "phase": "takeoff", "sent": "position"})
    log.close()
    cases = [
        (tmp_path / "none.ulg", "no such log file"),
        (junk, "neither a PX4 ULog"),
        (broken, "too short"),  # cut off after a few samples
        (idle, "missing data: 0 policy ticks"),
    ]
    for path, message in cases:
        code = main(["calibrate", str(path), "--out", str(tmp_path / "x.yaml")])
        err = capsys.readouterr().err
        assert code == 2 and message in err and "Traceback" not in err, (path, err)
        assert not (tmp_path / "x.yaml").exists()
    code = main(["calibrate", str(px4_log), "--out", str(tmp_path / "x.txt")])
    assert code == 2 and "must end in one of .yaml" in capsys.readouterr().err


def test_mesh_vertex_finds_a_tilted_quadratic_minimum():
    """The bootstrap's mesh interpolation: the minimum of a quadratic whose valley runs
    diagonally (as λ and the limit trade) is found between the mesh points, cross term
    included; at the mesh's edge it stays on the mesh point."""
    from agilepe.calibrate.search import _vertex

    i, j = np.meshgrid(np.arange(7.0), np.arange(7.0), indexing="ij")
    x0, z0 = 3.3, 2.6
    r = (i - x0) ** 2 + 1.6 * (i - x0) * (j - z0) + (j - z0) ** 2 + 5.0
    k = np.unravel_index(np.argmin(r), r.shape)
    assert _vertex(r, *k) == pytest.approx((x0, z0), abs=1e-9)
    # Without the cross term (each axis on its own) the answer is measurably off.
    assert abs(k[0] + 0.5 * (r[k[0] - 1, k[1]] - r[k[0] + 1, k[1]]) / 2.0 - x0) > 0.1
    assert _vertex(r, 0, 3) == (0.0, 3.0)
