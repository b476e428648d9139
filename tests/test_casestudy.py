"""Case studies: the paper's behaviour rules, the pairings measured, the figure, and
`agilepe behaviours` end to end on a small train run."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
from matplotlib.quiver import Quiver

from agilepe.cli import main
from agilepe.config import dump_yaml, to_dict
from agilepe.env import PursuitEvasion
from agilepe.eval import tactics
from agilepe.eval.casestudy import LEARNED, final_policies, pairings
from agilepe.policies import normalize as N
from agilepe.policies import resolve
from agilepe.policies.networks import init_actor
from agilepe.policies.scripted import names as script_names
from agilepe.rl import checkpoint as C
from agilepe.rl.config_train import load_config
from agilepe.rl.run import CONFIG_FILE, FORMAT
from agilepe.viz.casestudy import casestudy_figure, cone_triangles, plot_casestudy

STEPS = 60


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A train run of an (untrained) evader, written as `TrainRun.save` lays it out: its
    config and a checkpoint whose evader holds actor weights and observation statistics."""
    d = tmp_path_factory.mktemp("behaviours") / "run"
    sets = ["role=evader", "net.actor_hidden=[16]", "net.critic_hidden=[16]"]
    cfg = load_config("quick", None, [*sets, f"env.episode_steps={STEPS}"])
    obs_dim = PursuitEvasion(cfg.env).obs_dim
    train = {
        "actor_params": init_actor(jax.random.PRNGKey(0), obs_dim, 4, cfg.net),
        "obs_stats": N.init((obs_dim,)),
    }
    d.mkdir()
    dump_yaml(cfg, d / CONFIG_FILE)
    meta = {"format": FORMAT, "iteration": 0, "config": to_dict(cfg)}
    C.save(d, "final", {"evader": {"train": train}}, meta)
    return d


SUMMARY = {
    "rear_fraction": 0.3, "dash_ratio": 1.6, "rear_entries_per_s": 0.05, "wait_ratio": 0.4,
    "circlings_per_s": 0.06, "distance_mean": 2.0, "distance_std": 0.3, "distance_cv": 0.15,
    "los_rate": 0.5, "dodges_per_s": 0.2, "cone_entries_per_s": 0.3, "reversals_per_s": 0.0,
    "oscillation_hz": 1.2, "oscillation_power": 0.1,
}  # fmt: skip


def test_rules_decide_on_the_stated_thresholds():
    rows = [
        {"pursuer": "scripted:tracker", "evader": LEARNED, "summary": SUMMARY},
        {"pursuer": LEARNED, "evader": "scripted:spin", "summary": SUMMARY},
        {"pursuer": "scripted:pn", "evader": "scripted:spin", "summary": {**SUMMARY, "los_rate": 0.4}},
    ]  # fmt: skip
    found = {v["name"]: v for v in tactics.verdicts(rows)}
    assert found["dash-and-flank"]["pairings"][0] == {
        "opponent": "scripted:tracker",
        "appears": True,
        "numbers": found["dash-and-flank"]["pairings"][0]["numbers"],
    }
    assert "30 %" in found["dash-and-flank"]["pairings"][0]["numbers"]
    assert found["circling"]["pairings"][0]["appears"]
    assert found["rapid dodging"]["pairings"][0]["appears"]
    assert not found["reversal"]["pairings"][0]["appears"]
    assert not found["lateral oscillation"]["pairings"][0]["appears"]  # share 10 % < 25 %
    # The standoff is steady (spread 0.15) but its LOS rate 0.5 exceeds pn's 0.4 there.
    standoff = found["standoff distance"]["pairings"]
    assert [p["opponent"] for p in standoff] == ["scripted:spin"] and not standoff[0]["appears"]
    assert "scripted:pn's 0.40 rad/s" in standoff[0]["numbers"]
    slower = [{**rows[1], "summary": {**SUMMARY, "los_rate": 0.3}}, rows[2]]
    assert tactics.verdicts(slower)[2]["pairings"][0]["appears"]
    # A NaN never passes a rule: no rear entry means no dash.
    nan = {**SUMMARY, "dash_ratio": math.nan}
    assert not tactics.verdicts([{**rows[0], "summary": nan}])[0]["pairings"][0]["appears"]


def test_pairings_cover_each_learned_role_and_the_baseline():
    both = pairings(
        {"pursuer": 0, "evader": 0}, ["scripted:tracker", "scripted:pn"], ["scripted:spin"]
    )
    assert both == [
        ("scripted:tracker", LEARNED),
        ("scripted:pn", LEARNED),
        (LEARNED, "scripted:spin"),
        ("scripted:pn", "scripted:spin"),
        (LEARNED, LEARNED),
    ]  # fmt: skip
    assert pairings({"evader": 0}, ["scripted:tracker"], []) == [("scripted:tracker", LEARNED)]
    alone = pairings({"pursuer": 0})  # every scripted evader, each also against the baseline
    assert len(alone) == 2 * len(script_names("evader")) and (LEARNED, "scripted:spin") in alone
    assert ("scripted:pn", "scripted:hover") in alone
    roles = {resolve(s).role for pair in alone for s in pair if s != LEARNED}
    assert roles == {"pursuer", "evader"}  # every scripted name resolves


def test_cone_mantle_opens_at_the_half_angle():
    tri = cone_triangles(np.zeros(3), np.array([0.0, 1.0, 0.0]), math.radians(30), 2.0, 12)
    assert tri.shape == (12, 3, 3)
    np.testing.assert_allclose(tri[:, 0], 0.0)
    rim = tri[:, 1]
    np.testing.assert_allclose(np.linalg.norm(rim, axis=1), 2.0)
    np.testing.assert_allclose(rim @ [0.0, 1.0, 0.0], 2.0 * math.cos(math.radians(30)))


def _case(T=200, title="case"):
    t = np.arange(T) * 0.016
    e = np.stack([2 * np.cos(t), 2 * np.sin(t), 1.5 + 0 * t], -1)
    ev = np.stack([-2 * np.sin(t), 2 * np.cos(t), 0 * t], -1)
    p = np.tile([0.0, 0.0, 1.0], (T, 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (T, 2, 1))
    seen = np.arange(T) < T // 2
    return {"title": title, "pos": np.stack([p, e], 1), "vel": np.stack([0 * p, ev], 1),
            "quat": q, "visible": seen}  # fmt: skip


def test_casestudy_figure_has_a_3d_and_a_top_view_per_case(tmp_path):
    fig = casestudy_figure([_case(title="a"), _case(150, "b")], 0.016)
    axes = fig.axes
    assert len(axes) == 4 and axes[0].name == "3d" and axes[1].name != "3d"
    assert "a: 3-D, 3.2 s" in axes[0].get_title() and "b: 3-D, 2.4 s" in axes[2].get_title()
    top = axes[1]
    # Arrows every 0.5 s: 200 steps → 7 per drone; FOV wedges every 2 s: 2.
    assert sum(len(q.U) for q in top.collections if isinstance(q, Quiver)) == 14
    assert len([p for p in top.patches if type(p).__name__ == "Wedge"]) == 2
    path = plot_casestudy(tmp_path / "c.png", [_case()], 0.016)
    assert path.stat().st_size > 20_000
    with pytest.raises(ValueError, match="visible"):
        casestudy_figure([{**_case(), "visible": np.ones(3, bool)}], 0.016)


def test_behaviours_cli_measures_a_run_and_draws_its_case(run, tmp_path, capsys):
    fig = tmp_path / "case.png"
    argv = ["behaviours", str(run), "--opponents", "tracker", "--episodes", "2", "--seed", "1"]
    assert main([*argv, "--json", "--figure", str(fig)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["learned"] == {"evader": str(run)} and out["episodes"] == 2
    [row] = out["pairings"]
    assert (row["pursuer"], row["evader"]) == ("scripted:tracker", LEARNED)
    assert len(row["episodes"]) == 2 and 0.0 <= row["summary"]["rear_fraction"] <= 1.0
    assert row["summary"]["duration_s"] <= STEPS * 0.016 + 1e-9
    names = [b["name"] for b in out["behaviours"]]
    assert names == [t.name for t in tactics.TACTICS]
    assert out["behaviours"][0]["pairings"][0]["opponent"] == "scripted:tracker"
    assert out["behaviours"][2]["pairings"] == []  # no learned pursuer in this run
    assert out["files"] == [str(fig)] and fig.stat().st_size > 20_000
    # The same measurement, for people: the table, the verdicts and the rules.
    assert main([*argv, "--markdown"]) == 0
    text = capsys.readouterr().out
    assert "| tracker | learned |" in text and "dash-and-flank (learned evader vs tracker)" in text
    assert "standoff distance: not measured (no learned pursuer)" in text
    assert "rule: rear-hemisphere share ≥ 10 %" in text


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--episodes", "0"], "--episodes = 0: must be in [1, 1024]"),
        (["--opponents", "tracker,nosuch"], "no scripted policy 'nosuch'"),
        (["--figure", "{tmp}/x.gif"], "the file must end in one of .png"),
    ],
)
def test_behaviours_cli_refuses_bad_input(run, tmp_path, capsys, extra, needle):
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    assert main(["behaviours", str(run), *extra]) == 2
    assert needle in capsys.readouterr().err


def test_behaviours_cli_refuses_what_is_not_a_run(tmp_path, capsys):
    assert main(["behaviours", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err
    assert main(["behaviours", str(tmp_path)]) == 2
    assert "neither a train run" in capsys.readouterr().err
    (tmp_path / "fig.png").write_bytes(b"precious")
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("role: evader\n")
    code = main(["behaviours", str(run_dir), "--figure", str(tmp_path / "fig.png")])
    assert code == 2 and "pass --force" in capsys.readouterr().err
    assert (tmp_path / "fig.png").read_bytes() == b"precious"


def test_final_policies_of_a_run_name_the_env_it_was_trained_in(run):
    sides, env = final_policies(run)
    assert list(sides) == ["evader"] and env.cfg.episode_steps == STEPS
