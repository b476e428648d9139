"""`agilepe demo` end to end on a tiny budget: trains, evaluates beside the scripts, draws."""

from __future__ import annotations

from agilepe.cli import main

TINY = [
    "ppo.num_envs=32",
    "ppo.num_steps=16",
    "ppo.minibatches=2",
    "net.actor_hidden=[32, 32]",
    "net.critic_hidden=[32, 32]",
    "refine.frames=512",
    "tensorboard=false",
]


def test_demo_trains_evaluates_and_reruns(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--frames", "1024", "--episodes", "8"]
    argv += [a for s in TINY for a in ("--set", s)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "learned (" in text and "scripted:tracker" in text and "scripted:pn" in text
    assert "best scripted one" in text
    assert (out / "replay.png").stat().st_size > 10_000
    assert (out / "checkpoints" / "final.ckpt").exists()
    assert main(["demo", "--out", str(out), "--episodes", "8", "--json"]) == 0
    captured = capsys.readouterr()
    assert "re-evaluating" in captured.err and '"rows"' in captured.out
