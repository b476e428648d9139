"""benchmarks/regimes_seeds.py: per-league figures from hand-made generalization and
exploit files, and their mean ± std over seeds."""

import json

import numpy as np
import pytest
import yaml


def _row(run, member, role, opponent, fov, oob=0.0, dynamics="nominal"):
    side = "pursuer_oob" if role == "pursuer" else "evader_oob"
    other = "evader_oob" if role == "pursuer" else "pursuer_oob"
    return {
        "run": run,
        "member": member,
        "role": role,
        "dynamics": dynamics,
        "opponent": opponent,
        "in_fov_rate": fov,
        "in_fov_ci95": 0.01,
        side: oob,
        other: 0.0,
    }


def _league(tmp_path, name, regime, seed):
    run = tmp_path / name
    run.mkdir()
    (run / "league.yaml").write_text(yaml.safe_dump({"regime": regime, "train": {"seed": seed}}))
    return str(run)


@pytest.fixture
def files(tmp_path):
    """Two seeds of one regime: seed 0 beats the best script against one of two evaders and
    leaves in 10 % of one randomized pairing; seed 1 has a warm-up and an exploit file."""
    base = [
        # best scripted pursuer: 0.8 vs flee, 0.6 vs hover; best scripted evader vs pn: 0.5
        {"member": "scripted:pn", "role": "pursuer", "dynamics": "nominal",
         "opponent": "scripted:flee", "in_fov_rate": 0.8},
        {"member": "scripted:pn", "role": "pursuer", "dynamics": "nominal",
         "opponent": "scripted:hover", "in_fov_rate": 0.5},
        {"member": "scripted:tracker", "role": "pursuer", "dynamics": "nominal",
         "opponent": "scripted:hover", "in_fov_rate": 0.6},
        {"member": "scripted:tracker", "role": "pursuer", "dynamics": "randomized",
         "opponent": "scripted:flee", "in_fov_rate": 0.1},  # other dynamics: ignored
    ]  # fmt: skip
    r0, r1 = _league(tmp_path, "a", "fsp", 0), _league(tmp_path, "b", "fsp", 1)
    g0 = [
        _row(r0, "refined", "pursuer", "scripted:flee", 0.9),
        _row(r0, "refined", "pursuer", "scripted:hover", 0.4),
        _row(r0, "refined", "pursuer", "external:flank", 0.3),
        _row(r0, "refined", "pursuer", "scripted:flee", 0.2, oob=0.1, dynamics="randomized"),
        _row(r0, "refined", "evader", "scripted:pn", 0.4),
    ]
    g1 = [
        _row(r1, "iter0", "pursuer", "scripted:flee", 0.5),
        _row(r1, "iter0", "pursuer", "scripted:hover", 0.5),
        _row(r1, "refined", "pursuer", "scripted:flee", 0.7),
        _row(r1, "refined", "pursuer", "scripted:hover", 0.7),
        _row(r1, "refined", "pursuer", "external:flank", 0.5),
        _row(r1, "refined", "evader", "scripted:pn", 0.6, oob=0.02),
    ]
    paths = []
    for i, rows in enumerate((g0, g1)):
        p = tmp_path / f"gen{i}.json"
        p.write_text(
            json.dumps({"episodes": 4, "seed": 0, "rows": rows, "scripted_pursuers": base})
        )
        paths.append(str(p))
    x = []
    for i, (payoff, out) in enumerate(((0.2, 0.5), (0.4, 0.1))):
        p = tmp_path / f"x{i}.json"
        d = {"target": f"{r1}@pursuer:refined", "exploit_payoff": payoff, "pursuer_oob": out}
        p.write_text(json.dumps({**d, "evader_oob": 0.9}))  # the exploiter's own: not counted
        x.append(str(p))
    return paths, x


def test_each_league_is_scored_against_the_best_scripts(benchmark, files):
    bench = benchmark("regimes_seeds")
    rows = {(r["seed"], r["role"], r["member"]): r for r in bench.collect(*files)}
    p0 = rows[(0, "pursuer", "refined")]
    assert p0["regime"] == "fsp"
    assert p0["vs_scripts"] == pytest.approx(0.65)  # registered evaders only, nominal only
    assert p0["at_best"] == "1/2"  # 0.9 ≥ 0.8 against flee, 0.4 < 0.6 against hover
    assert p0["oob_mean"] == pytest.approx(100 * 0.1 / 4)  # every pairing, both dynamics
    assert p0["oob_worst"] == pytest.approx(10.0)
    assert p0["flank"] == 0.3 and p0["exploit"] is None
    assert rows[(0, "evader", "refined")]["at_best"] == "1/1"  # holds pn to 0.4 < 0.5
    assert rows[(1, "evader", "refined")]["at_best"] == "0/1"
    # Two exploiters: the better one's payoff, and the most exits either drove the target to.
    assert rows[(1, "pursuer", "refined")]["exploit"] == pytest.approx(0.4)
    assert rows[(1, "pursuer", "refined")]["exploit_oob"] == pytest.approx(50.0)
    assert rows[(1, "pursuer", "iter0")]["regime"] == "any"


def test_seeds_pool_to_mean_and_std(benchmark, files):
    bench = benchmark("regimes_seeds")
    pools = {(p["role"], p["member"]): p for p in bench.pooled(bench.collect(*files))}
    final = pools[("pursuer", "final")]
    assert final["seeds"] == [0, 1] and final["at_best"] == "1/2+1/2"
    assert final["vs_scripts"]["mean"] == pytest.approx(0.675)
    assert final["vs_scripts"]["std"] == pytest.approx(np.std([0.65, 0.7], ddof=1))
    assert final["exploit"]["mean"] == pytest.approx(0.4)  # only seed 1 was exploited
    assert np.isnan(pools[("pursuer", "warm-up")]["vs_scripts"]["std"])  # one seed
    text = bench.markdown(bench.collect(*files), bench.pooled(bench.collect(*files)))
    assert "| pursuer | final | fsp | 0,1 | 0.68 ± 0.04 | 1/2+1/2 |" in text
    assert "| pursuer | warm-up | any | 1 | 0.50 | 0/2 |" in text  # one seed: no ± nan


def test_a_moved_run_is_named(benchmark, files, tmp_path):
    bench = benchmark("regimes_seeds")
    (tmp_path / "a" / "league.yaml").unlink()
    with pytest.raises(SystemExit, match="no league.yaml"):
        bench.collect(*files)


def test_a_variant_label_keeps_two_configs_of_one_regime_apart(benchmark, files):
    bench = benchmark("regimes_seeds")
    rows = bench.collect(*files, {"/b": "fsp-soft"})  # run b (seed 1) is the other config
    labels = {(r["seed"], r["member"]): r["regime"] for r in rows if r["role"] == "pursuer"}
    assert labels == {(0, "refined"): "fsp", (1, "refined"): "fsp-soft", (1, "iter0"): "any"}


def test_an_unfinished_or_foreign_file_is_named(benchmark, files, tmp_path):
    bench = benchmark("regimes_seeds")
    gen, x = files
    (tmp_path / "empty.json").write_text("")
    with pytest.raises(SystemExit, match="empty.json: not JSON"):
        bench.collect(gen, [*x, str(tmp_path / "empty.json")])
    with pytest.raises(SystemExit, match="x0.json: no 'rows'"):
        bench.collect([x[0]], [])
