"""`train.select: best`: validations in the first stage, the state it ends with, resume."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from test_run import params_of, tiny

from agilepe.config import ConfigError
from agilepe.rl import checkpoint as C
from agilepe.rl import select as S
from agilepe.rl.run import TrainRun
from agilepe.rl.runlog import read_metrics

SELECT = [
    "select.mode=best",
    "select.every=1",  # every stage-one iteration of the 6
    "select.start=0.3",  # from the second on
    "select.episodes=8",
    "env.episode_steps=60",
    "refine.enabled=false",
    "keep_checkpoints=100",
    "checkpoint_every=1",
]


def _fake_score(cfg, role, trainer, train_state, opp_params):
    """A score of the state itself that does not grow with training: resumes reproduce it."""
    leaves = jax.tree.leaves(train_state.actor_params)
    return float(np.modf(1e4 * sum(float(np.abs(x).sum()) for x in leaves))[0])


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(S, "score", _fake_score)


def _actor(tree) -> list:
    return jax.tree.leaves(tree["pursuer"]["train"]["actor_params"])


def _validations(run_dir) -> dict[int, float]:
    return {
        r["step"]: r["pursuer/validation"]
        for r in read_metrics(run_dir)
        if "pursuer/validation" in r
    }


def test_stage_one_ends_with_the_best_validated_state(fake, tmp_path):
    run = TrainRun.create(tiny(*SELECT), tmp_path / "run")
    run.train()
    scores = _validations(run.run_dir)
    assert sorted(scores) == [2, 3, 4, 5, 6]  # 0.3 of 6 iterations: from the 2nd
    best = max(scores, key=lambda k: (scores[k], -k))  # the first of equal scores stays
    assert best != 6, "the fake scores should peak before the last iteration"
    ln = run.learners[0]
    assert ln.best_iteration == best and ln.best_score == scores[best]
    assert read_metrics(run.run_dir)[-1]["pursuer/selected_iteration"] == best
    final, _ = C.load(run.run_dir / "checkpoints" / "final.ckpt")
    at_best, _ = C.load(run.run_dir / "checkpoints" / f"iter_{best:08d}.ckpt")
    for a, b in zip(_actor(final), _actor(at_best), strict=True):
        np.testing.assert_array_equal(a, b)

    # Cut after four iterations and resumed, it makes the same choice and ends the same.
    cut = TrainRun.create(tiny(*SELECT), tmp_path / "cut")
    cut.train(max_iterations=4)
    resumed = TrainRun.resume(tmp_path / "cut")
    assert resumed.learners[0].best_iteration == cut.learners[0].best_iteration >= 2
    resumed.train()
    assert resumed.learners[0].best_iteration == best
    for a, b in zip(params_of(run), params_of(resumed), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_validation_scores_the_current_state(tmp_path):
    run = TrainRun.create(tiny(*SELECT), tmp_path / "run")
    run.train()
    scores = _validations(run.run_dir)
    assert len(set(np.round(list(scores.values()), 6))) > 1, "the policy's score never moved"
    ln = run.learners[0]
    for k in (2, 5):
        path = run.run_dir / "checkpoints" / f"iter_{k:08d}.ckpt"
        tree, _ = C.load(path, like=TrainRun._tree(run.learners))
        again = S.score(run.cfg, "pursuer", ln.trainer, tree["pursuer"].train, ln.opp_params)
        assert again == pytest.approx(scores[k], abs=1e-6)


def test_final_mode_validates_nothing(tmp_path):
    run = TrainRun.create(tiny(*SELECT[1:]), tmp_path / "run")
    run.train()
    assert not any("pursuer/validation" in r for r in read_metrics(run.run_dir))
    tree, _ = C.load(run.run_dir)
    assert "best" not in tree
    with pytest.raises(ConfigError, match="select.mode"):
        tiny("select.mode=greatest")
