"""`agilepe.transfer.fly_ctbr`: open-loop CTBR flights of the MuJoCo plant, the log a
calibration against the plant fits."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from agilepe.transfer import fly_ctbr  # noqa: E402
from agilepe.transfer.params import PlantConfig, RateControlConfig  # noqa: E402

G = 9.81
DT = 0.016
QUIET = PlantConfig(rate_control=RateControlConfig(gyro_noise=0.0))


def held(seconds: float, thrust: float = G, rates=(0.0, 0.0, 0.0)) -> np.ndarray:
    """One CTBR command held for `seconds`, per control step."""
    return np.tile([thrust, *rates], (round(seconds / DT), 1))


def test_hover_keeps_rates_at_zero_and_thrust_at_g():
    cmd = held(0.5)
    t, rates, thrust = fly_ctbr(cmd, DT, seed=0)
    n = len(cmd) * 8  # 2 ms physics steps per 16 ms command
    assert t.shape == (n,) and rates.shape == (n, 3) and thrust.shape == (n,)
    np.testing.assert_allclose(np.diff(t), 0.002)
    assert t[0] == pytest.approx(0.002)  # one sample per physics step, at its end
    assert np.all(np.isfinite(rates)) and np.all(np.isfinite(thrust))
    # Gyro noise (2 mrad/s) moves the rates a little, never far.
    assert np.max(np.abs(rates)) < 0.02
    np.testing.assert_allclose(thrust, G, rtol=0.01)


def test_a_believed_hover_thrust_scales_the_delivered_thrust():
    """A sender that believes the nominal hover thrust flies a 20 % heavier body: the thrust it
    gets per unit mass is T · h_believed / h_true (what the calibration's gain then measures)."""
    from dataclasses import replace

    nominal = QUIET.airframe
    heavy = replace(QUIET, airframe=replace(nominal, body_mass=1.2 * nominal.body_mass))
    h_believed, h_true = nominal.hover_thrust(G), heavy.airframe.hover_thrust(G)
    cmd = held(0.5)
    _, _, exact = fly_ctbr(cmd, DT, cfg=heavy)
    _, _, believed = fly_ctbr(cmd, DT, cfg=heavy, hover_thrust=h_believed)
    np.testing.assert_allclose(exact[-50:], G, rtol=0.01)
    np.testing.assert_allclose(believed[-50:], G * h_believed / h_true, rtol=0.01)
    assert h_believed / h_true < 0.87  # the case is not trivially near 1


@pytest.mark.parametrize(
    ("axis", "size", "tol"),
    [(0, 1.0, 0.05), (1, -1.0, 0.05), (2, 0.5, 0.1)],
)
def test_a_rate_step_is_followed_with_its_sign_and_size(axis, size, tol):
    rates_cmd = np.zeros(3)
    rates_cmd[axis] = size
    cmd = np.concatenate([held(0.1), held(0.5, G, rates_cmd)])
    t, rates, thrust = fly_ctbr(cmd, DT, seed=1)
    assert np.all(np.isfinite(rates)) and np.all(np.isfinite(thrust))
    before = t < 0.1
    assert np.max(np.abs(rates[before])) < 0.02
    late = t > 0.45  # yaw, the torque-limited axis, takes the longest to settle
    np.testing.assert_allclose(rates[late, axis].mean(), size, rtol=tol)
    others = [k for k in range(3) if k != axis]
    assert np.max(np.abs(rates[:, others])) < 0.05 * abs(size) + 0.02
    # The mixer keeps the collective; while the rotors change speed the thrust runs a few %
    # high (they speed up twice as fast as they slow down), then settles back.
    np.testing.assert_allclose(thrust, G, rtol=0.06)
    np.testing.assert_allclose(thrust[late].mean(), G, rtol=0.01)


def test_the_link_latency_delays_the_response_to_the_next_physics_step():
    cmd = np.concatenate([held(0.032), held(0.2, 1.2 * G, (1.0, 0.0, -0.5))])
    _, r0, f0 = fly_ctbr(cmd, DT, cfg=QUIET, latency=False)
    _, r1, f1 = fly_ctbr(cmd, DT, cfg=QUIET)
    # 3 ms late: the setpoint reaches PX4 within the second physics step, which acts on it at
    # the third; without noise the hover before it is exact, so the flights are a shift apart.
    np.testing.assert_allclose(r1[2:], r0[:-2], atol=1e-9)
    np.testing.assert_allclose(f1[2:], f0[:-2], atol=1e-9)


def test_bad_commands_and_periods_are_refused():
    with pytest.raises(ValueError, match=r"\(K, 4\)"):
        fly_ctbr(np.zeros((5, 3)), DT)
    with pytest.raises(ValueError, match="NaN"):
        fly_ctbr(np.full((5, 4), np.nan), DT)
    with pytest.raises(ValueError, match="divide"):
        fly_ctbr(held(0.1), 0.005)


def test_importing_the_package_does_not_import_mujoco():
    code = "import sys, agilepe.transfer; assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_calibration_manoeuvre_flies_the_plant_through_the_runtime(tmp_path):
    """`fly_calibration`: the runtime's hold-and-excite backend on the plant, its MCAP log
    calibrated. The command link (3 ms) and the age of the pose a command was computed from
    add to the plant's own rate-loop delay (17.6 ms open loop), so the rate delay is longer."""
    from agilepe.calibrate.calibration import calibrate
    from agilepe.calibrate.commands import read_recording
    from agilepe.calibrate.fit import FitOptions
    from agilepe.deploy.flightlog import read_log
    from agilepe.sim.config import SimConfig
    from agilepe.transfer.ctbr import fly_calibration

    log = tmp_path / "plant.mcap"
    end = fly_calibration(log, 20.0, "calibration:yaw_hold=4,yaw_scale=0.5")
    assert end == {"phase": "landing", "events": []}
    ticks = [r for r in read_log(log)[0] if r["sent"] == "rates"]
    assert len(ticks) == round(20.0 / DT)
    pos = np.array([r["pos"] for r in ticks])
    assert np.abs(pos - (0.0, 0.0, 1.5)).max() < 0.5
    rec = read_recording(log)
    assert any("poses apart" in n and "1 pose" not in n for n in rec.notes)  # 1 mm mocap noise
    cal = calibrate(rec, SimConfig().sub_dt, FitOptions(bootstrap=2))
    plant_hover = PlantConfig().airframe.hover_thrust(G)
    assert cal.hover_thrust[0] == pytest.approx(plant_hover, rel=0.05)
    fits = cal.shared
    assert fits["thrust"].gain == pytest.approx(1.0, abs=0.08)
    assert 0.020 < fits["roll"].delay < 0.040
    assert all(0.85 < fits[c].gain < 1.1 for c in ("roll", "pitch"))
    # The plant's rates are torque-limited, yaw (the rotors' drag alone) far more than roll.
    assert all(fits[c].accel_limit > 0 for c in ("roll", "pitch", "yaw")), fits
    assert 2.0 < fits["yaw"].accel_limit < 0.5 * fits["roll"].accel_limit, fits
