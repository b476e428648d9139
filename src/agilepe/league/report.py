"""`agilepe report`: the paper's per-iteration table and the in-FOV learning curves across seeds.

    agilepe report runs/sp_s0                         # one league: its table and its curve
    agilepe report runs/sp_s0 runs/sp_s1 runs/sp_s2   # several seeds: mean and band per regime

The table is each archived pursuer against the scripted evader and each archived evader against
the scripted pursuer (`rounds.jsonl`). The curves are the per-step in-FOV rate of the league's
training rollouts (`metrics.jsonl`: the pursuer learner's `step_in_fov`, which in naive SP's
shared rollout is the one game both learners play) against league frames per role, averaged
across the runs of each regime, with a band of ± one standard deviation across seeds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agilepe.config import ConfigError, load_yaml
from agilepe.league.config import SelfPlayConfig
from agilepe.league.run import CONFIG_FILE, read_rounds

CURVE_KEY = "pursuer/step_in_fov"
FRAMES_KEY = "pursuer/frames"


def payoff_markdown(result: dict) -> str:
    """A payoff matrix (`eval.crosseval.payoff_matrix`) as a Markdown table."""
    lines = ["| pursuer \\ evader | " + " | ".join(result["cols"]) + " |"]
    lines.append("| --- |" + " ---: |" * len(result["cols"]))
    for name, row in zip(result["rows"], result["matrix"], strict=True):
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in row) + " |")
    return "\n".join(lines)


def _cell(r: dict | None) -> str:
    """In-FOV rate ± its 95 % CI half-width, out-of-bounds share in brackets."""
    if r is None:
        return "—"
    ci = f" ± {r['in_fov_ci95']:.2f}" if "in_fov_ci95" in r else ""
    return f"{r['in_fov_rate']:.2f}{ci} ({100 * r['out_of_bounds']:.0f} %)"


def report_markdown(run_dir: str | Path, regime: str | None = None) -> str:
    """The paper's per-iteration table: pursuer k vs the scripted evader and the scripted
    pursuer vs evader k, after a "Scr." column (script vs script); naive SP's columns are
    labelled by training progress (league frames per role), like the paper's SP table."""
    rounds = read_rounds(run_dir)
    if not rounds:
        raise ConfigError(f"{run_dir}: no rounds.jsonl yet (the warm-up has not finished)")
    s_evader, s_pursuer = rounds[0]["pursuer"]["opponent"], rounds[0]["evader"]["opponent"]
    scr = rounds[0].get("scripted")
    names = [r.get("name", f"iter{r['round']}") for r in rounds]
    if regime == "sp":
        frames = [r["pursuer"].get("frames") for r in rounds]
        heads = [n if f is None else f"{f / 1e6:.1f} M" for n, f in zip(names, frames)]
        first = "League frames per role"
    else:
        heads = [str(r["round"]) if n.startswith("iter") else n for r, n in zip(rounds, names)]
        first = "Iter."
    lines = [
        f"| {first} | Scr. | " + " | ".join(heads) + " |",
        "| --- | ---: |" + " ---: |" * len(rounds),
        f"| pursuer k vs {s_evader} | {_cell(scr)} | "
        + " | ".join(_cell(r["pursuer"]) for r in rounds)
        + " |",
        f"| {s_pursuer} vs evader k | {_cell(scr)} | "
        + " | ".join(_cell(r["evader"]) for r in rounds)
        + " |",
    ]
    n = rounds[0]["pursuer"]["episodes"]
    du = [
        f"{r['name']}: pursuer {r['pursuer']['pursuer_du']:.3f}, evader {r['evader']['evader_du']:.3f}"
        for r in rounds
        if "pursuer_du" in r["pursuer"]
    ]
    head = (
        f"Pursuer in-FOV rate ± 95 % CI, {n} episodes per cell from the same initial conditions, "
        "deterministic actions, nominal dynamics (pursuer k: higher is better; evader k: lower "
        f"is better); out-of-bounds episodes in brackets. Scr.: {s_pursuer} vs {s_evader}. The "
        "paper's tables call this rate a capture rate; our capture is a collision (0.25 m), "
        "which ends the episode and counts its remainder as seen."
    )
    tail = ["", "Command change per step, mean ‖Δa‖ (normalized CTBR): " + "; ".join(du)]
    return "\n".join([head, "", *lines, *(tail if du else [])])


def run_curve(run_dir: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(league frames per role, training in-FOV rate) of one league, one point per iteration."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise ConfigError(f"{run_dir}: no metrics.jsonl (has the league started?)")
    frames, fov = [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        if CURVE_KEY in row and FRAMES_KEY in row:
            frames.append(row[FRAMES_KEY])
            fov.append(row[CURVE_KEY])
    return np.asarray(frames, np.float64), np.asarray(fov, np.float64)


def trailing_mean(y: np.ndarray, k: int) -> np.ndarray:
    """Mean of the last k values at every index (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, y.size + 1)
    lo = np.maximum(i - max(k, 1), 0)
    return (c[i] - c[lo]) / (i - lo)


def seed_curves(run_dirs: list[str | Path], points: int = 50, smooth: int = 5) -> dict:
    """Curves of several runs on a shared frame grid: {"frames", "runs", "mean", "std", ...}.

    Each run is smoothed by a trailing mean over `smooth` iterations (the per-iteration rate is
    noisy), then interpolated onto `points` frame counts up to the shortest run's last frame.
    """
    raw = [run_curve(d) for d in run_dirs]
    empty = [str(d) for d, (f, _) in zip(run_dirs, raw, strict=True) if f.size == 0]
    if empty:
        raise ConfigError(f"no league iterations logged yet in {', '.join(empty)}")
    end = min(f[-1] for f, _ in raw)
    start = max(f[0] for f, _ in raw)
    grid = np.linspace(start, end, points) if end > start else np.asarray([end])
    ys = []
    for f, y in raw:
        ys.append(np.interp(grid, f, trailing_mean(y, smooth)))
    ys = np.stack(ys)
    return {
        "frames": grid.tolist(),
        "runs": [str(d) for d in run_dirs],
        "curves": ys.tolist(),
        "mean": ys.mean(0).tolist(),
        "std": ys.std(0).tolist(),
        "min": ys.min(0).tolist(),
        "max": ys.max(0).tolist(),
    }


def curves_markdown(regime: str, c: dict, rows: int = 8) -> str:
    """A few points of a regime's seed curves as a Markdown table."""
    n = len(c["frames"])
    pick = sorted({round(i * (n - 1) / max(rows - 1, 1)) for i in range(rows)})
    lines = [
        f"{regime.upper()} training in-FOV rate across {len(c['runs'])} seed(s) "
        "(mean ± std, [min, max]):",
        "",
        "| league frames per role | in-FOV rate | range |",
        "| ---: | ---: | ---: |",
    ]
    for i in pick:
        lines.append(
            f"| {c['frames'][i] / 1e6:.2f} M | {c['mean'][i]:.3f} ± {c['std'][i]:.3f} | "
            f"[{c['min'][i]:.3f}, {c['max'][i]:.3f}] |"
        )
    return "\n".join(lines)


def write_curves_png(curves: dict[str, dict], path: str | Path) -> Path:
    """One panel per regime: each seed thin, the mean bold, ± one std shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 3.8), squeeze=False)
    for ax, (regime, c) in zip(axes[0], curves.items(), strict=True):
        x = np.asarray(c["frames"]) / 1e6
        mean, std = np.asarray(c["mean"]), np.asarray(c["std"])
        for y in c["curves"]:
            ax.plot(x, y, lw=0.8, alpha=0.5, color="tab:gray")
        ax.fill_between(x, mean - std, mean + std, color="tab:red", alpha=0.25, label="± 1 std")
        ax.plot(x, mean, color="tab:red", lw=2.0, label=f"mean of {len(c['runs'])} seed(s)")
        ax.set_ylim(0.0, 1.0)
        ax.set_xlabel("league frames per role (M)")
        ax.set_ylabel("training in-FOV rate")
        ax.set_title(f"{regime.upper()}: in-FOV rate during training")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_payoffs_png(run_dirs: list[str | Path], path: Path) -> Path | None:
    """The runs' payoff heatmaps in one figure, FSP before PFSP (None if no run has one)."""
    from agilepe.viz.replay import plot_payoff_panels

    order = {"sp": 0, "fsp": 1, "pfsp": 2}
    panels = []
    for d in map(Path, run_dirs):
        if not (d / "payoff.json").exists():
            continue
        cfg = load_yaml(SelfPlayConfig, d / CONFIG_FILE)
        p = json.loads((d / "payoff.json").read_text())
        title = f"{cfg.regime.upper()} (seed {cfg.train.seed}), {p['episodes']} episodes"
        panels.append((order[cfg.regime], (np.asarray(p["matrix"]), p["rows"], p["cols"], title)))
    if not panels:
        return None
    panels.sort(key=lambda x: x[0])
    return plot_payoff_panels(path, [p for _, p in panels])


def full_report(run_dirs: list[str | Path], out: str | Path) -> tuple[str, list[Path]]:
    """(Markdown, written files): every run's table, then the seed curves of each regime."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    groups: dict[str, list[Path]] = {}
    parts = []
    for d in map(Path, run_dirs):
        if not (d / CONFIG_FILE).exists():
            raise ConfigError(f"{d}: not a league run (no {CONFIG_FILE})")
        cfg = load_yaml(SelfPlayConfig, d / CONFIG_FILE)
        groups.setdefault(cfg.regime, []).append(d)
        table = report_markdown(d, cfg.regime)
        parts.append(f"## {d} ({cfg.regime.upper()}, seed {cfg.train.seed})\n\n{table}")
    curves = {regime: seed_curves(dirs) for regime, dirs in groups.items()}
    parts += [curves_markdown(regime, c) for regime, c in curves.items()]
    text = "\n\n".join(parts)
    files = [out / "report.md", write_curves_png(curves, out / "curves.png")]
    heat = write_payoffs_png(run_dirs, out / "payoffs.png")
    if heat is not None:
        files.append(heat)
        text += (
            "\n\nCross-evaluation heatmaps side by side (payoffs.png): every archived pursuer vs "
            "every archived evader plus the scripts, pursuer in-FOV rate, from each run's "
            "payoff.json (`agilepe crosseval RUN`)."
        )
    files[0].write_text(text + "\n")
    (out / "curves.json").write_text(json.dumps(curves))
    files.append(out / "curves.json")
    return text, files
