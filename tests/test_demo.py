"""`agilepe demo` end to end on a tiny budget: a PFSP league, its report, heatmap, replays and
case studies."""

from __future__ import annotations

import json

from agilepe.cli import main

TINY = [
    "train.ppo.num_envs=32",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.net.actor_hidden=[32, 32]",
    "train.net.critic_hidden=[32, 32]",
    "train.frames=512",
    "train.curriculum.anneal_frames=256",
    "round_frames=512",
    "rounds=2",
    "train.refine.frames=256",
    "eval_episodes=4",
    "train.tensorboard=false",
    # One script per role: the presets' populations compile several times slower, and their
    # path is the league presets' test and the population tests' (test_policies).
    "train.evader_opponent=scripted:flee",
    "train.pursuer_opponent=scripted:pn",
]


def test_demo_runs_a_pfsp_league_reports_and_reruns(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--episodes", "4", "--quiet"]
    argv += [a for s in TINY for a in ("--set", s)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "PFSP league in" in text and "2 rounds" in text
    assert "| pursuer k vs scripted:flee |" in text and "| scripted:pn vs evader k |" in text
    assert "| iter2 |" in text and "| refined |" in text and "Nash value" in text
    assert (out / "payoff.png").stat().st_size > 10_000
    assert (out / "replay.png").stat().st_size > 10_000
    assert (out / "casestudy.png").stat().st_size > 20_000
    assert (out / "replay.html").stat().st_size > 3_000_000  # plotly.js embedded
    assert f"interactive 3-D replay: {out / 'replay.html'}" in text
    assert (out / "report.md").exists()
    assert main(["demo", "--out", str(out), "--episodes", "4", "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "re-evaluating" in captured.err
    result = json.loads(captured.out)
    # iter0-2, the refined finals, and the scripted pursuer
    assert result["rounds"] == 2 and len(result["crosseval"]["rows"]) == 5
    # The presets' evader exploiter joins the evader pool after each round; the replay and
    # the case studies still fly the main learners' refined finals.
    assert [c for c in result["crosseval"]["cols"] if c.startswith("exploit")] == [
        "exploit1",
        "exploit2",
    ]
    assert result["casestudy"] == str(out / "casestudy.png")


def test_demo_refuses_a_directory_that_holds_something_else(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    (out / "config.yaml").write_text("role: pursuer\n")
    assert main(["demo", "--out", str(out)]) == 2
    assert "holds no league" in capsys.readouterr().err
    assert (out / "config.yaml").read_text() == "role: pursuer\n"


def test_demo_checks_episodes_before_training(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--episodes", "0"]) == 2
    assert "--episodes = 0: must be in [1, 65536]" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
