"""Online training curriculum and a windowed plateau detector (pure Python, the outer loop).

    cur = Curriculum(cfg, nominal_fov_deg=env_cfg.fov_half_angle)
    for it in ...:
        values = cur.values()          # obs_half_angle (rad), randomization, opponent_speed, spawn_scale
        ...train one iteration with `values`...
        cur.update(frames, metric)     # metric: in-FOV rate (pursuer) or 1 − in-FOV (evader)

Every curriculum dimension interpolates linearly from its start value (progress 0) to its end
value (progress 1). Progress follows training frames ("schedule") or a performance gate
("gated", monotone). :class:`Plateau` tells when a warm-up or a league round stopped improving.
Both round-trip through JSON-able state dicts, so a resumed run continues exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from agilepe.config import ConfigError, Validated, bounded, choice

VALUE_KEYS = (
    "obs_half_angle",
    "randomization",
    "opponent_speed",
    "spawn_scale",
    "spawn_speed",
    "pinned_share",
)
"""Keys of :meth:`Curriculum.values`, in order."""


@dataclass(frozen=True)
class CurriculumConfig(Validated):
    """How curriculum progress advances, and each dimension's start and end value."""

    enabled: bool = True
    """Use the curriculum; when false every value sits at its end (progress 1) from the start."""
    mode: str = choice("schedule", "schedule", "gated")
    """How progress advances: with frames ("schedule") or by passed performance gates ("gated")."""
    anneal_frames: int = bounded(20_000_000, 1, 10**13)
    """Training frames over which "schedule" mode takes progress from 0 to 1."""
    gate_threshold: float = bounded(0.6, 0.0, 1.0)
    """Gating metric level every one of the last gate_window iterations must reach ("gated")."""
    gate_window: int = bounded(10, 1, 100_000)
    """Consecutive iterations at or above gate_threshold that pass the gate ("gated")."""
    gate_step: float = bounded(0.1, 0.0, 1.0, lo_open=True)
    """Progress added each time the gate is passed ("gated"); progress is clamped at 1."""
    fov_start_deg: float = bounded(180.0, 0.1, 180.0)
    """Observation cone half-angle (degrees) at progress 0; the end is the env's nominal FOV."""
    randomization_start: float = bounded(0.0, 0.0, 1.0)
    """Domain-randomization strength at progress 0."""
    randomization_end: float = bounded(1.0, 0.0, 1.0)
    """Domain-randomization strength at progress 1."""
    opponent_speed_start: float = bounded(0.5, 0.0, 10.0)
    """Scale of a scripted opponent's top speed at progress 0."""
    opponent_speed_end: float = bounded(1.0, 0.0, 10.0)
    """Scale of a scripted opponent's top speed at progress 1."""
    spawn_separation_start: float = bounded(0.5, 0.0, 10.0, lo_open=True)
    """Scale on the env's spawn_separation range at progress 0 (closer spawns: easier contact)."""
    spawn_separation_end: float = bounded(1.0, 0.0, 10.0, lo_open=True)
    """Scale on the env's spawn_separation range at progress 1."""
    spawn_speed_start: float = bounded(0.0, 0.0, 20.0)
    """Largest initial speed (m/s) of training episodes' drones at progress 0."""
    spawn_speed_end: float = bounded(0.0, 0.0, 20.0)
    """Largest initial speed (m/s) at progress 1 (and in league rounds): episodes that start
    in motion, toward walls too, teach braking from speeds the game itself rarely reaches."""
    pinned_share: float = bounded(0.0, 0.0, 1.0)
    """Share of training episodes (at every progress, league rounds too) that start with the
    pursuer pinned at a wall by a close evader (`env.arena.pinned_start`); 0: none."""


def _lerp(a: float, b: float, t: float) -> float:
    """a at t = 0, b at t = 1, linear between."""
    return a + (b - a) * t


class Curriculum:
    """Curriculum progress in [0, 1] and the runtime values it implies.

    "schedule": progress = min(frames / anneal_frames, 1), from the latest `update`.
    "gated": the gate is passed when the last `gate_window` metrics (consecutive updates that
    carried a metric) were all ≥ `gate_threshold`; progress then grows by `gate_step` (clamped
    at 1) and the window is cleared, so each further step must be earned at the new difficulty.
    A metric below the threshold, or not finite, clears the window. Progress never decreases.
    """

    def __init__(self, cfg: CurriculumConfig, nominal_fov_deg: float) -> None:
        """A curriculum at progress 0 ending at the env's nominal FOV half-angle (degrees)."""
        if isinstance(nominal_fov_deg, bool) or not isinstance(nominal_fov_deg, (int, float)):
            raise ConfigError(f"nominal_fov_deg must be a number, got {nominal_fov_deg!r}")
        if not (math.isfinite(nominal_fov_deg) and 0.0 < nominal_fov_deg <= 180.0):
            raise ConfigError(
                f"nominal_fov_deg = {nominal_fov_deg!r} is out of range: must be in (0, 180]"
            )
        self.cfg = cfg
        self.nominal_fov_deg = float(nominal_fov_deg)
        self.frames = 0
        self.gate_steps = 0
        self._schedule_progress = 0.0
        self._window: deque[float] = deque(maxlen=cfg.gate_window)

    @property
    def progress(self) -> float:
        """Current progress in [0, 1] (1 when the curriculum is disabled)."""
        if not self.cfg.enabled:
            return 1.0
        if self.cfg.mode == "schedule":
            return self._schedule_progress
        # Counting passed gates instead of summing steps keeps 10 × 0.1 exactly at 1.
        return min(1.0, self.gate_steps * self.cfg.gate_step)

    @property
    def window(self) -> tuple[float, ...]:
        """The gate's current run of passing metrics (oldest first)."""
        return tuple(self._window)

    def update(self, frames: int, metric: float | None = None) -> float:
        """Record the training frames so far and this iteration's gating metric; new progress."""
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"frames must be a non-negative integer, got {frames!r}")
        self.frames = frames
        cfg = self.cfg
        self._schedule_progress = min(1.0, frames / cfg.anneal_frames)
        if cfg.mode == "gated" and metric is not None and self.progress < 1.0:
            m = float(metric)
            if math.isfinite(m) and m >= cfg.gate_threshold:
                self._window.append(m)
                if len(self._window) == cfg.gate_window:
                    self.gate_steps += 1
                    self._window.clear()
            else:
                self._window.clear()
        return self.progress

    def values(self) -> dict[str, float]:
        """Runtime values at the current progress: obs_half_angle in radians, the rest scales."""
        return self.values_at(self.progress)

    def values_at(self, p: float) -> dict[str, float]:
        """Runtime values at progress `p` ∈ [0, 1]."""
        cfg = self.cfg
        fov_deg = _lerp(cfg.fov_start_deg, self.nominal_fov_deg, p)
        return {
            "obs_half_angle": math.radians(fov_deg),
            "randomization": _lerp(cfg.randomization_start, cfg.randomization_end, p),
            "opponent_speed": _lerp(cfg.opponent_speed_start, cfg.opponent_speed_end, p),
            "spawn_scale": _lerp(cfg.spawn_separation_start, cfg.spawn_separation_end, p),
            "spawn_speed": _lerp(cfg.spawn_speed_start, cfg.spawn_speed_end, p),
            "pinned_share": cfg.pinned_share,
        }

    def state_dict(self) -> dict[str, Any]:
        """JSON-able state (frames, passed gates, the gate's window) for checkpoints."""
        return {
            "mode": self.cfg.mode,
            "progress": self.progress,
            "frames": self.frames,
            "gate_steps": self.gate_steps,
            "window": list(self._window),
        }

    @classmethod
    def from_state_dict(
        cls, cfg: CurriculumConfig, nominal_fov_deg: float, state: dict[str, Any]
    ) -> Curriculum:
        """A curriculum that continues exactly where the one that wrote `state` stopped."""
        missing = sorted({"frames", "gate_steps", "window"} - set(state))
        if missing:
            raise ValueError(f"curriculum state lacks {', '.join(missing)}")
        cur = cls(cfg, nominal_fov_deg)
        frames, gate_steps = state["frames"], state["gate_steps"]
        if not isinstance(frames, int) or frames < 0:
            raise ValueError(f"curriculum state frames must be a non-negative integer: {frames!r}")
        if not isinstance(gate_steps, int) or gate_steps < 0:
            raise ValueError(f"curriculum state gate_steps must be >= 0: {gate_steps!r}")
        cur.frames = frames
        cur.gate_steps = gate_steps
        cur._schedule_progress = min(1.0, frames / cfg.anneal_frames)
        # A window longer than a changed gate_window keeps its newest entries (deque maxlen).
        cur._window.extend(float(x) for x in state["window"])
        return cur


class Plateau:
    """Windowed plateau detector for a metric where higher is better.

    With n values seen, `update` returns True exactly when
    n ≥ max(min_iterations, 2·window) and mean(last window values) − mean(the window values
    before those) < tolerance, i.e. the metric improved by less than `tolerance` over one window
    (a drop counts as a plateau too). Non-finite values are ignored (not counted; False).
    For a loss, pass its negative.
    """

    def __init__(self, window: int = 20, tolerance: float = 0.01, min_iterations: int = 40) -> None:
        """A detector comparing consecutive `window`-long means, silent for `min_iterations`."""
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ConfigError(f"window = {window!r} must be an integer >= 1")
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)):
            raise ConfigError(f"tolerance must be a number, got {tolerance!r}")
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ConfigError(f"tolerance = {tolerance!r} must be finite and >= 0")
        if isinstance(min_iterations, bool) or not isinstance(min_iterations, int):
            raise ConfigError(f"min_iterations must be an integer, got {min_iterations!r}")
        if min_iterations < 0:
            raise ConfigError(f"min_iterations = {min_iterations!r} must be >= 0")
        self.window = window
        self.tolerance = float(tolerance)
        self.min_iterations = min_iterations
        self.count = 0
        self._values: deque[float] = deque(maxlen=2 * window)

    def update(self, value: float) -> bool:
        """Record one value; True when the metric has stopped improving (rule in the class doc)."""
        v = float(value)
        if not math.isfinite(v):
            return False
        self._values.append(v)
        self.count += 1
        return self.plateaued

    @property
    def plateaued(self) -> bool:
        """The rule of the class docstring on the values seen so far."""
        w = self.window
        if self.count < max(self.min_iterations, 2 * w) or len(self._values) < 2 * w:
            return False
        vals = list(self._values)
        before = sum(vals[:w]) / w
        recent = sum(vals[w:]) / w
        return recent - before < self.tolerance

    def reset(self) -> None:
        """Forget every value (a new round starts from scratch)."""
        self.count = 0
        self._values.clear()

    def state_dict(self) -> dict[str, Any]:
        """JSON-able state: the settings, values seen, and the last 2·window values."""
        return {
            "window": self.window,
            "tolerance": self.tolerance,
            "min_iterations": self.min_iterations,
            "count": self.count,
            "values": list(self._values),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Plateau:
        """A detector that continues exactly where the one that wrote `state` stopped."""
        p = cls(state["window"], state["tolerance"], state["min_iterations"])
        p.count = int(state["count"])
        p._values.extend(float(x) for x in state["values"])
        return p
