"""State estimates from timestamped mocap poses: position, attitude, velocity, staleness.

Per body: samples arrive (in order or not, sometimes twice, sometimes not at all); the
estimator keeps the newest few accepted ones. Velocity is the least-squares slope of position
over the last `window` samples (by their sample times): with 120 Hz mocap and the default 5
samples it averages over 33 ms, i.e. it lags the true velocity by about 17 ms, and smooths
millimetre noise into centimetres per second. The attitude is the newest sample's, its sign
kept continuous (the policy sees the quaternion itself).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from agilepe.deploy.frames import canonical
from agilepe.deploy.mocap import Sample


@dataclass(frozen=True)
class Estimate:
    """One body's state at the time of asking."""

    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    t: float
    """Sample time of the newest pose used (s, the source's clock)."""
    age: float
    """Local time since that pose arrived (s)."""
    samples: int
    """Poses the velocity was fitted to (1: velocity unknown, reported as 0)."""


class BodyEstimator:
    """Estimates of one rigid body from its stream of samples."""

    def __init__(self, window: int = 5, max_gap: float = 0.1):
        if window < 2:
            raise ValueError(f"window = {window} must be >= 2 (a velocity needs two poses)")
        self.window = window
        self.max_gap = max_gap
        """A gap between samples longer than this (s) restarts the velocity fit."""
        self._buf: deque[Sample] = deque(maxlen=window)
        self._quat: np.ndarray | None = None
        self.rejected = {"duplicate": 0, "late": 0, "non_finite": 0, "untracked": 0}

    def add(self, s: Sample) -> bool:
        """Take a sample; returns whether it was accepted (and why not is counted)."""
        if not s.tracked:
            self.rejected["untracked"] += 1
            return False
        q_norm = float(np.linalg.norm(s.quat))
        if not (np.all(np.isfinite(s.pos)) and np.all(np.isfinite(s.quat)) and q_norm > 0.5):
            self.rejected["non_finite"] += 1
            return False
        if self._buf:
            last = self._buf[-1]
            if s.seq == last.seq or s.t == last.t:
                self.rejected["duplicate"] += 1
                return False
            if s.seq < last.seq or s.t < last.t:
                self.rejected["late"] += 1  # older than what we hold: no use any more
                return False
            if s.t - last.t > self.max_gap:
                self._buf.clear()
        q = canonical(s.quat / q_norm, self._quat)
        self._quat = q
        self._buf.append(Sample(s.body, s.seq, s.t, s.pos, q, True, s.received))
        return True

    def estimate(self, now: float) -> Estimate | None:
        """The estimate at local time `now`, or None before the first accepted pose."""
        if not self._buf:
            return None
        last = self._buf[-1]
        n = len(self._buf)
        vel = np.zeros(3)
        if n >= 2:
            t = np.array([s.t for s in self._buf])
            p = np.stack([s.pos for s in self._buf])
            dt = t - t.mean()
            vel = (dt[:, None] * (p - p.mean(0))).sum(0) / np.sum(dt * dt)
        return Estimate(last.pos, last.quat, vel, last.t, now - last.received, n)


class Estimator:
    """Estimators of every body the runtime tracks, fed from a mocap source's samples."""

    def __init__(self, bodies: list[int], window: int = 5, max_gap: float = 0.1):
        self.bodies = {b: BodyEstimator(window, max_gap) for b in bodies}
        self.unknown = 0

    def add(self, samples: list[Sample]) -> None:
        """Take a batch of samples (bodies not tracked here are counted and dropped)."""
        for s in samples:
            est = self.bodies.get(s.body)
            if est is None:
                self.unknown += 1
            else:
                est.add(s)

    def estimate(self, body: int, now: float) -> Estimate | None:
        """The current estimate of `body` (None before its first pose)."""
        return self.bodies[body].estimate(now)

    def rejected(self) -> dict[str, int]:
        """Rejected samples by reason, summed over bodies."""
        out: dict[str, int] = {}
        for est in self.bodies.values():
            for k, v in est.rejected.items():
                out[k] = out.get(k, 0) + v
        return out
