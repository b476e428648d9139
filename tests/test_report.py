"""`agilepe report`: the per-iteration table and the in-FOV curves across seeds, on hand-made
league directories (known metrics, so the mean and band are known)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agilepe.cli import main
from agilepe.config import ConfigError, dump_yaml
from agilepe.league.commands import load_league_config
from agilepe.league.report import seed_curves, trailing_mean


def fake_league(path, regime, seed, fov, frames_per_iter=1000):
    """A league directory with its config, two rounds and one metrics row per iteration."""
    path.mkdir(parents=True)
    dump_yaml(load_league_config("quick", regime, [f"train.seed={seed}"]), path / "league.yaml")
    rows = [
        {"step": i + 1, "pursuer/frames": (i + 1) * frames_per_iter, "pursuer/step_in_fov": v}
        for i, v in enumerate(fov)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    rounds = [
        {
            "round": r,
            "pursuer": {
                "opponent": "scripted:flee",
                "in_fov_rate": 0.9 - 0.1 * r,
                "out_of_bounds": 0.05 * r,
                "episodes": 16,
            },
            "evader": {
                "opponent": "scripted:pn",
                "in_fov_rate": 0.6 + 0.1 * r,
                "out_of_bounds": 0.0,
                "episodes": 16,
            },
        }
        for r in range(2)
    ]
    (path / "rounds.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rounds))
    return path


def test_trailing_mean():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(trailing_mean(y, 2), [1.0, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(trailing_mean(y, 1), y)
    np.testing.assert_allclose(trailing_mean(y, 10), [1.0, 1.5, 2.0, 2.5])


def test_seed_curves_mean_and_band(tmp_path):
    a = fake_league(tmp_path / "a", "sp", 0, [0.2] * 20)
    b = fake_league(tmp_path / "b", "sp", 1, [0.6] * 20)
    c = seed_curves([a, b], points=5, smooth=3)
    np.testing.assert_allclose(c["mean"], 0.4)
    np.testing.assert_allclose(c["std"], 0.2)
    np.testing.assert_allclose(c["min"], 0.2)
    np.testing.assert_allclose(c["max"], 0.6)
    assert c["frames"][0] == 1000 and c["frames"][-1] == 20_000


def test_seed_curves_cut_to_the_shortest_run(tmp_path):
    a = fake_league(tmp_path / "a", "sp", 0, list(np.linspace(0, 1, 11)))
    b = fake_league(tmp_path / "b", "sp", 1, [0.5] * 31)
    c = seed_curves([a, b], points=11, smooth=1)
    assert c["frames"][-1] == 11_000
    np.testing.assert_allclose(np.asarray(c["curves"])[0], np.linspace(0, 1, 11), atol=1e-12)


def test_report_cli_tables_curves_and_errors(tmp_path, capsys):
    runs = [
        fake_league(tmp_path / f"sp{s}", "sp", s, list(0.5 + 0.1 * np.sin(np.arange(40) + s)))
        for s in range(3)
    ]
    runs.append(fake_league(tmp_path / "pfsp0", "pfsp", 0, [0.7] * 40))
    assert main(["report", *map(str, runs)]) == 0
    text = capsys.readouterr().out
    assert "SP training in-FOV rate across 3 seed(s)" in text
    assert "PFSP training in-FOV rate across 1 seed(s)" in text
    assert "| pursuer k vs scripted:flee | — | 0.90 (0 %) | 0.80 (5 %) |" in text
    assert (tmp_path / "curves.png").stat().st_size > 10_000
    stored = json.loads((tmp_path / "curves.json").read_text())
    assert stored["sp"]["runs"] == [str(r) for r in runs[:3]]
    assert (tmp_path / "report.md").read_text().startswith("## ")
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "nothing: no such directory" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="no league iterations"):
        seed_curves([fake_league(tmp_path / "empty", "sp", 0, [])])


def test_tables_have_the_scripted_column_cis_sp_progress_and_side_by_side_heatmaps(tmp_path):
    from agilepe.league.report import report_markdown

    def league(name, regime):
        d = fake_league(tmp_path / name, regime, 0, [0.5] * 4)
        rounds = [json.loads(x) for x in (d / "rounds.jsonl").read_text().splitlines()]
        ci = {"in_fov_ci95": 0.03, "pursuer_du": 0.12, "evader_du": 0.34}
        rounds[0]["scripted"] = {"in_fov_rate": 0.93, "in_fov_ci95": 0.01, "out_of_bounds": 0.0}
        for i, r in enumerate(rounds):
            r["name"] = ["iter0", "refined"][i]
            for role in ("pursuer", "evader"):
                r[role].update(ci, frames=2_000_000 * i)
        (d / "rounds.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rounds))
        return d

    fsp, pfsp, sp = league("fsp", "fsp"), league("pfsp", "pfsp"), league("sp", "sp")
    text = report_markdown(fsp, "fsp")
    assert "| Iter. | Scr. | 0 | refined |" in text
    assert "| pursuer k vs scripted:flee | 0.93 ± 0.01 (0 %) | 0.90 ± 0.03 (0 %) |" in text
    assert "Scr.: scripted:pn vs scripted:flee" in text
    assert "refined: pursuer 0.120, evader 0.340" in text
    assert "| League frames per role | Scr. | 0.0 M | 2.0 M |" in report_markdown(sp, "sp")
    for d, regime in ((fsp, "FSP"), (pfsp, "PFSP")):
        m = {"rows": ["iter0", "iter1"], "cols": ["iter0", "flee"], "episodes": 8}
        m["matrix"] = [[0.5, 0.9], [0.7, 0.8]] if regime == "FSP" else [[0.2, 0.4], [0.6, 0.1]]
        (d / "payoff.json").write_text(json.dumps(m))
    out = tmp_path / "out"
    assert main(["report", str(pfsp), str(fsp), "--out", str(out)]) == 0
    png = out / "payoffs.png"
    assert png.exists() and png.stat().st_size > 10_000
    assert "payoffs.png" in (out / "report.md").read_text()
