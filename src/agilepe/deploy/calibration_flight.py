"""The calibration manoeuvre as a runtime backend: `agilepe deploy --policy calibration`.

It holds the start pose (the `hover` script on the runtime's own observation, position and
heading feedback) and adds the calibration excitation (`agilepe.sim.maneuvers.excitation`) on
top: rate doublets per axis and thrust steps around hover. The runtime then flies it like any
policy, through its safety layer (geofence, tilt, mocap and link checks, the operator's
keys), and its MCAP log is what `agilepe calibrate LOG` reads: the commands sent against the
mocap poses. Why the hold: open-loop doublets come back level but thrust steps and small
asymmetries add up, and a vehicle left alone for a minute drifts into a wall. The fit does not
care that part of each command is feedback, since it models command → response.

It flies one vehicle: `solo`, so the runtime reads the first body of `mocap.bodies` for every
agent of the observation, and no opponent has to be in the air.

    agilepe deploy --policy calibration --set duration=60 --set log=cal.mcap
    agilepe deploy --policy calibration:scale=0.5,yaw_hold=4,yaw_scale=0.5 ...
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.config import ConfigError
from agilepe.deploy.scripted import ScriptedRuntimePolicy
from agilepe.env import EnvConfig
from agilepe.sim.commands import ctbr_to_action
from agilepe.sim.maneuvers import excitation

PREFIX = "calibration"
"""The policy spec's name."""
OPTIONS = {
    "seed": (int, 0, 2**31 - 1),
    "scale": (float, 0.0, 1.0),
    "yaw_hold": (int, 1, 16),
    "yaw_scale": (float, 0.0, 1.0),
}
"""Spec options: type and the closed range each may take (`scale` and `yaw_scale` > 0)."""
_to_action = jax.jit(ctbr_to_action, static_argnums=2)
"""The one CTBR → action map, compiled: eager it costs 0.18 ms of every 16 ms tick, 0.04 ms so."""
LENGTH = 600.0
"""Seconds of excitation generated; a longer flight repeats it."""


def parse_spec(spec: str) -> dict:
    """The options of `calibration[:KEY=VALUE,…]` (ConfigError naming a bad one)."""
    name, _, rest = spec.partition(":")
    if name != PREFIX:
        raise ConfigError(f"{spec!r} is not a calibration spec (calibration[:KEY=VALUE,...])")
    out = {"seed": 0, "scale": 1.0, "yaw_hold": 1, "yaw_scale": 1.0}
    for item in filter(None, rest.split(",")):
        key, eq, text = item.partition("=")
        if key not in OPTIONS or not eq:
            raise ConfigError(
                f"{spec}: {item!r} is not an option KEY=VALUE (options: {', '.join(OPTIONS)})"
            )
        kind, lo, hi = OPTIONS[key]
        try:
            value = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise ConfigError(f"{spec}: {key} = {text!r} is not {what}") from None
        positive = kind is float and value <= 0.0
        if not lo <= value <= hi or positive:
            rng = f"({lo:g}, {hi:g}]" if kind is float else f"{lo}..{hi}"
            raise ConfigError(f"{spec}: {key} = {text} is outside {rng}")
        out[key] = value
    return out


def deviations(duration: float, control_dt: float, gravity: float, opts: dict) -> np.ndarray:
    """The excitation (K, 4) as offsets from hover [ΔT m/s², ωx, ωy, ωz rad/s], × `scale`."""
    o = opts
    cmd = excitation(duration, control_dt, o["seed"], gravity, o["yaw_hold"], o["yaw_scale"])
    cmd[:, 0] -= gravity
    return cmd * o["scale"]


class CalibrationPolicy:
    """The hold-and-excite backend, behind the runtime's policy interface."""

    solo = True
    """One vehicle: the runtime gives every agent of the observation its own pose."""

    def __init__(self, spec: str = PREFIX, env_cfg: EnvConfig | None = None):
        self.options = parse_spec(spec)
        self.hold = ScriptedRuntimePolicy("scripted:hover", env_cfg, seed=self.options["seed"])
        hold_info = self.hold.info
        self.info = replace(hold_info, role=PREFIX, agent_index=0, source_run=spec)
        s = hold_info.env_config.sim
        self._sim = s
        self.offsets = deviations(LENGTH, s.control_dt, s.gravity, self.options)
        self._lo = np.array([s.thrust_min, *(-np.asarray(s.rate_max))], np.float32)
        self._hi = np.array([s.thrust_max, *s.rate_max], np.float32)
        self.tick = 0

    def reset(self) -> None:
        """Start the excitation over (the runtime calls this at the handover)."""
        self.hold.reset()
        self.tick = 0

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(action (4,), ctbr (4,)): the hold's command plus this tick's excitation, clipped to
        the command limits (the action maps to the same command)."""
        _, ctbr = self.hold(obs)
        cmd = np.clip(ctbr + self.offsets[self.tick % len(self.offsets)], self._lo, self._hi)
        self.tick += 1
        action = _to_action(jnp.float32(cmd[0]), jnp.asarray(cmd[1:]), self._sim)
        return np.asarray(action, np.float32), cmd.astype(np.float32)
