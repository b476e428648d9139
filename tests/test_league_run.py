"""The league loop: in-jit opponent draws, isolation of frozen opponents, pools across
resume, cross-evaluation against the scripted table, the CLI."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.cli import main
from agilepe.env import EnvConfig, PursuitEvasion, batch_reset
from agilepe.env.pursuit_evasion import ADDED_STATE
from agilepe.eval.crosseval import leavers, leavers_line, payoff_matrix, payoff_of_policies
from agilepe.eval.match import play
from agilepe.eval.table import scripted_table
from agilepe.league.commands import load_league_config
from agilepe.league.matchmaking import WinRates, sampling_probs
from agilepe.league.pool import Pool
from agilepe.league.run import LeagueRun, Side, load_pools, read_rounds
from agilepe.policies.learned import LearnedPolicy, policy_params
from agilepe.policies.networks import NetworkConfig
from agilepe.policies.pool import MixedOpponent, PoolOpponent
from agilepe.policies.scripted import resolve
from agilepe.rl import checkpoint as C
from agilepe.rl import ppo
from agilepe.rl.config import PPOConfig
from agilepe.rl.curriculum import Plateau
from agilepe.rl.learner import IterationValues
from agilepe.rl.run import curriculum_end
from agilepe.rl.train import Trainer

NET = NetworkConfig(actor_hidden=(16,), critic_hidden=(16,))
PPO = PPOConfig(num_envs=8, num_steps=8, minibatches=2, epochs=1)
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
    "checkpoint_every=1",
    "train.tensorboard=false",
    "train.evader_opponent=scripted:flee",  # one script compiles faster than the population
    "train.pursuer_opponent=scripted:pn",
    "league.exploiter=none",  # the presets' exploiter compiles a third trainer: tested alone
]


@pytest.fixture(scope="module")
def env():
    return PursuitEvasion(EnvConfig())


def member(env, key, bias=None):
    ts = ppo.init_train_state(key, env.obs_dim, env.global_state_dim, 4, NET, PPO, 1)
    p = policy_params(ts)
    if bias is not None:  # a constant output: every action saturates at the same clip
        actor = jax.tree.map(lambda x: x, p["actor"])
        p = {**p, "actor": _set_bias(actor, bias)}
    return p


def _set_bias(tree, bias):
    """Zero every kernel of the mean head and set its bias (the last Dense with 4 outputs)."""

    def fix(path, x):
        names = [getattr(k, "key", str(k)) for k in path]
        if x.shape[-1:] == (4,) and "log_std" not in names[-1]:
            return jnp.full_like(x, bias) if names[-1] == "bias" else jnp.zeros_like(x)
        return x

    return jax.tree_util.tree_map_with_path(fix, tree)


def test_pool_opponent_draws_follow_probs_and_hold_until_done(env):
    opp = PoolOpponent(LearnedPolicy("evader", NET, PPO, deterministic=False))
    pool = Pool.create(member(env, jax.random.PRNGKey(0)), 4)
    for i in range(3):
        pool.add(member(env, jax.random.PRNGKey(i)), {"name": f"m{i}"})
    probs = jnp.array([0.5, 0.3, 0.2, 0.0])
    b = 20_000
    obs = jnp.zeros((b, env.num_agents, env.obs_dim))
    mem = opp.init(jax.random.PRNGKey(1), env, b)
    act = jax.jit(lambda p, k, m: opp.act(p, env, k, obs, None, m))
    _, mem = act({"pool": pool.params, "probs": probs}, jax.random.PRNGKey(2), mem)
    freq = np.bincount(np.asarray(mem["index"]), minlength=4) / b
    sigma = np.sqrt(np.asarray(probs) * (1 - np.asarray(probs)) / b)
    assert np.all(np.abs(freq - np.asarray(probs)) <= 4 * sigma + 1e-12)
    assert freq[3] == 0.0
    # No episode ended: every arena keeps its member, whatever the new probabilities.
    _, kept = act(
        {"pool": pool.params, "probs": jnp.array([0.0, 0.0, 1.0, 0.0])}, jax.random.PRNGKey(3), mem
    )
    np.testing.assert_array_equal(kept["index"], mem["index"])
    done = jnp.arange(b) < b // 2
    mem2 = opp.reset_done(None, env, done, kept)
    _, redrawn = act(
        {"pool": pool.params, "probs": jnp.array([0.0, 0.0, 1.0, 0.0])}, jax.random.PRNGKey(4), mem2
    )
    idx = np.asarray(redrawn["index"])
    assert np.all(idx[: b // 2] == 2)
    np.testing.assert_array_equal(idx[b // 2 :], np.asarray(mem["index"])[b // 2 :])


def test_frozen_opponent_reaches_the_learner_only_through_the_environment(env):
    """Two opponents whose raw actions differ (+5 vs +50) but clip to the same command leave
    the learner's update bit-identical; an opponent that flies differently (−5) does not."""
    opp = PoolOpponent(LearnedPolicy("evader", NET, PPO, deterministic=True))
    trainer = Trainer(env, "pursuer", opp, NET, PPO, 10)
    carry = trainer.init(jax.random.PRNGKey(0))
    cur = IterationValues(*(jnp.float32(x) for x in (np.pi, 0.0, 1.0, 0.05)))

    def learner_after(bias):
        pool = Pool.create(member(env, jax.random.PRNGKey(5), bias), 2)
        pool.add(member(env, jax.random.PRNGKey(5), bias), {"name": "m"})
        params = {"pool": pool.params, "probs": jnp.array([1.0, 0.0])}
        out, _ = trainer.iteration(carry, cur, params)
        return jax.tree.leaves(out.train.actor_params)

    a, b, c = learner_after(5.0), learner_after(50.0), learner_after(-5.0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, z) for x, z in zip(a, c))


def test_league_config_validation():
    with pytest.raises(Exception, match="regime"):
        load_league_config("quick", None, ["regime=chaos"])
    with pytest.raises(Exception, match="must be even"):
        load_league_config("quick", None, ["train.ppo.num_envs=31", "train.ppo.minibatches=1"])
    cfg = load_league_config("paper", "fsp")
    assert cfg.regime == "fsp" and cfg.train.ppo.num_envs == 2048


@pytest.mark.parametrize("regime", [pytest.param("sp", marks=pytest.mark.slow), "pfsp"])
def test_league_rounds_pools_and_resume(tmp_path, regime):
    # SP's joint rollout runs on every arena: 512 frames per role and iteration, twice a split
    # regime's, so its rounds get twice the frames to keep the same iteration layout.
    # PFSP here also mixes in the scripted opponent and pulls towards the warm-up magnet: the
    # scripts' memory and the magnet (rebuilt from the warm-up) must survive resume too, and
    # so must its evader exploiter, whose snapshots join the evader pool after each round.
    split = ["league.scripted_share=0.25", "league.magnet=0.5", "league.exploiter=evader"]
    split += ["league.exploiter_init=fresh"]  # its own curriculum state must resume too
    sets = TINY + (["round_frames=1024"] if regime == "sp" else split)
    cfg = load_league_config("quick", regime, sets)
    ref = LeagueRun.create(cfg, tmp_path / "ref")
    ref.train()
    assert ref.done and ref.round == 3  # two rounds, then the refinement of the finals
    mains = ["iter0", "iter1", "iter2", "refined"]
    exploited = ["iter0", "iter1", "exploit1", "iter2", "exploit2", "refined"]
    assert ref.pools["pursuer"].names() == mains
    assert ref.pools["evader"].names() == (exploited if regime == "pfsp" else mains)
    for role in ("pursuer", "evader"):
        assert ref.pools[role].members()[-1]["parent"] == "iter2"
    rounds = read_rounds(ref.run_dir)
    assert [r["round"] for r in rounds] == [0, 1, 2, 3] and rounds[-1]["name"] == "refined"
    cut = LeagueRun.create(cfg, tmp_path / "cut")
    cut.train(max_iterations=3)  # round 1 ends at iteration 2 (2 iterations of round frames)
    back = LeagueRun.resume(tmp_path / "cut")
    assert back.round == 1 and back.iteration == 3
    for role in ("pursuer", "evader"):
        assert back.pools[role].members() == cut.pools[role].members()
        for x, y in zip(
            jax.tree.leaves(back.pools[role].params), jax.tree.leaves(cut.pools[role].params)
        ):
            np.testing.assert_array_equal(x, y)
    back.train()
    for role in ("pursuer", "evader"):
        for x, y in zip(
            jax.tree.leaves(back.pools[role].params), jax.tree.leaves(ref.pools[role].params)
        ):
            np.testing.assert_array_equal(x, y)
    if regime == "pfsp":
        assert back.sides["pursuer"].win_rates.size == 6  # the exploiter's two snapshots too
        assert back.sides["evader"].exploiter_frames == 2 * 512  # the rounds, not the refinement
        assert back.sides["evader"].exploiter_curriculum.frames == 2 * 512
        assert back.sides["pursuer"].exploiter_curriculum is None
        parents = {m["name"]: m["parent"] for m in back.pools["evader"].members()}
        assert (parents["exploit1"], parents["exploit2"]) == (None, "exploit1")  # fresh
        pool = back.pools["evader"]
        x1, x2, e1 = (
            pool.member_params(pool.index_of(n)) for n in ("exploit1", "exploit2", "iter1")
        )
        # The exploiter learns apart from the main evader, onward from round to round.
        assert not _same(x1["actor"], e1["actor"]) and not _same(x1["actor"], x2["actor"])
        # Its one opponent is the pursuer's current learner, passed whole to its trainer.
        seen, strategy = [], back.strategy
        trainer = strategy.exploiters["evader"]
        assert trainer.opponent.role == "pursuer" and not isinstance(trainer.opponent, PoolOpponent)
        strategy.exploiters["evader"] = SimpleNamespace(
            iteration=lambda c, v, p: (seen.append(p), trainer.iteration(c, v, p))[1]
        )
        strategy.exploiter_step({"evader": back.values()})
        assert _same(seen[0], policy_params(back.train_state("pursuer")))
        # Each learner's magnet is its own warm-up policy, and the loss reports the pull.
        warm = LeagueRun.resume(tmp_path / "ref").strategy.magnets
        for role in ("pursuer", "evader"):
            iter0 = back.pools[role].params
            for x, y in zip(jax.tree.leaves(warm[role]["actor"]), jax.tree.leaves(iter0["actor"])):
                np.testing.assert_array_equal(x, np.asarray(y)[0])
        log = (tmp_path / "ref" / "metrics.jsonl").read_text()
        assert '"evader/magnet_kl"' in log


def _same(a, b) -> bool:
    """Two pytrees with equal structure and bit-identical leaves."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def fsp_run(tmp_path_factory):
    """A finished tiny FSP league (two rounds)."""
    path = tmp_path_factory.mktemp("fsp") / "run"
    cfg = load_league_config("quick", "fsp", TINY)
    LeagueRun.create(cfg, path).train()
    return cfg, path


def _strip(tree, names):
    """`tree` (raw state dicts) without the keys in `names`, at any depth."""
    if not isinstance(tree, dict):
        return tree
    return {k: _strip(v, names) for k, v in tree.items() if k not in names}


def test_a_league_written_before_the_sensing_window_resumes(fsp_run, tmp_path):
    _, path = fsp_run
    old = tmp_path / "old"
    shutil.copytree(path, old)
    for run_dir in (old, old / "warmup"):  # as the version before every added field wrote them
        ckpt = C.latest(run_dir)
        tree, meta = C.load(ckpt)
        assert "sensed_window" in str(jax.tree_util.tree_structure(tree))
        C.save(run_dir, ckpt.stem, _strip(tree, set(ADDED_STATE)), meta)
    missing = "|".join(ADDED_STATE)
    with pytest.raises(C.CheckpointError, match=f"({missing}) is missing"):
        C.load(old, like=C.load(path)[0])  # a plain load still names what is missing
    back = LeagueRun.resume(old)
    assert back.done
    ref = LeagueRun.resume(path)
    for role in ("pursuer", "evader"):
        assert _same(back.pools[role].params, ref.pools[role].params)


def test_fsp_draws_uniformly_from_the_archived_pool(fsp_run):
    cfg, path = fsp_run
    run = LeagueRun.resume(path)
    assert run.done and run.pools["evader"].size == 4
    probs = np.asarray(
        run.strategy.opponent_params(
            "pursuer", run.pools["evader"], run.sides["pursuer"].win_rates
        )["probs"]
    )
    np.testing.assert_allclose(probs[:4], 1 / 4)
    assert np.all(probs[4:] == 0)
    meta = run.pools["pursuer"].members()
    assert [m["parent"] for m in meta] == ["warmup", "iter0", "iter1", "iter2"]
    assert meta[2]["frames"] > meta[1]["frames"] > 0


def test_batched_crosseval_matches_pair_by_pair_matches(fsp_run):
    cfg, path = fsp_run
    tmp_path = path.parent
    _, pools = load_pools(path)
    env = PursuitEvasion(cfg.train.env)
    batched = payoff_matrix(env, pools, 6, seed=3)
    (pp, ppool), (ep, epool) = pools["pursuer"], pools["evader"]
    ps = [(n, pp, ppool.member_params(i)) for i, n in enumerate(ppool.names())]
    es = [(n, ep, epool.member_params(i)) for i, n in enumerate(epool.names())]
    es.append(("scripted:flee", resolve("scripted:flee"), None))
    ps.append(("scripted:pn", resolve("scripted:pn"), None))
    looped = payoff_of_policies(env, ps, es, 6, seed=3)
    np.testing.assert_allclose(batched["matrix"], looped["matrix"], atol=1e-6)
    assert batched["rows"] == looped["rows"] and batched["cols"] == looped["cols"]
    assert 0.0 <= batched["nash"]["value"] <= 1.0
    # Who left the arena, per pair: the batched block against one pair's own match.
    left = {k: np.asarray(v) for k, v in batched["left"].items()}
    assert left["pursuer"].shape == left["evader"].shape == (ppool.size, epool.size)
    i, j = ppool.size - 1, epool.size - 1
    nominal = env.default_params().replace(randomization=np.float32(0.0))  # as payoff_matrix
    r = play(
        env,
        ps[i][1],
        es[j][1],
        jax.random.PRNGKey(3),
        6,
        pursuer_params=ps[i][2],
        evader_params=es[j][2],
        env_params=nominal,
    )
    assert float(np.mean(r["in_fov_rate"])) == pytest.approx(batched["matrix"][i][j], abs=1e-6)
    for role in ("pursuer", "evader"):
        assert left[role][i, j] == pytest.approx(np.mean(r[f"{role}_oob"]))
    # The batched matrix's episodes and seed: the command reuses its compiled programs.
    cli = ["crosseval", str(path), "--episodes", "6", "--seed", "3", "--out", str(tmp_path / "x")]
    assert main(cli) == 0
    assert (tmp_path / "x" / "payoff.png").exists() and (tmp_path / "x" / "payoff.csv").exists()
    assert main(["report", str(path)]) == 0
    assert "pursuer k vs scripted:flee" in (path / "report.md").read_text()


def test_leavers_names_the_members_that_mostly_leave_the_arena():
    """A member is named by the share of its episodes in which it left, over its row or column."""
    result = {
        "rows": ["iter0", "refined"],
        "cols": ["iter0", "exploit1", "scripted:evaders"],
        "left": {
            "pursuer": [[0.0, 0.0], [0.5, 0.1]],  # refined: 0.3 over its row
            "evader": [[0.0, 1.0], [0.02, 0.9]],  # exploit1: 0.95 over its column
        },
    }
    assert leavers(result) == [
        ("pursuer", "refined", pytest.approx(0.3)),
        ("evader", "exploit1", pytest.approx(0.95)),
    ]
    assert "evader exploit1 (95 %)" in leavers_line(result)
    calm = {**result, "left": {"pursuer": [[0.0, 0.0]] * 2, "evader": [[0.0, 0.2]] * 2}}
    assert leavers(calm) == [] and leavers_line(calm) is None


def test_payoff_of_scripted_members_equals_the_scripted_table(env):
    # Two rows and one column: a transposed matrix fails on its shape, and each pair compiles.
    ps, es = ["scripted:pn", "scripted:tracker"], ["scripted:spin"]
    table = scripted_table(env, 8, seed=1, pursuers=ps, evaders=es)
    got = payoff_of_policies(
        env, [(n, resolve(n), None) for n in ps], [(n, resolve(n), None) for n in es], 8, seed=1
    )
    want = np.array([[r["in_fov_rate"] for r in table if r["pursuer"] == p] for p in ps])
    np.testing.assert_allclose(got["matrix"], want, rtol=0, atol=1e-7)


def test_mixed_opponent_share_draws_and_scripted_arenas(env):
    scripted = resolve("scripted:flee")
    opp = MixedOpponent(
        PoolOpponent(LearnedPolicy("evader", NET, PPO, deterministic=True)), scripted
    )
    pool = Pool.create(member(env, jax.random.PRNGKey(0), bias=5.0), 2)
    pool.add(member(env, jax.random.PRNGKey(0), bias=5.0), {"name": "m"})
    b = 4096
    obs_env, state = batch_reset(env, jax.random.PRNGKey(1), b)
    mem = opp.init(jax.random.PRNGKey(2), env, b)
    act = jax.jit(lambda p, k, m: opp.act(p, env, k, obs_env, state, m))
    params = lambda share: {"pool": pool.params, "probs": jnp.array([1.0, 0.0]), "share": share}
    key = jax.random.PRNGKey(3)
    a_pool, _ = opp.pool.act(
        params(0.0), env, jax.random.split(key, 3)[0], obs_env, state, opp.pool.init(None, env, b)
    )
    a_s, _ = scripted.act(None, env, jax.random.split(key, 3)[1], obs_env, state, mem["smem"])
    a0, m0 = act(params(0.0), key, mem)
    a1, m1 = act(params(1.0), key, mem)
    np.testing.assert_array_equal(a0, a_pool)
    np.testing.assert_allclose(a1, a_s, atol=1e-5)  # jitted vs eager: ulps apart
    assert np.all(np.asarray(m0["index"]) == 0) and np.all(np.asarray(m1["index"]) == -1)
    a3, m3 = act(params(0.3), key, mem)
    script = np.asarray(m3["script"])
    assert abs(script.mean() - 0.3) <= 4 * np.sqrt(0.3 * 0.7 / b)
    np.testing.assert_array_equal(np.asarray(m3["index"]) == -1, script)
    np.testing.assert_allclose(np.asarray(a3)[script], np.asarray(a_s)[script], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(a3)[~script], np.asarray(a_pool)[~script])
    # Held until the episode ends, then redrawn.
    _, held = act(params(1.0), jax.random.PRNGKey(4), m3)
    np.testing.assert_array_equal(held["script"], m3["script"])
    done = jnp.arange(b) < b // 2
    _, redrawn = act(params(1.0), jax.random.PRNGKey(5), opp.reset_done(key, env, done, held))
    assert np.all(np.asarray(redrawn["script"])[: b // 2])
    np.testing.assert_array_equal(np.asarray(redrawn["script"])[b // 2 :], script[b // 2 :])


def test_presets_warm_up_on_the_populations_and_keep_a_scripted_share_outside_sp():
    """The league presets' warm-up plays every script of the other role; FSP and PFSP keep a
    quarter of the arenas on them, SP (no opponent draw) none, whichever way sp is chosen."""
    for preset in ("quick", "paper"):
        pfsp = load_league_config(preset, "pfsp")
        assert pfsp.train.evader_opponent == "scripted:evaders"
        assert pfsp.train.pursuer_opponent == "scripted:pursuers"
        assert pfsp.league.scripted_share == 0.25
        assert load_league_config(preset, "sp").league.scripted_share == 0.0
        assert load_league_config(preset, None, ["regime=sp"]).league.scripted_share == 0.0
        assert load_league_config(preset, None, ["regime = sp"]).league.scripted_share == 0.0
    # The last regime given wins, whichever came first; overrides are validated together.
    twice = load_league_config("quick", None, ["regime=sp", "regime=fsp"])
    assert (twice.regime, twice.league.scripted_share) == ("fsp", 0.25)
    twice = load_league_config("quick", None, ["regime=fsp", "regime=sp"])
    assert (twice.regime, twice.league.scripted_share) == ("sp", 0.0)
    with pytest.raises(Exception, match="under train., e.g. --set train.frames=5"):
        load_league_config("quick", "pfsp", ["rounds=2", "frames=5"])


def test_the_evader_can_keep_its_own_scripted_share(env):
    """`league.evader_scripted_share` sets the learning evader's share of scripted arenas (the
    pursuer keeps `scripted_share`); −1 means both share one; SP refuses either."""
    from agilepe.league.strategy import SplitArenas

    cfg = load_league_config("quick", "pfsp", [*TINY, "league.evader_scripted_share=0.5"])
    assert (cfg.league.share("pursuer"), cfg.league.share("evader")) == (0.25, 0.5)
    split = SplitArenas(cfg, env, prioritized=False)
    pool = SimpleNamespace(capacity=2, size=1, params={"w": np.zeros((2, 1), np.float32)})
    shares = {
        r: float(split.opponent_params(r, pool, None)["share"]) for r in ("pursuer", "evader")
    }
    assert shares == {"pursuer": 0.25, "evader": 0.5}
    same = load_league_config("quick", "pfsp", TINY).league
    assert same.evader_scripted_share == -1.0 and same.share("evader") == same.share("pursuer")
    assert load_league_config("quick", "sp").league.share("evader") == 0.0
    with pytest.raises(Exception, match="evader_scripted_share applies to fsp and pfsp"):
        load_league_config("quick", "sp", ["league.evader_scripted_share=0.5"])


def test_magnet_weights_per_role_and_sp_refuses_them():
    cfg = load_league_config(
        "quick", "pfsp", [*TINY, "league.magnet=0.5", "league.evader_magnet=-1"]
    )
    assert (cfg.league.magnet_weight("pursuer"), cfg.league.magnet_weight("evader")) == (0.5, 0.5)
    own = load_league_config("quick", "fsp", [*TINY, "league.evader_magnet=2"]).league
    assert (own.magnet_weight("pursuer"), own.magnet_weight("evader")) == (0.0, 2.0)
    presets = load_league_config("quick", "pfsp", TINY).league
    assert (presets.magnet_weight("pursuer"), presets.magnet_weight("evader")) == (0.0, 1.0)
    assert load_league_config("quick", "sp").league.magnet_weight("evader") == 0.0
    with pytest.raises(Exception, match="league.magnet applies to fsp and pfsp"):
        load_league_config("quick", "sp", ["league.magnet=0.1"])
    with pytest.raises(Exception, match="magnet = -2.0 is out of range"):
        load_league_config("quick", "pfsp", ["league.magnet=-2"])


def _fresh_sides(cfg) -> dict[str, Side]:
    """Both roles' league bookkeeping as a run starts, with a short plateau window."""
    return {r: Side(r, WinRates(cfg.league, r), Plateau(5, 0.01, 1)) for r in ("pursuer", "evader")}


def _built_split(cfg, prioritized: bool):
    """(env, SplitArenas built from random warm-up states, those states by role)."""
    from agilepe.league.strategy import SplitArenas

    env = PursuitEvasion(cfg.train.env)
    split = SplitArenas(cfg, env, prioritized=prioritized)
    dims = (env.obs_dim, env.global_state_dim, 4, cfg.train.net, split.ppo, 4)
    roles = ("pursuer", "evader")
    warm = {r: ppo.init_train_state(jax.random.PRNGKey(i), *dims) for i, r in enumerate(roles)}
    split.build(jax.random.PRNGKey(9), warm)
    return env, split, warm


def test_exploiter_roles_and_sp_refuses_them():
    roles = {
        x: load_league_config("quick", "fsp", [f"league.exploiter={x}"]).league.exploiter_roles()
        for x in ("none", "evader", "pursuer", "both")
    }
    assert roles == {
        "none": (),
        "evader": ("evader",),
        "pursuer": ("pursuer",),
        "both": ("pursuer", "evader"),
    }
    # It starts from its role's warm-up policy, or from fresh networks of its own.
    for init in ("warmup", "fresh"):
        sets = [*TINY, "league.exploiter=evader", f"league.exploiter_init={init}"]
        env, split, warm = _built_split(load_league_config("quick", "fsp", sets), False)
        roles = ("pursuer", "evader")
        assert list(split.exploiters) == ["evader"]
        assert split.exploiters["evader"].env is env  # the game's reward unless asked
        mine = split.exploiter_state("evader").actor_params
        assert _same(mine, warm["evader"].actor_params) == (init == "warmup")
        # Every warm start runs its learning-rate schedule over the league, not the warm-up's 4.
        horizon = split.total_iterations * split.ppo.epochs * split.ppo.minibatches
        states = [split.train_state(r) for r in roles] + [split.exploiter_state("evader")]
        assert [ts.total_updates for ts in states] == [horizon] * 3 != [4] * 3
    with pytest.raises(Exception, match="league.exploiter = evader applies to fsp and pfsp"):
        load_league_config("quick", "sp", ["league.exploiter=evader"])
    with pytest.raises(Exception, match="exploiter"):
        load_league_config("quick", "pfsp", ["league.exploiter=everyone"])


def test_scripted_episodes_stay_out_of_the_win_rates(tmp_path):
    with pytest.raises(Exception, match="scripted_share applies to fsp and pfsp"):
        load_league_config("quick", "sp", ["league.scripted_share=0.5"])
    cfg = load_league_config("quick", "pfsp", [*TINY, "league.scripted_share=0.5"])
    run = LeagueRun(cfg, tmp_path)
    run.sides = _fresh_sides(cfg)
    run.pools = {r: SimpleNamespace(size=2) for r in ("pursuer", "evader")}
    for side in run.sides.values():
        side.win_rates.add_member()
        side.win_rates.add_member()
    detail = {
        "done": np.array([[True, True, True, False]]),
        "in_fov_rate": np.array([[0.9, 0.1, 0.9, 0.9]]),
        "opponent": np.array([[-1, 1, -1, 0]]),
    }
    metrics = {"policy_loss": 0.0, "value_loss": 0.0, "step_in_fov": 0.5, "episodes_detail": detail}
    row = run._record("pursuer", metrics)
    np.testing.assert_array_equal(run.sides["pursuer"].win_rates.played, [0, 1])
    assert row["pursuer/episode_outcome"] == pytest.approx(2 / 3)  # all finished episodes


def test_initial_pfsp_priorities_equal_a_hand_computation_from_the_payoff_matrix(tmp_path):
    """`win_rate: initial`: each round's priorities come from the learner's win rates against
    every member when the round starts, held for the round (soft outcome: the mean rate)."""
    sets = [*TINY, "league.soft_outcome=true", "league.initial_episodes=3"]
    cfg = load_league_config("quick", "pfsp", sets)
    assert cfg.league.win_rate == "initial"  # the paper's, and the default
    run = LeagueRun.create(cfg, tmp_path / "run")
    run.train(max_iterations=2)  # round 1 ends here: round 2 starts with iter0 and iter1
    assert run.round == 1 and run.pools["pursuer"].size == 2
    env = run.env
    pools = {r: (cfg.train.policy(r, True, r), run.pools[r]) for r in ("pursuer", "evader")}
    m = payoff_matrix(
        env,
        pools,
        3,
        seed=cfg.train.seed + 1000 + 2,
        scripted_pursuer=None,
        scripted_evader=None,
        randomization=curriculum_end(cfg.train)["randomization"],
    )
    block = np.asarray(m["matrix"])
    # The current learners are the newest members (each round continues from their weights).
    want = {"pursuer": block[-1, :], "evader": 1.0 - block[:, -1]}
    for role, opp in (("pursuer", "evader"), ("evader", "pursuer")):
        np.testing.assert_allclose(run.strategy.held[role], want[role], atol=1e-5)
        probs = run.strategy.opponent_params(role, run.pools[opp], run.sides[role].win_rates)
        hand = sampling_probs(want[role], np.full(2, 3), cfg.league)
        np.testing.assert_allclose(np.asarray(probs["probs"])[:2], hand, atol=1e-5)
    # Held for the round: training episodes move the running rates, not the priorities.
    before = np.asarray(run.strategy.opponent_params("pursuer", run.pools["evader"], None)["probs"])
    run.train(max_iterations=1)
    after = np.asarray(run.strategy.opponent_params("pursuer", run.pools["evader"], None)["probs"])
    np.testing.assert_array_equal(before, after)


def test_the_refinement_ramps_smoothness_under_its_noise_after_the_last_round(tmp_path):
    cfg = load_league_config("quick", "pfsp", [*TINY, "train.refine.randomization=0.5"])
    run = LeagueRun(cfg, tmp_path)
    run.sides = _fresh_sides(cfg)
    r = cfg.train.refine
    smooth = cfg.train.env.reward.smooth
    assert not run.refining and float(run.values().smooth_weight) == np.float32(smooth)
    run.round = cfg.rounds
    assert run.refining and not run.done and run.member_name(run.round + 1) == "refined"
    assert float(run.values().randomization) == 0.5
    assert float(run.values().smooth_weight) == np.float32(smooth)  # the ramp starts low
    for side in run.sides.values():
        side.round_frames = int(r.ramp_fraction * r.frames / 2)
    want = smooth + 0.5 * (r.smooth_weight - smooth)
    assert float(run.values().smooth_weight) == pytest.approx(want, rel=1e-6)
    for side in run.sides.values():
        side.round_frames = r.frames
    assert float(run.values().smooth_weight) == np.float32(r.smooth_weight)
    assert run.round_over()  # the whole budget, no plateau rule
    off = LeagueRun(
        load_league_config("quick", "pfsp", [*TINY, "train.refine.enabled=false"]), tmp_path
    )
    off.sides, off.round = run.sides, cfg.rounds
    assert off.done and not off.refining


def test_the_league_pinned_share_replaces_the_curriculum_s_in_the_rounds_only(tmp_path):
    """`league.pinned_share` sets the rounds' and the refinement's pinned share; the warm-up
    keeps the curriculum's (here 0), and −1 leaves the curriculum's share everywhere."""
    sets = [*TINY, "train.curriculum.pinned_share=0.1"]
    cfg = load_league_config("quick", "pfsp", [*sets, "league.pinned_share=0.3"])
    run = LeagueRun(cfg, tmp_path / "on")
    run.sides = _fresh_sides(cfg)
    assert float(run.values().pinned_share) == np.float32(0.3)
    run.round = cfg.rounds
    assert run.refining and float(run.values().pinned_share) == np.float32(0.3)
    assert curriculum_end(cfg.train)["pinned_share"] == pytest.approx(0.1)
    plain = LeagueRun(load_league_config("quick", "pfsp", sets), tmp_path / "off")
    assert float(plain.values().pinned_share) == np.float32(0.1)


def test_the_exit_bonus_goes_to_the_evader_exploiter_s_arenas_only():
    """`league.exploiter_exit_bonus` builds the evader exploiter's trainer on arenas that pay
    it; the main learners keep the game's reward, and a pursuer exploiter never gets it."""
    sets = [*TINY, "league.exploiter=both", "league.exploiter_exit_bonus=50"]
    env, split, _ = _built_split(load_league_config("quick", "pfsp", sets), True)
    assert split.exploiters["evader"].env.cfg.reward.exit_bonus == 50.0
    assert split.exploiters["pursuer"].env is env
    assert all(t.env is env for t in split.trainers.values())
    assert env.cfg.reward.exit_bonus == 0.0
    for sets in (["league.exploiter=pursuer"], ["league.exploiter=none"]):
        with pytest.raises(Exception, match="league.exploiter_exit_bonus = 5.0 pays an evader"):
            load_league_config("quick", "pfsp", [*sets, "league.exploiter_exit_bonus=5"])


def test_export_names_a_league_member(fsp_run, tmp_path, capsys):
    """`agilepe export L@pursuer:iter1` writes that member: its ONNX actions are the JAX
    policy's, and the metadata names the member."""
    from agilepe.cli import main
    from agilepe.deploy.export import max_abs
    from agilepe.deploy.policy import OnnxPolicy
    from agilepe.rl.run import load_spec

    _, path = fsp_run
    out = tmp_path / "p1.onnx"
    spec = f"{path}@pursuer:iter1"
    assert main(["export", spec, "--role", "pursuer", "--out", str(out)]) == 0
    onnx_policy = OnnxPolicy(out)
    assert onnx_policy.info.checkpoint == "iter1" and onnx_policy.info.source_run == spec
    policy, params, cfg = load_spec(spec, "pursuer")
    env = PursuitEvasion(cfg.env)
    from agilepe.policies.learned import action_offset
    from agilepe.sim.commands import clip_action

    obs = np.asarray(batch_reset(env, jax.random.PRNGKey(3), 8)[0][:, 0], np.float32)
    raw = policy.forward(params, jnp.asarray(obs), jax.random.PRNGKey(0)) + action_offset(env)
    got, _ = onnx_policy(obs)
    assert max_abs(got, np.asarray(clip_action(raw))) <= 1e-5
    assert main(["export", f"{path}@pursuer:iter9", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "no pursuer member 'iter9'" in capsys.readouterr().err


@pytest.mark.parametrize("exploiter_symmetry", [True, False])
def test_an_exploiter_can_train_without_the_symmetry_loss(exploiter_symmetry):
    """`league.exploiter_symmetry: false` leaves the symmetry loss to the main learners."""
    from agilepe.league.strategy import SplitArenas

    sets = [*TINY, "league.exploiter=evader", "train.ppo.symmetry_coef=1.0"]
    sets.append(f"league.exploiter_symmetry={str(exploiter_symmetry).lower()}")
    cfg = load_league_config("quick", "pfsp", sets)
    env = PursuitEvasion(cfg.train.env)
    strategy = SplitArenas(cfg, env, prioritized=True)
    t = cfg.train
    warm = {
        role: ppo.init_train_state(
            jax.random.PRNGKey(0), env.obs_dim, env.global_state_dim, 4, t.net, t.ppo, 1
        )
        for role in ("pursuer", "evader")
    }
    strategy.build(jax.random.PRNGKey(1), warm)
    assert {r: tr.ppo.symmetry_coef for r, tr in strategy.trainers.items()} == {
        "pursuer": 1.0,
        "evader": 1.0,
    }
    assert strategy.exploiters["evader"].ppo.symmetry_coef == (1.0 if exploiter_symmetry else 0.0)
