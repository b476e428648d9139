"""League core: PFSP priorities and sampling, win-rate bookkeeping, outcomes, pool, Nash solver."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import stats

from agilepe.config import ConfigError, field_docs
from agilepe.eval.nash import exploitability, solve_zero_sum
from agilepe.league import (
    LeagueConfig,
    Pool,
    WinRates,
    outcome,
    priority,
    sample_opponents,
    sampling_probs,
)
from agilepe.policies.pool import gather, newest_main

# ---------------------------------------------------------------- config, priority, sampling


def test_config_validates_and_documents_every_field():
    cfg = LeagueConfig()
    assert (cfg.priority, cfg.decay, cfg.min_games, cfg.pool_capacity) == ("linear", 0.99, 8, 32)
    assert set(field_docs(LeagueConfig)) == {f.name for f in dataclasses.fields(LeagueConfig)}
    for bad in ({"priority": "hardest"}, {"decay": 0.0}, {"pool_capacity": 1}, {"hard_power": 0}):
        with pytest.raises(ConfigError):
            LeagueConfig(**bad)


@pytest.mark.parametrize(
    "rule,power,expected",
    [
        ("linear", 2.0, [1.0, 0.75, 0.5, 0.0]),
        ("hard", 2.0, [1.0, 0.5625, 0.25, 0.0]),
        ("hard", 3.0, [1.0, 0.421875, 0.125, 0.0]),
        ("variance", 2.0, [0.0, 0.1875, 0.25, 0.0]),
        ("uniform", 2.0, [1.0, 1.0, 1.0, 1.0]),
    ],
)
def test_priority_hand_values(rule, power, expected):
    cfg = LeagueConfig(priority=rule, hard_power=power)
    np.testing.assert_allclose(priority([0.0, 0.25, 0.5, 1.0], cfg), expected, atol=1e-15)


def test_priority_rejects_rates_outside_unit_interval():
    for bad in ([1.5], [-0.1], [np.nan]):
        with pytest.raises(ValueError):
            priority(bad, LeagueConfig())


def test_floor_keeps_beaten_members_reachable():
    games = [100, 100]
    # Linear: a member beaten every time has f = 0, lifted to the floor 0.02.
    p = sampling_probs([1.0, 0.0], games, LeagueConfig(priority_floor=0.02))
    np.testing.assert_allclose(p, [0.02 / 1.02, 1.0 / 1.02], rtol=1e-14)
    p = sampling_probs([1.0, 0.0], games, LeagueConfig(priority_floor=0.0))
    np.testing.assert_array_equal(p, [0.0, 1.0])
    # No floor and every weight 0: fall back to uniform instead of dividing by zero.
    p = sampling_probs([1.0, 1.0], games, LeagueConfig(priority_floor=0.0))
    np.testing.assert_array_equal(p, [0.5, 0.5])


def test_sampling_probs_treat_few_games_as_prior():
    cfg = LeagueConfig(priority="linear", prior=0.5, min_games=8, priority_floor=0.0)
    p = sampling_probs([1.0, 1.0, 0.5], [7, 8, 100], cfg)
    np.testing.assert_allclose(p, [0.5, 0.0, 0.5])


def test_exclude():
    cfg = LeagueConfig(priority="uniform")
    p = sampling_probs([0.3] * 4, [50] * 4, cfg, exclude={2})
    np.testing.assert_allclose(p, [1 / 3, 1 / 3, 0.0, 1 / 3])
    with pytest.raises(ValueError, match="excluded"):
        sampling_probs([0.3] * 2, [50] * 2, cfg, exclude=[0, 1])
    with pytest.raises(ValueError):
        sampling_probs([0.3] * 2, [50] * 2, cfg, exclude=[2])
    with pytest.raises(ValueError):
        sampling_probs([], [], cfg)


def _hand_f(rule, x):
    """f(x) written out independently of the module, floor 0.02 applied."""
    f = {"linear": 1 - x, "hard": (1 - x) ** 2, "variance": x * (1 - x), "uniform": 1.0}[rule]
    return max(f, 0.02)


@pytest.mark.parametrize("rule", ["linear", "hard", "variance", "uniform"])
@pytest.mark.parametrize("exclude", [None, {1}])
def test_sampling_frequencies_match_priorities(rule, exclude):
    cfg = LeagueConfig(priority=rule, hard_power=2.0, priority_floor=0.02, min_games=8)
    rates = [0.0, 0.2, 0.5, 0.8, 1.0, 0.9]
    games = [100, 100, 100, 100, 100, 3]  # the last counts as the prior 0.5
    xs = [0.0, 0.2, 0.5, 0.8, 1.0, 0.5]
    w = np.array([0.0 if exclude and i in exclude else _hand_f(rule, x) for i, x in enumerate(xs)])
    expected = w / w.sum()
    probs = sampling_probs(rates, games, cfg, exclude=exclude)
    np.testing.assert_allclose(probs, expected, rtol=1e-12)

    n = 100_000
    draws = sample_opponents(np.random.default_rng(1234), probs, n)
    assert draws.shape == (n,) and draws.dtype == np.int64
    counts = np.bincount(draws, minlength=len(rates))
    sigma = np.sqrt(n * expected * (1 - expected))
    assert np.all(np.abs(counts - n * expected) <= 4 * sigma + 1e-9), (counts, n * expected)
    keep = expected > 0
    assert stats.chisquare(counts[keep], n * expected[keep]).pvalue > 1e-4
    if exclude:
        assert counts[1] == 0


def test_sample_opponents_validates():
    rng = np.random.default_rng(0)
    assert sample_opponents(rng, [1.0], 0).shape == (0,)
    for bad in ([], [0.5, 0.4], [1.2, -0.2]):
        with pytest.raises(ValueError):
            sample_opponents(rng, bad, 3)


# ---------------------------------------------------------------- outcomes


def test_outcome_threshold_and_soft():
    rates = [0.0, 0.49, 0.5, 1.0]
    hard = LeagueConfig(win_threshold=0.5)
    np.testing.assert_array_equal(outcome(rates, hard, "pursuer"), [0, 0, 1, 1])
    np.testing.assert_array_equal(outcome(rates, hard, "evader"), [1, 1, 0, 0])
    np.testing.assert_array_equal(outcome(0.7, LeagueConfig(win_threshold=0.8), "pursuer"), 0)
    soft = LeagueConfig(soft_outcome=True)
    np.testing.assert_allclose(outcome(rates, soft, "pursuer"), rates)
    np.testing.assert_allclose(outcome(rates, soft, "evader"), [1.0, 0.51, 0.5, 0.0])
    with pytest.raises(ValueError):
        outcome(rates, hard, "referee")
    with pytest.raises(ValueError):
        outcome([1.2], hard, "pursuer")


# ---------------------------------------------------------------- win rates


def _cfg(**kw):
    base = dict(decay=0.5, prior=0.5, prior_games=0.0, min_games=0)
    return LeagueConfig(**{**base, **kw})


def test_decay_sequence_by_hand():
    wr = WinRates(_cfg(), n_members=1)
    # wins: 1 → 0.5·1 + 0 = 0.5 → 0.5·0.5 + 1 = 1.25; games: 1 → 1.5 → 1.75.
    for o, wins, games in [(1.0, 1.0, 1.0), (0.0, 0.5, 1.5), (1.0, 1.25, 1.75)]:
        wr.update([0], [o])
        assert (wr.wins[0], wr.games[0]) == (wins, games)
    rates, played = wr.estimate()
    assert rates[0] == pytest.approx(1.25 / 1.75, abs=1e-15) and played[0] == 3
    # The same three games in one batch (array order) give the same counts.
    batch = WinRates(_cfg(), n_members=2)
    batch.update([0, 0, 0], [1.0, 0.0, 1.0])
    np.testing.assert_array_equal(batch.wins, [1.25, 0.0])
    np.testing.assert_array_equal(batch.games, [1.75, 0.0])


def test_batch_update_equals_sequential_updates():
    rng = np.random.default_rng(5)
    idx, o = rng.integers(0, 4, 60), rng.random(60)
    one, seq = WinRates(_cfg(decay=0.9), n_members=4), WinRates(_cfg(decay=0.9), n_members=4)
    one.update(idx, o)
    for i, x in zip(idx, o):
        seq.update([i], [x])
    np.testing.assert_allclose(one.wins, seq.wins, rtol=1e-12)
    np.testing.assert_allclose(one.games, seq.games, rtol=1e-12)
    np.testing.assert_array_equal(one.played, np.bincount(idx, minlength=4))


def test_prior_below_min_games_then_pseudo_games():
    wr = WinRates(_cfg(decay=1.0, prior=0.5, prior_games=4.0, min_games=3), n_members=2)
    wr.update([0, 0], [1.0, 1.0])
    rates, played = wr.estimate()
    np.testing.assert_array_equal(rates, [0.5, 0.5])
    np.testing.assert_array_equal(played, [2, 0])
    wr.update([0], [1.0])
    # (3 wins + 0.5 · 4 pseudo-games) / (3 games + 4) = 5/7; member 1 unplayed keeps the prior.
    np.testing.assert_allclose(wr.estimate()[0], [5 / 7, 0.5], rtol=1e-15)


def test_pseudo_game_formula_with_decay():
    wr = WinRates(_cfg(decay=0.9, prior=0.3, prior_games=2.0), n_members=1)
    wr.update([0, 0], [0.0, 1.0])
    # wins = 0.9·0 + 1 = 1; games = 0.9·1 + 1 = 1.9; x = (1 + 0.6) / (1.9 + 2).
    assert wr.estimate()[0][0] == pytest.approx(1.6 / 3.9, rel=1e-14)


def test_add_and_remove_member_reindex():
    wr = WinRates(_cfg(), n_members=3)
    wr.update([0, 1, 2, 2], [0.0, 1.0, 1.0, 1.0])
    assert wr.add_member() == 3
    wr.remove_member(1)
    assert wr.size == 3
    np.testing.assert_array_equal(wr.wins, [0.0, 1.5, 0.0])
    np.testing.assert_array_equal(wr.played, [1, 2, 0])
    wr.update([2], [1.0])  # the added member, now index 2
    np.testing.assert_array_equal(wr.played, [1, 2, 1])
    with pytest.raises(ValueError):
        wr.remove_member(3)


def test_update_validates():
    wr = WinRates(_cfg(), n_members=2)
    for idx, o in (([2], [1.0]), ([-1], [1.0]), ([0], [1.5]), ([0, 1], [1.0]), ([0.5], [1.0])):
        with pytest.raises(ValueError):
            wr.update(idx, o)
    wr.update([], [])
    assert wr.played.sum() == 0


def test_state_dict_round_trip_bit_for_bit():
    cfg = _cfg(decay=0.97, prior_games=3.0)
    wr = WinRates(cfg, role="evader", n_members=3)
    rng = np.random.default_rng(9)
    wr.update(rng.integers(0, 3, 40), rng.random(40))
    back = WinRates.from_state_dict(json.loads(json.dumps(wr.state_dict())), cfg)
    assert back.role == "evader"
    for a, b in ((wr.wins, back.wins), (wr.games, back.games), (wr.played, back.played)):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    wr.update([1], [0.25])
    back.update([1], [0.25])
    assert wr.estimate()[0].tobytes() == back.estimate()[0].tobytes()


# ---------------------------------------------------------------- pool


def _params(v: float) -> dict:
    return {
        "dense": {
            "kernel": jnp.full((3, 2), v, jnp.float32),
            "bias": jnp.full((2,), v, jnp.float32),
        },
        "step": jnp.asarray(int(v), jnp.int32),
    }


def _meta(i: int) -> dict:
    return {
        "name": f"m{i}",
        "iteration": i,
        "frames": 1000 * i,
        "curriculum": {"level": i},
        "parent": f"m{i - 1}" if i else None,
    }


def _slot_values(pool: Pool) -> list[float]:
    return [float(v) for v in pool.params["dense"]["bias"][:, 0]]


def test_pool_fills_pads_then_evicts_oldest_but_slot_zero():
    pool = Pool.create(_params(0.0), capacity=4)
    shapes = jax.tree.map(lambda p: (p.shape, p.dtype), pool.params)
    assert pool.size == 0 and pool.next_eviction() is None
    assert pool.add(_params(10.0), _meta(0)) == 0
    assert _slot_values(pool) == [10.0] * 4  # padding copies slot 0
    assert pool.add(_params(1.0), _meta(1)) == 1
    assert _slot_values(pool) == [10.0, 1.0, 10.0, 10.0]
    for i in (2, 3):
        assert pool.add(_params(float(i)), _meta(i)) == i
    assert pool.full and pool.next_eviction() == 1
    assert pool.add(_params(4.0), _meta(4)) == 3
    assert pool.names() == ["m0", "m2", "m3", "m4"]
    assert _slot_values(pool) == [10.0, 2.0, 3.0, 4.0]
    assert pool.add(_params(5.0), _meta(5)) == 3
    assert pool.names() == ["m0", "m3", "m4", "m5"]
    assert _slot_values(pool) == [10.0, 3.0, 4.0, 5.0]
    assert [int(s) for s in pool.params["step"]] == [10, 3, 4, 5]
    assert pool.members()[2] == _meta(4) and pool.index_of("m5") == 3
    assert jax.tree.map(lambda p: (p.shape, p.dtype), pool.params) == shapes


def test_the_final_member_is_the_newest_main_one_not_an_exploiters():
    pool = Pool.create(_params(0.0), capacity=4)
    for i, name in enumerate(["iter0", "iter1", "exploit1"]):
        pool.add(_params(float(i)), {"name": name})
    assert pool.final_slot() == 1 and newest_main(pool.names()) == "iter1"
    pool.add(_params(3.0), {"name": "iter2"})
    assert pool.final_slot() == 3
    assert newest_main(["exploit1"]) == "exploit1"  # only exploiters: the newest of them


def test_pool_metadata_is_copied():
    pool = Pool.create(_params(0.0), capacity=2)
    meta = _meta(0)
    pool.add(_params(0.0), meta)
    meta["curriculum"]["level"] = 99
    pool.members()[0]["curriculum"]["level"] = 98
    assert pool.members()[0]["curriculum"] == {"level": 0}


def test_pool_rejects_bad_members():
    pool = Pool.create(_params(0.0), capacity=3)
    pool.add(_params(0.0), _meta(0))
    with pytest.raises(ValueError, match="already"):
        pool.add(_params(1.0), _meta(0))
    wrong_shape = {**_params(1.0), "step": jnp.zeros((2,), jnp.int32)}
    wrong_dtype = {**_params(1.0), "step": jnp.asarray(1.0, jnp.float32)}
    for bad in (wrong_shape, wrong_dtype, {"dense": _params(1.0)["dense"]}):
        with pytest.raises(ValueError, match="structure"):
            pool.add(bad, _meta(1))
    with pytest.raises(ValueError):
        pool.add(_params(1.0), {"iteration": 1})
    with pytest.raises(ValueError):
        Pool.create(_params(0.0), capacity=1)


def test_gather_selects_each_arenas_opponent_under_vmap():
    pool = Pool.create(_params(0.0), capacity=4)
    for i in range(3):
        pool.add(_params(float(i + 1)), _meta(i))
    index = jnp.array([2, 0, 1, 1, 2])
    batch = gather(pool.params, index)
    np.testing.assert_array_equal(batch["dense"]["bias"][:, 0], [3.0, 1.0, 2.0, 2.0, 3.0])
    np.testing.assert_array_equal(
        gather(pool.params, 1)["dense"]["kernel"], _params(2.0)["dense"]["kernel"]
    )
    traces = []

    @jax.jit
    def forward(pool_params, index, x):
        traces.append(1)  # runs once per compilation

        def one(i, xi):
            p = gather(pool_params, i)["dense"]
            return xi @ p["kernel"] + p["bias"]

        return jax.vmap(one)(index, x)

    x = jnp.arange(15.0, dtype=jnp.float32).reshape(5, 3)
    out = forward(pool.params, index, x)
    want = np.stack(
        [np.asarray(x[k]) @ np.full((3, 2), v) + v for k, v in enumerate([3, 1, 2, 2, 3])]
    )
    np.testing.assert_allclose(out, want, rtol=1e-6)
    pool.add(_params(9.0), _meta(3))
    pool.add(_params(8.0), _meta(4))  # evicts: the shapes stay, so no retrace
    forward(pool.params, index, x).block_until_ready()
    assert len(traces) == 1


def test_pool_state_restore_bit_for_bit():
    pool = Pool.create(_params(0.0), capacity=3)
    rng = np.random.default_rng(3)
    for i in range(4):
        p = jax.tree.map(lambda a: jnp.asarray(rng.standard_normal(a.shape), a.dtype), _params(0.0))
        pool.add(p, _meta(i))
    params, meta = pool.state()
    host = jax.tree.map(np.asarray, params)  # as a checkpoint would hold them
    back = Pool.restore(host, json.loads(json.dumps(meta)), capacity=3)
    assert back.size == pool.size and back.members() == pool.members()
    same = jax.tree.map(
        lambda a, b: a.dtype == b.dtype and np.asarray(a).tobytes() == np.asarray(b).tobytes(),
        pool.params,
        back.params,
    )
    assert all(jax.tree.leaves(same))
    pool.add(_params(7.0), _meta(7))
    back.add(_params(7.0), _meta(7))
    assert back.names() == pool.names() == ["m0", "m3", "m7"]
    with pytest.raises(ValueError):
        Pool.restore(host, meta, capacity=4)


# ---------------------------------------------------------------- Nash


# Row 2 of DOMINATED is strictly below row 0; its column 2 pays 0.5 > 7/15 whatever the row
# mixes, so the evader avoids it and the 2×2 game MIXED remains. MIXED by hand: the row mixes p
# on row 0 so both columns pay alike, 0.8p + 0.3(1−p) = 0.2p + 0.6(1−p) → p = (0.6 − 0.3) /
# ((0.8 − 0.2) + (0.6 − 0.3)) = 1/3; the column q on column 0, 0.8q + 0.2(1−q) = 0.3q + 0.6(1−q)
# → q = (0.6 − 0.2) / ((0.8 − 0.3) + (0.6 − 0.2)) = 4/9; value 0.2 + 0.6q = 7/15.
MIXED = [[0.8, 0.2], [0.3, 0.6]]
DOMINATED = [[0.8, 0.2, 0.5], [0.3, 0.6, 0.5], [0.2, 0.1, 0.3]]
RPS = (0.5 + 0.5 * np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]])).tolist()


@pytest.mark.parametrize(
    "payoff,value,row,col,row_support,col_support",
    [
        ([[1.0, 0.0], [0.0, 1.0]], 0.5, [0.5, 0.5], [0.5, 0.5], [0, 1], [0, 1]),  # pennies
        (MIXED, 7 / 15, [1 / 3, 2 / 3], [4 / 9, 5 / 9], [0, 1], [0, 1]),
        # Pure saddle: A[0,0] = 0.5 is the minimum of its row and the maximum of its column.
        ([[0.5, 0.7], [0.2, 0.9]], 0.5, [1, 0], [1, 0], [0], [0]),
        (RPS, 0.5, [1 / 3] * 3, [1 / 3] * 3, [0, 1, 2], [0, 1, 2]),
        (DOMINATED, 7 / 15, [1 / 3, 2 / 3, 0], [4 / 9, 5 / 9, 0], [0, 1], [0, 1]),
    ],
)
def test_nash_hand_solved(payoff, value, row, col, row_support, col_support):
    res = solve_zero_sum(payoff)
    assert res.value == pytest.approx(value, abs=1e-9)
    np.testing.assert_allclose(res.row_strategy, row, atol=1e-9)
    np.testing.assert_allclose(res.col_strategy, col, atol=1e-9)
    np.testing.assert_array_equal(res.row_support, row_support)
    np.testing.assert_array_equal(res.col_support, col_support)


def test_nash_rejects_bad_payoff():
    for bad in ([0.5, 0.5], np.zeros((0, 3)), [[0.5, np.nan]], [[np.inf]]):
        with pytest.raises(ValueError):
            solve_zero_sum(bad)


def test_exploitability_of_non_equilibrium():
    pennies = [[1.0, 0.0], [0.0, 1.0]]
    # Row best response to column (1, 0) earns 1; column best response to row (1, 0) gives 0.
    assert exploitability(pennies, [1, 0], [1, 0]) == 1.0
    assert exploitability(pennies, [0.5, 0.5], [0.5, 0.5]) == 0.0
    with pytest.raises(ValueError):
        exploitability(pennies, [0.6, 0.6], [0.5, 0.5])


_entries = st.one_of(
    st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=False), st.sampled_from([0.0, 0.5, 1.0])
)


@settings(max_examples=150, deadline=None)
@given(
    hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, max_side=6), elements=_entries)
)
def test_nash_property_random_games(payoff):
    res = solve_zero_sum(payoff)
    maxmin, minmax = payoff.min(axis=1).max(), payoff.max(axis=0).min()
    assert maxmin - 1e-9 <= res.value <= minmax + 1e-9
    for s in (res.row_strategy, res.col_strategy):
        assert np.all(s >= 0) and s.sum() == pytest.approx(1.0, abs=1e-12)
    # Neither player gains by deviating to any pure strategy.
    assert np.all(res.row_strategy @ payoff >= res.value - 1e-6)
    assert np.all(payoff @ res.col_strategy <= res.value + 1e-6)
    assert exploitability(payoff, res.row_strategy, res.col_strategy) <= 1e-6
