"""A short real training run must raise the in-FOV rate (slow: about two minutes)."""

from __future__ import annotations

import numpy as np
import pytest

from agilepe.rl.config_train import load_config
from agilepe.rl.run import TrainRun, load_learned
from agilepe.rl.runlog import read_metrics


@pytest.mark.slow
def test_pursuer_learns_to_watch_a_hovering_evader(tmp_path):
    """Pursuer vs scripted:hover with the observation cone held wide (the curriculum's start):
    the per-step in-FOV rate of the first iterations is what an untrained policy scores."""
    cfg = load_config(
        "quick",
        None,
        [
            "evader_opponent=scripted:hover",
            "frames=3200000",
            "refine.enabled=false",
            "convergence.enabled=false",
            "curriculum.anneal_frames=1000000000000",
            "tensorboard=false",
        ],
    )
    run = TrainRun.create(cfg, tmp_path / "run")
    run.train()
    fov = np.array([r["pursuer/step_in_fov"] for r in read_metrics(run.run_dir)])
    oob = np.array([r["pursuer/episode/out_of_bounds"] for r in read_metrics(run.run_dir)])
    first, last = fov[:10].mean(), fov[-10:].mean()
    assert last > first + 0.25, (first, last)
    assert last > 0.5
    assert oob[-10:].mean() < oob[:10].mean()
    policy, params, _ = load_learned(run.run_dir, "pursuer")  # the final checkpoint loads
    assert policy.deterministic and params["actor"]
