"""What a calibration fits: per channel, a command time series and the measured response.

Every reader (PX4 ULog, the project's MCAP log, a synthetic or plant log) produces the same
`Recording`: channels in the simulator's units and frames (thrust in m/s² along body +z,
body rates in rad/s, FLU), each with its own timestamps, so the fitter never knows where
the data came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CHANNELS = ("thrust", "roll", "pitch", "yaw")
RATES = CHANNELS[1:]
"""The body-rate channels (the simulator gives them one delay, and may limit their slope)."""
"""The actuator model's channels, in the simulator's order [T, ωx, ωy, ωz]."""
UNITS = {"thrust": "m/s²", "roll": "rad/s", "pitch": "rad/s", "yaw": "rad/s"}

KINDS = ("point", "mean", "second_difference")
"""How a response sample relates to the modelled response r(t):

- point: r at one time (a gyro or accelerometer sample); times (N, 1);
- mean: the mean of r over [a, b] (a rate from two attitudes); times (N, 2);
- second_difference: the second divided difference of r's double integral over a < m < b
  (an acceleration from three positions); times (N, 3).
"""


class CalibrationError(ValueError):
    """A log cannot be calibrated from (missing data, too short, no excitation, poor fit)."""


@dataclass(frozen=True)
class Channel:
    """One channel's logged command and measured response, simulator units and frames."""

    name: str
    """One of `CHANNELS`."""
    command_t: np.ndarray
    """Times (K,) in s at which each command took effect (it holds until the next)."""
    command: np.ndarray
    """Commanded values (K,)."""
    response_t: np.ndarray
    """Times (N, 1 | 2 | 3) in s of each response sample, as `kind` says."""
    response: np.ndarray
    """Measured response (N,)."""
    kind: str = "point"
    """How a response sample is taken (`KINDS`)."""

    def __post_init__(self) -> None:
        ct, c = np.asarray(self.command_t, float), np.asarray(self.command, float)
        rt, r = np.asarray(self.response_t, float), np.asarray(self.response, float)
        if rt.ndim == 1:
            rt = rt[:, None]
        width = {"point": 1, "mean": 2, "second_difference": 3}.get(self.kind)
        if width is None:
            raise ValueError(f"kind {self.kind!r} must be one of {', '.join(KINDS)}")
        if ct.shape != c.shape or ct.ndim != 1 or rt.shape != (len(r), width):
            raise ValueError(f"{self.name}: inconsistent shapes {ct.shape} {c.shape} {rt.shape}")
        # Sorted by time and finite: readers drop what is not, the fitter relies on it.
        ok = np.isfinite(ct) & np.isfinite(c)
        order = np.argsort(ct[ok], kind="stable")
        ct, c = ct[ok][order], c[ok][order]
        ok = np.all(np.isfinite(rt), axis=1) & np.isfinite(r)
        order = np.argsort(rt[ok, 0], kind="stable")
        rt, r = rt[ok][order], r[ok][order]
        for k, v in (("command_t", ct), ("command", c), ("response_t", rt), ("response", r)):
            object.__setattr__(self, k, v)

    @property
    def unit(self) -> str:
        """The channel's unit."""
        return UNITS.get(self.name, "")


@dataclass(frozen=True)
class Recording:
    """A calibration log: its channels and what the reader learnt about the vehicle."""

    source: str
    """Where it came from, e.g. "PX4 ULog flight.ulg"."""
    channels: dict[str, Channel]
    """The channels present, by name."""
    hover_thrust: float | None = None
    """The hover thrust (PX4 normalized) the thrust commands were converted with, if any."""
    hover_source: str = ""
    """Where `hover_thrust` came from (a log parameter, the user, the flight's own map)."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """What the reader chose or assumed (topic used, segments dropped), for the report."""


def from_arrays(
    source: str,
    command_t: np.ndarray,
    commands: np.ndarray,
    response_t: np.ndarray,
    rates: np.ndarray,
    thrust: np.ndarray,
    hover_thrust: float | None = None,
    hover_source: str = "",
) -> Recording:
    """A recording from plain arrays, in the simulator's units and frames: commands (K, 4)
    [T m/s², ωx, ωy, ωz rad/s FLU] at `command_t` (K,), measured body rates (N, 3) and specific
    force along body z (N,) at `response_t` (N,). Any plant or logger can be calibrated so."""
    commands, rates = np.asarray(commands, float), np.asarray(rates, float)
    channels = {"thrust": Channel("thrust", command_t, commands[:, 0], response_t, thrust)}
    for i, name in enumerate(CHANNELS[1:]):
        channels[name] = Channel(name, command_t, commands[:, 1 + i], response_t, rates[:, i])
    return Recording(source, channels, hover_thrust, hover_source)
