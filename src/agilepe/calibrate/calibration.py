"""A whole calibration: every channel fitted, the hover thrust, and the simulator config.

Two fits per log. Each channel on its own (its delay, λ and gain: what the vehicle does), and
the one the simulator can fly: it has one body-rate delay for the three axes, so the rates
are fitted again with a shared delay (each axis its own λ and gain). The config takes the
second; the report shows both, so a roll/yaw delay mismatch is visible, never averaged away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from agilepe.calibrate.fit import ChannelFit, FitOptions, check_channels, fit_channel, fit_group
from agilepe.calibrate.series import CHANNELS, RATES, CalibrationError, Recording
from agilepe.config import SECTIONS, ConfigError, from_dict, read_yaml, section_data, to_dict
from agilepe.sim.config import SimConfig


@dataclass(frozen=True)
class Calibration:
    """The fitted actuator model of one log."""

    source: str
    sub_dt: float
    """The simulator sub-step the delays are whole multiples of (s)."""
    free: dict[str, ChannelFit]
    """Each channel fitted on its own."""
    shared: dict[str, ChannelFit]
    """As the simulator flies it: thrust, and the rates with one shared delay."""
    hover_reference: float | None
    """Hover thrust the thrust commands were converted with (None: they were in m/s²)."""
    hover_source: str
    notes: tuple[str, ...]

    @property
    def hover_thrust(self) -> tuple[float, float] | None:
        """The vehicle's hover thrust (PX4 normalized) and its std, from the thrust gain."""
        if self.hover_reference is None:
            return None
        g = self.shared["thrust"]
        h = self.hover_reference / g.gain
        return h, self.hover_reference * g.gain_std / g.gain**2

    @property
    def thrust_gain(self) -> float:
        """The config's thrust gain: relative to the reference hover thrust, or 1 when there was
        none (the deployment is then to use the fitted hover thrust)."""
        return 1.0 if self.hover_source == "none" else self.shared["thrust"].gain

    def actuator(self) -> dict:
        """The simulator's actuator fields this calibration sets."""
        s = self.shared
        return {
            "thrust_delay": round(s["thrust"].delay, 6),
            "rate_delay": round(s["roll"].delay, 6),
            "channel_smoothing": [round(s[c].time_constant, 6) for c in CHANNELS],
            "thrust_gain": round(self.thrust_gain, 4),
            "rate_gain": [round(s[c].gain, 4) for c in RATES],
            "rate_accel_limit": [round(s[c].accel_limit, 3) for c in RATES],
        }

    def config_data(self) -> dict:
        """The YAML mapping written: the simulator's section as `agilepe train --config` nests it."""
        return {"env": {"sim": {"actuator": self.actuator()}}}

    def sim_config(self, base: SimConfig | None = None) -> SimConfig:
        """`base` with the calibrated actuator, validated like every config."""
        data = to_dict(base or SimConfig())
        data["actuator"].update(self.actuator())
        try:
            cfg = from_dict(SimConfig, data)
        except ConfigError as e:
            raise CalibrationError(
                f"the fitted values are outside the simulator's ranges: {e}"
            ) from None
        return cfg

    def as_dict(self) -> dict:
        """Every figure, JSON-ready."""
        h = self.hover_thrust
        return {
            "source": self.source,
            "sub_dt": self.sub_dt,
            "channels": {k: v.as_dict() for k, v in self.free.items()},
            "simulator": {k: v.as_dict() for k, v in self.shared.items()},
            "hover_thrust": None if h is None else {"value": h[0], "std": _num(h[1])},
            "hover_reference": self.hover_reference,
            "hover_source": self.hover_source,
            "config": self.config_data(),
            "notes": list(self.notes),
        }


def _num(x: float) -> float | None:
    return None if math.isnan(x) else x


def calibrate(rec: Recording, sub_dt: float, opts: FitOptions | None = None) -> Calibration:
    """Fit every channel of `rec` on a grid of `sub_dt` sub-steps."""
    opts = opts or FitOptions()
    missing = [c for c in CHANNELS if c not in rec.channels]
    if missing:
        raise CalibrationError(f"{rec.source}: missing channels: {', '.join(missing)}")
    ch = rec.channels
    check_channels([ch[c] for c in CHANNELS], sub_dt, opts)
    thrust = fit_channel(ch["thrust"], sub_dt, opts)
    rates = fit_group([ch[c] for c in RATES], sub_dt, opts)
    free = {"thrust": thrust, **dict(zip(RATES, rates.free))}
    shared = {"thrust": thrust, **dict(zip(RATES, rates.shared))}
    notes = list(rec.notes)
    spread = [free[c].delay for c in RATES]
    if max(spread) - min(spread) > 2 * sub_dt:
        notes.append(
            "the axes' own delays differ by more than 2 sub-steps "
            f"({', '.join(f'{x * 1e3:.1f}' for x in spread)} ms): the simulator's one rate "
            f"delay ({shared['roll'].delay * 1e3:.1f} ms) is their joint best"
        )
    return Calibration(
        source=rec.source,
        sub_dt=sub_dt,
        free=free,
        shared=shared,
        hover_reference=rec.hover_thrust,
        hover_source=rec.hover_source,
        notes=tuple(notes),
    )


def _pm(value: float, std: float, scale: float, fmt: str) -> str:
    s = "?" if math.isnan(std) else format(std * scale, fmt)
    return f"{format(value * scale, fmt)} ± {s}"


def _limit(f: ChannelFit) -> str:
    """A channel's slew limit and its std, or why there is none."""
    if f.accel_limit > 0:
        return _pm(f.accel_limit, f.accel_limit_std, 1, ".1f")
    return "none" if not math.isnan(f.limit_gain) else "–"


def report(cal: Calibration) -> list[str]:
    """The calibration as text lines: a table per fit, the hover thrust, notes."""
    lines = [f"actuator model fitted to {cal.source} (sub-step {cal.sub_dt * 1e3:g} ms)"]
    boot = cal.shared["thrust"].bootstrap
    lines.append(f"± : standard deviation over {boot} block-bootstrap refits")
    head = (
        f"{'channel':8s} {'delay (ms)':>13s} {'λ (ms)':>13s} {'gain':>15s} "
        f"{'limit (/s)':>13s} {'RMS residual':>16s} {'R²':>5s}"
    )
    for title, fits in (
        ("each channel on its own", cal.free),
        ("as the simulator flies it (one rate delay)", cal.shared),
    ):
        lines += ["", title, head]
        for c in CHANNELS:
            f = fits[c]
            lines.append(
                f"{c:8s} {_pm(f.delay, f.delay_std, 1e3, '.1f'):>13s} "
                f"{_pm(f.time_constant, f.time_constant_std, 1e3, '.2f'):>13s} "
                f"{_pm(f.gain, f.gain_std, 1, '.3f'):>15s} "
                f"{_limit(f):>13s} "
                f"{f.rms_residual:>9.3g} {f.unit:6s} {f.r2:>5.2f}"
            )
    h = cal.hover_thrust
    if h is not None:
        ref = (
            ""
            if cal.hover_source == "none"
            else f"; commands converted with {cal.hover_reference:.3f} from {cal.hover_source}"
        )
        lines += ["", f"hover thrust {_pm(h[0], h[1], 1, '.4f')} (PX4 normalized{ref})"]
    lim = [c for c in RATES if cal.shared[c].accel_limit > 0]
    if lim:
        lines += [
            "",
            "limit: the largest change of the smoothed rate per second (rad/s², before the "
            "gain), kept where it lowers the residual by 5 % or more ("
            + ", ".join(f"{c} {cal.free[c].limit_gain:.0%}" for c in RATES)
            + "); the config's rate_accel_limit",
        ]
    lines += [f"note: {n}" for n in cal.notes]
    return lines


def write_config(cal: Calibration, path: str | Path, base: SimConfig | None = None) -> SimConfig:
    """Write the calibrated simulator section (YAML, with the report as comments); validated,
    and read back the way `agilepe fly` / `train --config` read it."""
    base = base or SimConfig()
    cfg = cal.sim_config(base)
    body = yaml.safe_dump(cal.config_data(), sort_keys=False)
    header = [
        "# Simulator actuator model from `agilepe calibrate` — train with it:",
        f"#   agilepe train --config {Path(path).name} ...   (or fly / eval --env-config)",
        *[f"# {line}" if line else "#" for line in report(cal)],
    ]
    h = cal.hover_thrust
    if h is not None and cal.hover_source == "none":
        header.append(f"# deploy with hover_thrust = {h[0]:.4f} (thrust_gain is relative to it)")
    Path(path).write_text("\n".join(header) + "\n" + body, encoding="utf-8")
    again = from_dict(SimConfig, section_data(read_yaml(path), SimConfig, SECTIONS["sim"]))
    for key in cal.actuator():  # the file says what was fitted, exactly
        if getattr(again.actuator, key) != getattr(cfg.actuator, key):
            raise CalibrationError(f"{path}: {key} does not read back as fitted")
    return cfg


def plot(cal: Calibration, rec: Recording, opts: FitOptions, out: str | Path) -> Path:
    """Measured vs modelled response per channel (the simulator's fit), over a busy window."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agilepe.calibrate import model

    fig, axes = plt.subplots(4, 2, figsize=(13, 10), gridspec_kw={"width_ratios": [3, 1]})
    max_d = int(math.floor(opts.max_delay / cal.sub_dt + 1e-9))
    for row, c in enumerate(CHANNELS):
        f = cal.shared[c]
        ch = rec.channels[c]
        p = model.prepare(ch, cal.sub_dt, max_d, opts.warmup, opts.gap)
        fitted = model.response(p, f.delay_steps, f.time_constant, f.gain, f.offset, f.accel_limit)
        t0 = _busy_window(ch, p.t, 2.0)
        sel = (p.t >= t0) & (p.t <= t0 + 2.0)
        cs = (ch.command_t >= t0 - 0.1) & (ch.command_t <= t0 + 2.0)
        ax = axes[row, 0]
        ax.step(ch.command_t[cs], ch.command[cs], where="post", color="0.6", lw=1, label="command")
        ax.plot(p.t[sel], p.y[sel], ".", ms=2, color="C0", label="measured")
        ax.plot(p.t[sel], fitted[sel], color="C3", lw=1.2, label="model")
        ax.set_ylabel(f"{c} ({ch.unit})")
        ax.set_title(
            f"{c}: delay {f.delay * 1e3:.1f} ms, λ {f.time_constant * 1e3:.2f} ms, gain "
            f"{f.gain:.3f}{f', limit {f.accel_limit:.1f}/s' if f.accel_limit > 0 else ''}, RMS residual {f.rms_residual:.3g} {ch.unit}, R² {f.r2:.2f}",
            fontsize=9,
        )
        if row == 0:
            ax.legend(loc="upper right", fontsize=8)
        prof = np.asarray(f.profile)
        axes[row, 1].plot(np.arange(len(prof)) * cal.sub_dt * 1e3, prof, color="C2")
        axes[row, 1].axvline(f.delay * 1e3, color="C3", lw=0.8)
        axes[row, 1].set_title("RMS residual vs delay (ms)", fontsize=9)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"agilepe calibrate: {cal.source}", fontsize=11)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _busy_window(ch, t: np.ndarray, width: float) -> float:
    """Start of the `width`-second window with the most command variation, within the samples."""
    starts = np.linspace(float(t[0]), float(max(t[0], t[-1] - width)), 50)

    def spread(start: float) -> float:
        inside = (ch.command_t >= start) & (ch.command_t <= start + width)
        return float(np.std(ch.command[inside])) if np.any(inside) else 0.0

    return float(starts[int(np.argmax([spread(x) for x in starts]))])
