"""Mocap stream format, state estimation from poses, and the optional motioncapture source."""

import math
import socket
import time

import numpy as np
import pytest

from agilepe.deploy.estimate import BodyEstimator, Estimator
from agilepe.deploy.mocap import PACKET_SIZE, Sample, UdpMocap, UdpMocapSender, pack, unpack


def sample(t, pos, quat=(1.0, 0.0, 0.0, 0.0), seq=None, body=1):
    seq = int(round(t * 1000)) if seq is None else seq
    return Sample(body, seq, t, np.asarray(pos, float), np.asarray(quat, float), True, t)


def test_packet_round_trip_and_junk():
    data = pack(7, 42, 12.5, [1.0, -2.0, 0.5], [0.0, 1.0, 0.0, 0.0])
    assert len(data) == PACKET_SIZE == 56
    s = unpack(data, received=13.0)
    assert (s.body, s.seq, s.t, s.tracked, s.received) == (7, 42, 12.5, True, 13.0)
    assert np.allclose(s.pos, [1.0, -2.0, 0.5]) and np.allclose(s.quat, [0, 1, 0, 0])
    assert unpack(b"x" * 56, 0.0) is None and unpack(data[:-1], 0.0) is None


def test_udp_stream_on_loopback():
    rx = UdpMocap(port=0)
    tx = UdpMocapSender(rx.address)
    for k in range(5):
        tx.send(2, float(k), [k, 0, 1], [1, 0, 0, 0])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"garbage", rx.address)
    time.sleep(0.05)
    got = rx.poll()
    assert [g.seq for g in got] == [1, 2, 3, 4, 5] and rx.malformed == 1
    rx.close()
    tx.close()


def test_velocity_of_a_known_trajectory():
    """Constant velocity is exact; on a circle the fit lags by half its window."""
    est = BodyEstimator(window=5)
    v = np.array([1.0, -0.5, 0.2])
    for k in range(10):
        est.add(sample(k / 120, v * k / 120))
    e = est.estimate(10 / 120)
    assert np.allclose(e.vel, v, atol=1e-9) and e.samples == 5
    est = BodyEstimator(window=5)
    w, r = 2.0, 1.0  # 2 rad/s on a 1 m circle: 2 m/s
    for k in range(60):
        t = k / 120
        est.add(sample(t, [r * math.cos(w * t), r * math.sin(w * t), 1.0]))
    e = est.estimate(t)
    lag = 2 / 120  # the middle of a 5-sample window
    want = r * w * np.array([-math.sin(w * (t - lag)), math.cos(w * (t - lag)), 0.0])
    assert np.linalg.norm(e.vel - want) < 0.01


def test_rejections_and_quaternion_sign():
    est = BodyEstimator()
    q = np.array([math.cos(1.5), 0.0, 0.0, math.sin(1.5)])
    assert est.add(sample(0.00, [0, 0, 1], q))
    assert not est.add(sample(0.00, [0, 0, 1], q))  # duplicate
    assert est.add(sample(0.01, [0, 0, 1], -q))  # the same rotation, flipped sign
    assert np.allclose(est.estimate(0.01).quat, q)  # kept continuous
    assert not est.add(sample(0.005, [0, 0, 1], q, seq=1))  # late: older than the newest
    assert not est.add(sample(0.02, [np.nan, 0, 1], q))
    assert not est.add(Sample(1, 99, 0.03, np.zeros(3), q, False, 0.03))  # untracked
    assert est.rejected == {"duplicate": 1, "late": 1, "non_finite": 1, "untracked": 1}
    e = est.estimate(0.5)
    assert math.isclose(e.age, 0.49)


def test_gap_restarts_the_velocity_fit():
    est = BodyEstimator(window=5, max_gap=0.1)
    for k in range(5):
        est.add(sample(k / 100, [k / 100, 0, 0]))
    est.add(sample(1.0, [5.0, 0, 0]))  # after a 1 s dropout: no velocity across the gap
    e = est.estimate(1.0)
    assert e.samples == 1 and np.array_equal(e.vel, np.zeros(3))


def test_estimator_routes_bodies():
    est = Estimator([1, 2])
    est.add([sample(0.0, [0, 0, 0], body=1), sample(0.0, [1, 0, 0], body=3)])
    assert est.unknown == 1 and est.estimate(2, 0.0) is None
    assert est.estimate(1, 0.0) is not None


def test_motioncapture_is_an_optional_extra():
    pytest.importorskip("agilepe.deploy.mocap")
    try:
        import motioncapture  # noqa: F401

        pytest.skip("motioncapture is installed here; its servers are not")
    except ImportError:
        pass
    from agilepe.deploy.mocap import MotionCaptureSource

    with pytest.raises(RuntimeError, match=r"agilepe\[mocap\]"):
        MotionCaptureSource("vicon", "localhost", {"pursuer": 1})
