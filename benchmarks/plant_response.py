"""Step responses of the MuJoCo plant and of the training simulator's actuator model.

One step per row from hover (thrust ±0.5 g, body rates 1 and 3 rad/s): the MuJoCo plant
(rotor thrust / mass and the true body rate, gyro noise on) and the training simulator's
nominal actuator model (applied thrust and rate per 1.6 ms sub-step). Delay is the time to
10 % of the step, rise 10 → 90 %, overshoot in % of the step. The plant's delay is measured
at PX4's input; `+ link` adds the plant's command latency (MAVLink and PX4's receiver).

    python benchmarks/plant_response.py [--json out.json] [--plot docs/steps.png]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from agilepe.transfer.mujoco_plant import MujocoPlant
from agilepe.transfer.params import PlantConfig
from agilepe.transfer.response import plant_step, sim_step, step_metrics

STEPS = (
    ("thrust", 0.5 * 9.81, "m/s²"),
    ("thrust", -0.5 * 9.81, "m/s²"),
    ("roll", 1.0, "rad/s"),
    ("pitch", 1.0, "rad/s"),
    ("yaw", 1.0, "rad/s"),
    ("roll", 3.0, "rad/s"),
    ("yaw", 3.0, "rad/s"),
)


def measure(duration: float = 0.6, seed: int = 0) -> list[dict]:
    """Metrics (and traces) of every step in `STEPS`, plant and actuator model."""
    cfg = PlantConfig()
    plant = MujocoPlant(cfg, seed=seed)
    rows = []
    for channel, size, unit in STEPS:
        t_p, y_p, s_p, e_p = plant_step(plant, channel, size, duration)
        t_s, y_s, s_s, e_s = sim_step(channel, size, duration)
        rows.append({
            "channel": channel, "size": size, "unit": unit,
            "mujoco": vars(step_metrics(t_p, y_p, s_p, e_p)),
            "actuator_model": vars(step_metrics(t_s, y_s, s_s, e_s)),
            "link_latency": cfg.command_latency,
            "trace": {"mujoco": [t_p.tolist(), y_p.tolist()], "actuator_model": [t_s.tolist(), y_s.tolist()]},
        })  # fmt: skip
    return rows


def table(rows: list[dict]) -> str:
    """Markdown table of the step metrics."""
    out = [
        "| step | MuJoCo delay (+ link) | rise 10–90 % | overshoot | actuator model delay | rise | overshoot |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        m, a = r["mujoco"], r["actuator_model"]
        ms = lambda x: f"{1e3 * x:.0f} ms"
        name = f"{r['channel']} {r['size']:+.2g} {r['unit']}"
        out.append(
            f"| {name} | {ms(m['delay'])} ({ms(m['delay'] + r['link_latency'])}) | {ms(m['rise'])} "
            f"| {m['overshoot']:.1f} % | {ms(a['delay'])} | {ms(a['rise'])} | {a['overshoot']:.1f} % |"
        )
    return "\n".join(out)


def plot(rows: list[dict], path: str) -> None:
    """Normalized step traces, plant against actuator model, one panel per channel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pick = [r for r in rows if r["size"] > 0][:3] + [r for r in rows if r["channel"] == "yaw"][:1]
    fig, axes = plt.subplots(1, len(pick), figsize=(3.2 * len(pick), 2.6), sharey=True)
    for ax, r in zip(axes, pick):
        for key, style in (("mujoco", "-"), ("actuator_model", "--")):
            t, y = (np.asarray(v) for v in r["trace"][key])
            start = 9.81 if r["channel"] == "thrust" else 0.0
            ax.plot(1e3 * t, (y - start) / r["size"], style, label=key.replace("_", " "))
        ax.set_title(f"{r['channel']} {r['size']:+.2g} {r['unit']}", fontsize=9)
        ax.set_xlim(0, 250)
        ax.set_xlabel("ms")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction of step")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    """Measure, print the table, optionally write JSON and a figure."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the metrics and traces here")
    ap.add_argument("--plot", help="write a PNG of the normalized traces here")
    ap.add_argument("--seed", type=int, default=0, help="gyro-noise seed")
    args = ap.parse_args(argv)
    rows = measure(seed=args.seed)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f)
    if args.plot:
        plot(rows, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
