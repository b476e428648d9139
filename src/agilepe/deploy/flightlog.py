"""Flight logs in MCAP (readable by Foxglove, `mcap` CLI, ROS 2 tooling): write, read, plot.

Channels (JSON messages with a JSON schema):

    /agilepe/tick    every tick: t, phase, response, sent, pos/quat/vel estimates, opponents,
                     mocap_age, obs, action, ctbr (FLU, m/s²), thrust_px4, rates_frd, latency,
                     tick duration and lateness, the events raised in that tick
    /agilepe/event   every safety event (fault, response, detail)

and a metadata record `policy` (role, source run, config hash, control period).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

TICK_SCHEMA = {
    "type": "object",
    "title": "agilepe.Tick",
    "properties": {
        "t": {"type": "number", "description": "local monotonic time (s)"},
        "phase": {"type": "string"},
        "response": {"type": "string"},
        "sent": {"type": "string"},
        "pos": {"type": "array", "items": {"type": "number"}},
        "quat": {"type": "array", "items": {"type": "number"}},
        "vel": {"type": "array", "items": {"type": "number"}},
        "obs": {"type": "array", "items": {"type": "number"}},
        "action": {"type": "array", "items": {"type": "number"}},
        "ctbr": {"type": "array", "items": {"type": "number"}},
        "latency": {"type": "number"},
        "events": {"type": "array", "items": {"type": "string"}},
    },
}
EVENT_SCHEMA = {
    "type": "object",
    "title": "agilepe.Event",
    "properties": {"t": {"type": "number"}, "event": {"type": "string"}},
}


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return [_finite(v) for v in x.astype(float).ravel().tolist()]
    if isinstance(x, np.generic):
        return _finite(x.item())
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, float):
        return _finite(x)
    return x


def _finite(v):
    # JSON has no NaN or inf; a non-finite value (the reason for a failsafe) is kept as text.
    return v if not isinstance(v, float) or math.isfinite(v) else str(v)


class FlightLog:
    """Writes one flight's MCAP file; `write_tick` per tick, `close` at the end."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self._file = open(self.path, "wb")
        # Small chunks: a flight that ends in a crash still leaves most of its log on disk.
        self._w = Writer(self._file, chunk_size=64 * 1024)
        self._w.start(profile="", library="agilepe")
        tick = self._w.register_schema(
            "agilepe.Tick", "jsonschema", json.dumps(TICK_SCHEMA).encode()
        )
        event = self._w.register_schema(
            "agilepe.Event", "jsonschema", json.dumps(EVENT_SCHEMA).encode()
        )
        self._tick = self._w.register_channel("/agilepe/tick", "json", tick)
        self._event = self._w.register_channel("/agilepe/event", "json", event)
        if metadata:
            self._w.add_metadata("policy", {k: str(v) for k, v in metadata.items()})
        self._seq = 0

    def write_tick(self, rec: dict) -> None:
        """Append one tick record (and its events on the event channel)."""
        ns = int(rec["t"] * 1e9)
        self._seq += 1
        data = json.dumps(_jsonable(rec)).encode()
        self._w.add_message(self._tick, log_time=ns, data=data, publish_time=ns, sequence=self._seq)
        for e in rec.get("events", []):
            msg = json.dumps({"t": rec["t"], "event": e}).encode()
            self._w.add_message(self._event, log_time=ns, data=msg, publish_time=ns)

    def close(self) -> None:
        """Write the summary and close the file."""
        if not self._file.closed:
            self._w.finish()
            self._file.close()


def read_log(path: str | Path) -> tuple[list[dict], list[dict], dict]:
    """(ticks, events, policy metadata) of a flight log."""
    ticks, events, meta = [], [], {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages():
            item = json.loads(message.data)
            (ticks if channel.topic == "/agilepe/tick" else events).append(item)
        f.seek(0)
        try:
            for m in make_reader(f).iter_metadata():
                if m.name == "policy":
                    meta = dict(m.metadata)
        except Exception:  # a log cut short has no summary section to find metadata in
            pass
    return ticks, events, meta


def summarize(ticks: list[dict], events: list[dict]) -> dict:
    """Numbers of a flight: duration, phases, failsafes, latency and period statistics."""
    if not ticks:
        return {"ticks": 0}
    t = np.array([r["t"] for r in ticks])
    policy = [r for r in ticks if r.get("sent") == "rates"]
    lat = np.array([r["latency"] for r in policy if isinstance(r.get("latency"), float)])
    periods = np.diff([r["t"] for r in policy]) if len(policy) > 1 else np.zeros(0)
    phases: list[str] = []
    for r in ticks:
        if not phases or phases[-1] != r["phase"]:
            phases.append(r["phase"])
    pct = lambda x, q: float(np.percentile(x, q)) if len(x) else None
    return {
        "ticks": len(ticks),
        "duration_s": float(t[-1] - t[0]),
        "phases": phases,
        "policy_ticks": len(policy),
        "final_response": ticks[-1].get("response"),
        "events": [e["event"] for e in events],
        "latency_ms_p50": None if not len(lat) else pct(lat, 50) * 1e3,
        "latency_ms_p99": None if not len(lat) else pct(lat, 99) * 1e3,
        "period_ms_p50": None if not len(periods) else pct(periods, 50) * 1e3,
        "period_jitter_ms_p99": None
        if not len(periods)
        else float(np.percentile(np.abs(periods - np.median(periods)), 99)) * 1e3,
    }


def plot_log(ticks: list[dict], events: list[dict], out: str | Path) -> Path:
    """A PNG of the flight: position and commands over time, top-down track, events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = ticks[0]["t"]
    with_pos = [r for r in ticks if isinstance(r.get("pos"), list)]
    tp = np.array([r["t"] - t0 for r in with_pos])
    pos = np.array([r["pos"] for r in with_pos], dtype=float).reshape(-1, 3)
    cmd = [r for r in ticks if isinstance(r.get("ctbr"), list)]
    tc = np.array([r["t"] - t0 for r in cmd])
    ctbr = np.array([r["ctbr"] for r in cmd], dtype=float).reshape(-1, 4)
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), gridspec_kw={"width_ratios": [2, 1]})
    for k, name in enumerate("xyz"):
        ax[0, 0].plot(tp, pos[:, k], label=name)
    ax[0, 0].set_ylabel("position (m, ENU)")
    ax[0, 0].legend(loc="upper right")
    if len(cmd):
        ax[1, 0].plot(tc, ctbr[:, 0] / 9.81, label="T / g")
        for k, name in enumerate(["ω roll", "ω pitch", "ω yaw"]):
            ax[1, 0].plot(tc, ctbr[:, k + 1], label=f"{name} (rad/s)", lw=0.8)
        ax[1, 0].legend(loc="upper right", fontsize=8)
    ax[1, 0].set_xlabel("time (s)")
    ax[1, 0].set_ylabel("policy command (FLU)")
    for a in (ax[0, 0], ax[1, 0]):
        for e in events:
            a.axvline(e["t"] - t0, color="red", lw=0.8, alpha=0.6)
    ax[0, 1].plot(pos[:, 0], pos[:, 1], label="this vehicle")
    opp = [
        r["opponents"][0]
        for r in with_pos
        if r.get("opponents") and isinstance(r["opponents"][0], list)
    ]
    if opp:
        opp = np.array(opp, dtype=float)
        ax[0, 1].plot(opp[:, 0], opp[:, 1], label="opponent", alpha=0.7)
    ax[0, 1].set_aspect("equal")
    ax[0, 1].set_xlim(-3, 3)
    ax[0, 1].set_ylim(-3, 3)
    ax[0, 1].set_title("top view (m)")
    ax[0, 1].legend(fontsize=8)
    ax[1, 1].axis("off")
    text = "\n".join(f"{e['t'] - t0:6.2f} s  {e['event']}" for e in events[:20]) or "no events"
    ax[1, 1].text(0, 1, text, va="top", family="monospace", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
