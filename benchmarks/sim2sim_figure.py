"""The README's sim-to-sim figure: step responses, and each learned side's score in both
simulators with the transfer gap, from the JSON files the two benchmarks write.

    python benchmarks/plant_response.py --json steps.json
    python benchmarks/sim2sim.py ... --json demo.json      # one file per variant
    python benchmarks/sim2sim_figure.py --steps steps.json --out docs/sim2sim.png \
        demo.json:"demo league" full.json:"ablation: full" off.json:"ablation: off"
"""

from __future__ import annotations

import argparse
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _short(spec: str) -> str:
    """A policy spec's last part: `refined` for `runs/demo@pursuer:refined`, `flee`, `abl`."""
    return spec.rsplit("/", 1)[-1].rsplit(":", 1)[-1]


def bars(ax, results: list[tuple[str, dict]]) -> None:
    """Per learned side of every match: its score in both simulators, 95 % CIs, the gap."""
    sims = (
        ("training_sim", "training simulator, nominal"),
        ("training_sim_randomized", "training simulator, randomized"),
        ("mujoco", "MuJoCo via the runtime"),
    )
    names, values, cis = [], {k: [] for k, _ in sims}, {k: [] for k, _ in sims}
    for label, data in results:
        for m in data["matches"]:
            for role in m["learned"]:
                for key, _ in sims:
                    d = m[key]["in_fov_rate"]
                    values[key].append(1 - d["mean"] if role == "evader" else d["mean"])
                    cis[key].append(d["ci"])
                names.append(f"{label}\n{_short(m['pursuer'])} vs {_short(m['evader'])}\n({role})")
    x = np.arange(len(names))
    width = 0.27
    for i, (key, label) in enumerate(sims):
        ax.bar(x + (i - 1) * width, values[key], width, yerr=cis[key], capsize=2, label=label)
    for i in range(len(x)):
        gap = values["training_sim"][i] - values["mujoco"][i]
        top = max(v[i] for v in values.values())
        ax.annotate(f"gap {gap:+.2f}", (x[i], min(top + 0.12, 1.08)), ha="center", fontsize=7)
    ax.set_xticks(x, names, fontsize=6.5)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("score (pursuer: in-FOV,\nevader: 1 − in-FOV)", fontsize=8)
    ax.legend(fontsize=7, loc="upper center", ncol=3, bbox_to_anchor=(0.5, 1.13), frameon=False)
    ax.grid(axis="y", alpha=0.3)


def steps(axes, rows: list[dict]) -> None:
    """Normalized step traces: thrust, roll, yaw at 1 rad/s and 3 rad/s."""
    pick = [
        next(r for r in rows if r["channel"] == c and r["size"] == s)
        for c, s in (("thrust", 0.5 * 9.81), ("roll", 1.0), ("yaw", 1.0), ("yaw", 3.0))
    ]
    for ax, r in zip(axes, pick):
        start = 9.81 if r["channel"] == "thrust" else 0.0
        for key, style, label in (
            ("mujoco", "-", "MuJoCo plant"),
            ("actuator_model", "--", "actuator model"),
        ):
            t, y = (np.asarray(v) for v in r["trace"][key])
            ax.plot(1e3 * t, (y - start) / r["size"], style, label=label)
        ax.set_title(f"{r['channel']} step {r['size']:+.2g} {r['unit']}", fontsize=8)
        ax.set_xlim(0, 400 if r["size"] == 3.0 else 200)
        ax.set_xlabel("ms", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction of step", fontsize=8)
    axes[0].legend(fontsize=7)


def main(argv: list[str] | None = None) -> int:
    """Draw the figure."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", required=True, help="plant_response.py --json output")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("runs", nargs="+", help="sim2sim.py --json outputs, each FILE:LABEL")
    args = ap.parse_args(argv)
    with open(args.steps) as f:
        rows = json.load(f)
    results = []
    for item in args.runs:
        path, _, label = item.partition(":")
        with open(path) as f:
            results.append((label or path, json.load(f)))
    fig = plt.figure(figsize=(11, 6.2))
    grid = fig.add_gridspec(2, 4, height_ratios=(1, 1.5))
    steps([fig.add_subplot(grid[0, i]) for i in range(4)], rows)
    bars(fig.add_subplot(grid[1, :]), results)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    return 0


if __name__ == "__main__":
    sys.exit(main())
