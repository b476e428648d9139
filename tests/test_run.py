"""`agilepe train`: config validation, stages, checkpoints, kill-and-resume equality."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from agilepe.cli import main
from agilepe.config import ConfigError
from agilepe.rl import checkpoint as C
from agilepe.rl.config_train import load_config
from agilepe.rl.run import TrainRun, load_learned
from agilepe.rl.runlog import read_metrics

TINY = [
    "train.ppo.num_envs=16",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.ppo.epochs=2",
    "train.net.actor_hidden=[32, 32]",
    "train.net.critic_hidden=[32, 32]",
    "train.frames=1536",  # 6 iterations of 256 frames
    "train.refine.frames=512",  # 2 iterations
    "train.curriculum.anneal_frames=1024",
    "train.checkpoint_every=2",
    "train.tensorboard=false",
]


def tiny(*extra: str, role: str = "pursuer", opponent: str = "scripted:hover"):
    field = "evader_opponent" if role == "pursuer" else "pursuer_opponent"
    return load_config("quick", None, [*TINY, f"role={role}", f"{field}={opponent}", *extra])


def params_of(run: TrainRun) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves({ln.role: ln.carry for ln in run.learners})]


@pytest.mark.parametrize(
    "sets, message",
    [
        (["role=chaser"], "role"),
        (["ppo.num_envs=0"], "ppo.num_envs"),
        (["evader_opponent=scripted:pn"], "is a pursuer, not a evader"),
        (["evader_opponent=scripted:nope"], "unknown scripted policy 'nope'"),
        (["ppo.minibatches=3"], "must divide num_envs"),
        (["refine.smooth_weight=-1"], "refine.smooth_weight"),
        (["bogus=1"], "unknown field train.bogus"),
    ],
)
def test_config_validation_names_the_field(sets, message):
    with pytest.raises(ConfigError, match=message):
        load_config("quick", None, sets)


def test_unknown_preset_lists_the_choices():
    with pytest.raises(ConfigError, match="paper, quick"):
        load_config("huge")


def test_presets_load_and_differ():
    quick, paper = load_config("quick"), load_config("paper")
    assert quick.ppo.num_envs == 256 and paper.ppo.num_envs == 2048


def test_stages_curriculum_and_checkpoints(tmp_path):
    run = TrainRun.create(tiny(), tmp_path / "run")
    run.train()
    rows = read_metrics(tmp_path / "run")
    assert [r["step"] for r in rows] == list(range(1, 9))
    fov = [r["pursuer/curriculum/obs_half_angle_deg"] for r in rows]
    # Each iteration runs at the progress of the frames before it: 0, 256, 512, ... of 1024.
    assert fov[:5] == pytest.approx([180.0, 146.25, 112.5, 78.75, 45.0])
    assert fov[4:] == pytest.approx([45.0] * 4)  # annealed, and nominal in stage two
    stage = [r["pursuer/stage"] for r in rows]
    assert stage == [1] * 6 + [2] * 2
    smooth = [r["pursuer/curriculum/smooth_weight"] for r in rows]
    cfg = run.cfg
    assert smooth[:6] == pytest.approx([cfg.env.reward.smooth] * 6)
    assert smooth[6] == pytest.approx(cfg.env.reward.smooth)  # the ramp starts at stage one's
    assert smooth[7] == pytest.approx(cfg.refine.smooth_weight)  # and ends at the configured
    assert all(r["pursuer/curriculum/randomization"] == 1.0 for r in rows[6:])
    names = {p.name for p in C.list_checkpoints(tmp_path / "run")}
    assert {"stage1.ckpt", "final.ckpt"} <= names
    s1, meta1 = C.load(tmp_path / "run" / "checkpoints" / "stage1.ckpt")
    assert meta1["iteration"] == 6 and meta1["learners"]["pursuer"]["stage"] == 2
    _, meta = C.load(tmp_path / "run")
    assert meta["iteration"] == 8 and meta["learners"]["pursuer"]["stage"] == 3
    assert meta["config"]["frames"] == 1536
    assert (tmp_path / "run" / "config.yaml").exists()
    # Stage two moved the weights on from stage one.
    final_actor = jax.tree.leaves(load_learned(tmp_path / "run", "pursuer")[1]["actor"])
    stage1_actor = jax.tree.leaves(s1["pursuer"]["train"]["actor_params"])
    assert any(not np.array_equal(a, b) for a, b in zip(final_actor, stage1_actor))


def test_refuses_to_overwrite_a_run(tmp_path):
    TrainRun.create(tiny(), tmp_path / "run").train(max_iterations=2)
    with pytest.raises(ConfigError, match="--resume"):
        TrainRun.create(tiny(), tmp_path / "run")


def test_resume_in_process_is_bit_identical(tmp_path):
    ref = TrainRun.create(tiny(), tmp_path / "ref")
    ref.train()
    cut = TrainRun.create(tiny(), tmp_path / "cut")
    cut.train(max_iterations=5)  # checkpoint at 4; iteration 5 is lost
    resumed = TrainRun.resume(tmp_path / "cut")
    assert resumed.iteration == 4
    resumed.train()
    for a, b in zip(params_of(ref), params_of(resumed)):
        np.testing.assert_array_equal(a, b)
    steps = [r["step"] for r in read_metrics(tmp_path / "cut")]
    assert steps == list(range(1, 9))  # the lost iteration's line was dropped, not duplicated
    ref_rows, cut_rows = read_metrics(tmp_path / "ref"), read_metrics(tmp_path / "cut")
    for a, b in zip(ref_rows, cut_rows):
        assert a["pursuer/policy_loss"] == b["pursuer/policy_loss"]


def test_convergence_ends_stage_one_early(tmp_path):
    cfg = tiny(
        "frames=100000",
        "convergence.window=1",
        "convergence.min_iterations=2",
        "convergence.tolerance=1.0",  # any change counts as a plateau
        "refine.enabled=false",
    )
    run = TrainRun.create(cfg, tmp_path / "run")
    run.train()
    ln = run.learners[0]
    assert ln.converged and ln.stage == 3
    # Curriculum ends after 4 iterations; the plateau needs 2 more at full curriculum.
    assert run.iteration == 6
    assert {"stage1.ckpt", "final.ckpt"} <= {p.name for p in C.list_checkpoints(run.run_dir)}


def test_both_roles_alternate_and_a_run_can_be_an_opponent(tmp_path):
    cfg = load_config(
        "quick",
        None,
        [*TINY, "role=both", "frames=512", "refine.enabled=false"],
    )
    run = TrainRun.create(cfg, tmp_path / "warm")
    run.train()
    roles = [
        next(k.split("/")[0] for k in r if k.endswith("/stage")) for r in read_metrics(run.run_dir)
    ]
    assert roles == ["pursuer", "evader", "pursuer", "evader"]
    evader = TrainRun.create(
        tiny("frames=512", "refine.enabled=false", role="evader", opponent=str(tmp_path / "warm")),
        tmp_path / "evader",
    )
    evader.train()
    assert evader.learners[0].stage == 3
    with pytest.raises(ConfigError, match="holds no pursuer"):
        load_learned(tmp_path / "evader", "pursuer")


def test_cli_errors_for_bad_runs(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    assert "no such directory" in capsys.readouterr().err
    run = TrainRun.create(tiny(), tmp_path / "run")
    run.train(max_iterations=2)
    path = C.latest(tmp_path / "run")
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    assert main(["train", "--resume", str(tmp_path / "run")]) == 2
    assert "checksum" in capsys.readouterr().err.lower()
    assert main(["eval", "--pursuer", str(tmp_path / "run"), "--episodes", "2"]) == 2
    assert main(["train", "--role", "pursuer", "--opponent", "scripted:pn", "--out", "x"]) == 2
    assert "is a pursuer" in capsys.readouterr().err


def _train_cmd(out, *extra):
    sets = [a for s in TINY[:-2] for a in ("--set", s)]
    return [
        sys.executable,
        "-m",
        "agilepe",
        "train",
        "--quiet",
        "--role",
        "pursuer",
        "--opponent",
        "scripted:hover",
        *sets,
        "--set",
        "train.frames=51200",
        "--set",
        "train.checkpoint_every=1",
        "--set",
        "train.tensorboard=false",
        *extra,
        "--out",
        str(out),
    ]


def test_sigkill_and_resume_reach_the_same_parameters(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    subprocess.run(_train_cmd(tmp_path / "ref"), check=True, env=env, capture_output=True)
    proc = subprocess.Popen(_train_cmd(tmp_path / "cut"), env=env, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while time.time() < deadline:
        files = list((tmp_path / "cut" / "checkpoints").glob("iter_*.ckpt"))
        if len(files) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _, meta = C.load(tmp_path / "cut")
    assert meta["learners"]["pursuer"]["stage"] < 3, "the run finished before it was killed"
    resume = [
        sys.executable,
        "-m",
        "agilepe",
        "train",
        "--quiet",
        "--resume",
        str(tmp_path / "cut"),
    ]
    subprocess.run(resume, check=True, env=env, capture_output=True)
    a, meta_a = C.load(tmp_path / "ref")
    b, meta_b = C.load(tmp_path / "cut")
    assert meta_a["iteration"] == meta_b["iteration"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    steps = [r["step"] for r in read_metrics(tmp_path / "cut")]
    assert steps == sorted(set(steps)) == list(range(1, meta_a["iteration"] + 1))
    assert json.loads((tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()[-1])
