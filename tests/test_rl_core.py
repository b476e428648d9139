"""RL core: GAE, PPO loss terms, Gaussian policy math, running statistics, optimizer, learning."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.stats

from agilepe.config import ConfigError, field_docs, from_dict
from agilepe.policies.networks import (
    NetworkConfig,
    actor_dist,
    critic_value,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    gaussian_sample,
    init_actor,
    init_critic,
)
from agilepe.policies.normalize import RunningStats
from agilepe.rl import (
    Batch,
    PPOConfig,
    act,
    entropy_bonus,
    explained_variance,
    gae,
    init_train_state,
    make_optimizer,
    make_schedule,
    policy_loss,
    predict_values,
    restart_schedule,
    standardize,
    truncated_is_loss,
    update,
    update_obs_stats,
    value_loss,
)

SMALL = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32))
INIT_CFG = PPOConfig(num_envs=4, num_steps=16)  # one init config, so its compilation is shared

# ---------------------------------------------------------------------------------------- GAE


def test_gae_hand_computed():
    # γ = 0.9, λ = 0.8 (γλ = 0.72). Env 0 terminates at t = 1 (its bootstrap 7.0 must be
    # ignored); env 1 is truncated at t = 2 (its bootstrap 3.0, the final state's value, counts).
    rewards = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 1.0], [1.0, 0.0]])
    values = np.array([[0.5, 1.0], [1.0, 0.5], [0.0, 1.0], [0.5, 0.0]])
    boot = np.array([[1.0, 0.5], [7.0, 1.0], [0.5, 3.0], [2.0, 1.0]])
    terminated = np.array([[0, 0], [1, 0], [0, 0], [0, 0]], bool)
    done = np.array([[0, 0], [1, 0], [0, 1], [0, 0]], bool)
    # Env 0: δ = 1.4, −1.0, 2.45, 2.3 → A3 = 2.3, A2 = 2.45 + 0.72·2.3 = 4.106, A1 = −1 (done),
    #        A0 = 1.4 + 0.72·(−1) = 0.68.
    # Env 1: δ = −0.55, 1.4, 2.7, 0.9 → A3 = 0.9, A2 = 2.7 (done), A1 = 1.4 + 0.72·2.7 = 3.344,
    #        A0 = −0.55 + 0.72·3.344 = 1.85768.
    expected_adv = np.array([[0.68, 1.85768], [-1.0, 3.344], [4.106, 2.7], [2.3, 0.9]])
    expected_ret = np.array([[1.18, 2.85768], [0.0, 3.844], [4.106, 3.7], [2.8, 0.9]])
    adv, ret = gae(rewards, values, boot, terminated, done, 0.9, 0.8)
    np.testing.assert_allclose(adv, expected_adv, atol=1e-5)
    np.testing.assert_allclose(ret, expected_ret, atol=1e-5)


def _gae_reference(rewards, values, boot, terminated, done, gamma, lam):
    adv = np.zeros_like(rewards)
    next_adv = np.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        delta = rewards[t] + gamma * (1 - terminated[t]) * boot[t] - values[t]
        next_adv = delta + gamma * lam * (1 - done[t]) * next_adv
        adv[t] = next_adv
    return adv, adv + values


def test_gae_matches_numpy_loop_on_random_data():
    rng = np.random.default_rng(0)
    shape = (17, 5, 3)  # time, envs, agents
    rewards, values, boot = (rng.normal(size=shape).astype(np.float32) for _ in range(3))
    terminated = rng.random(shape) < 0.1
    done = terminated | (rng.random(shape) < 0.1)
    got = jax.jit(gae, static_argnums=(5, 6))(rewards, values, boot, terminated, done, 0.97, 0.9)
    want = _gae_reference(rewards, values, boot, terminated, done, 0.97, 0.9)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------------- loss terms


def test_policy_loss_hand_computed():
    ratio = np.array([1.5, 0.9, 0.7])
    logp_old = np.array([0.3, -1.0, 2.0])
    logp_new = logp_old + np.log(ratio)
    adv = np.array([1.0, -2.0, 0.5])
    # min(ρA, clip(ρ)A) = min(1.5, 1.2) = 1.2, −1.8, min(0.35, 0.4) = 0.35
    loss, clip_frac, kl = policy_loss(logp_new, logp_old, adv, 0.2)
    kl_terms = [0.5 - math.log(1.5), -0.1 - math.log(0.9), -0.3 - math.log(0.7)]
    np.testing.assert_allclose(loss, -(1.2 - 1.8 + 0.35) / 3, atol=1e-6)
    np.testing.assert_allclose(clip_frac, 2 / 3, atol=1e-6)
    np.testing.assert_allclose(kl, np.mean(kl_terms), atol=1e-6)
    loss, clip_frac, kl = policy_loss(logp_new, logp_old, adv, 0.2, np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(loss, -(1.2 - 1.8) / 2, atol=1e-6)
    np.testing.assert_allclose(clip_frac, 0.5, atol=1e-6)
    np.testing.assert_allclose(kl, np.mean(kl_terms[:2]), atol=1e-6)


def test_value_loss_clipped_and_unclipped():
    v_old = np.array([0.0, 0.0, 1.0])
    v_new = np.array([0.5, -0.1, 0.0])
    target = np.array([1.0, 0.3, 2.0])
    # Unclipped errors 0.25, 0.16, 4; clipped predictions 0.2, −0.1, 0.8 → 0.64, 0.16, 1.44.
    np.testing.assert_allclose(value_loss(v_new, v_old, target, 0.2), 0.5 * 4.8 / 3, atol=1e-6)
    np.testing.assert_allclose(value_loss(v_new, v_old, target, 0.0), 0.5 * 4.41 / 3, atol=1e-6)
    np.testing.assert_allclose(
        value_loss(v_new, v_old, target, 0.2, np.array([1.0, 1.0, 0.0])), 0.5 * 0.8 / 2, atol=1e-6
    )


def test_masked_advantage_standardization():
    adv = np.array([1.0, 3.0, 100.0, 5.0])
    mask = np.array([1.0, 1.0, 0.0, 1.0])
    z = np.asarray(standardize(adv, mask))  # kept rows 1, 3, 5: mean 3, std √(8/3)
    np.testing.assert_allclose(
        z[[0, 1, 3]], np.array([-2.0, 0.0, 2.0]) / math.sqrt(8 / 3), rtol=1e-5
    )
    np.testing.assert_allclose(standardize(adv[[0, 1, 3]]), z[[0, 1, 3]], rtol=1e-5)


def test_entropy_bonus_and_explained_variance():
    log_std = np.array([[0.0, -1.0], [0.5, 0.5]])
    ent = gaussian_entropy(log_std)
    np.testing.assert_allclose(
        ent,
        [math.log(2 * math.pi), 2.0 + math.log(2 * math.pi)],
        atol=1e-6,  # Σ log σ + ½(1 + log 2π)
    )
    np.testing.assert_allclose(entropy_bonus(ent, np.array([0.0, 1.0])), ent[1], atol=1e-6)
    y = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(explained_variance(y, y), 1.0, atol=1e-6)
    np.testing.assert_allclose(explained_variance(np.full(4, 2.5), y), 0.0, atol=1e-6)


# --------------------------------------------------------------------------- Gaussian policy


def test_gaussian_log_prob_and_entropy_match_scipy():
    rng = np.random.default_rng(1)
    x, mean = rng.normal(size=(2, 6, 3))
    log_std = rng.normal(size=(6, 3)) * 0.5
    want = scipy.stats.norm.logpdf(x, mean, np.exp(log_std)).sum(-1)
    np.testing.assert_allclose(gaussian_log_prob(x, mean, log_std), want, rtol=1e-5)
    want = scipy.stats.norm(scale=np.exp(log_std)).entropy().sum(-1)
    np.testing.assert_allclose(gaussian_entropy(log_std), want, rtol=1e-5)


def test_gaussian_sample_moments():
    mean = jnp.array([0.5, -1.0])
    log_std = jnp.log(jnp.array([0.2, 2.0]))
    x = gaussian_sample(jax.random.PRNGKey(0), jnp.broadcast_to(mean, (20000, 2)), log_std)
    np.testing.assert_allclose(x.mean(0), mean, atol=0.05)
    np.testing.assert_allclose(x.std(0), [0.2, 2.0], rtol=0.03)


@pytest.mark.parametrize(
    "cfg", [SMALL, NetworkConfig((16,), (8, 8, 8), "relu", True, "lecun", -1.0)]
)
def test_network_shapes_and_init(cfg):
    @jax.jit
    def run(key):
        k_actor, k_critic, k_obs = jax.random.split(key, 3)
        actor = init_actor(k_actor, 5, 3, cfg)
        critic = init_critic(k_critic, 7, cfg)
        obs = jax.random.normal(k_obs, (4, 6, 5))
        return actor, actor_dist(actor, obs, cfg), critic_value(critic, jnp.ones((4, 6, 7)), cfg)

    actor, (mean, log_std), value = run(jax.random.PRNGKey(0))
    assert mean.shape == log_std.shape == (4, 6, 3) and value.shape == (4, 6)
    np.testing.assert_allclose(log_std, cfg.log_std_init)
    assert ("LayerNorm_0" in actor["MLP_0"]) == cfg.layer_norm
    assert [
        actor["MLP_0"][f"Dense_{i}"]["kernel"].shape[1] for i in range(len(cfg.actor_hidden))
    ] == list(cfg.actor_hidden)
    if cfg.init == "orthogonal":  # the 0.01 policy head starts the mean near 0
        assert float(jnp.abs(mean).max()) < 0.1


# ------------------------------------------------------------------------- running statistics


def test_running_stats_incremental_equals_concatenation():
    rng = np.random.default_rng(2)
    chunks = [rng.normal(3.0, 2.0, size=s) for s in [(5, 4, 3), (1, 2, 3), (40, 3)]]
    stats = RunningStats.init((3,))
    for c in chunks:
        stats = stats.update(jnp.asarray(c))
    flat = np.concatenate([c.reshape(-1, 3) for c in chunks])
    np.testing.assert_allclose(stats.mean, flat.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.var, flat.var(0), rtol=1e-4)
    assert float(stats.count) == len(flat)


def test_running_stats_mask_excludes_rows():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(6, 5, 2))
    mask = rng.random((6, 5)) < 0.5
    stats = RunningStats.init((2,)).update(jnp.asarray(x[:2])).update(jnp.asarray(x), mask)
    kept = np.concatenate([x[:2].reshape(-1, 2), x[mask]])
    np.testing.assert_allclose(stats.mean, kept.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.var, kept.var(0), rtol=1e-4)
    same = stats.update(jnp.full((4, 2), 1e6), jnp.zeros(4))
    np.testing.assert_allclose(same.mean, stats.mean)
    np.testing.assert_allclose(same.var, stats.var)


def test_normalize_round_trip_and_clip():
    fresh = RunningStats.init((2,))
    x = jnp.array([[1.0, -2.0], [3.0, 4.0]])
    np.testing.assert_allclose(fresh.normalize(x), x, rtol=1e-6)  # fresh stats are the identity
    stats = fresh.update(jnp.array([[0.0, 10.0], [2.0, 30.0]]))  # mean (1, 20), std (1, 10)
    np.testing.assert_allclose(stats.normalize(x), [[0.0, -2.2], [2.0, -1.6]], rtol=1e-5)
    np.testing.assert_allclose(stats.denormalize(stats.normalize(x)), x, rtol=1e-5)
    np.testing.assert_allclose(stats.normalize(jnp.array([100.0, 20.0]), 5.0), [5.0, 0.0])


# -------------------------------------------------------------------------------- optimizer


def test_linear_schedule_decays_to_zero():
    cfg = PPOConfig(learning_rate=1e-3)
    sched = make_schedule(cfg, 10)
    np.testing.assert_allclose(
        [sched(i) for i in (0, 5, 10, 20)], [1e-3, 5e-4, 0.0, 0.0], atol=1e-9
    )
    # Adam's step is ≈ lr · sign(g) for a constant gradient: its size follows the schedule.
    tx = make_optimizer(cfg, 10)
    params = {"w": jnp.zeros(3)}
    state = tx.init(params)
    sizes = []
    for _ in range(11):
        upd, state = tx.update({"w": jnp.array([0.1, -0.2, 0.3])}, state, params)
        sizes.append(float(jnp.abs(upd["w"]).max()))
    np.testing.assert_allclose(sizes, 1e-3 * (1 - np.arange(11) / 10), rtol=1e-3, atol=1e-9)
    assert make_schedule(PPOConfig(lr_schedule="constant"), 10)(10) == 3e-4


@pytest.mark.parametrize("schedule", ["linear", "constant"])
def test_a_restarted_schedule_runs_again_from_the_full_rate(schedule):
    """A warm state whose linear schedule has run out steps at 0; restarted over a new
    horizon it steps at the full rate again with its Adam moments kept. A constant
    schedule's steps do not change."""
    cfg = PPOConfig(learning_rate=1e-3, lr_schedule=schedule)
    ts = init_train_state(jax.random.PRNGKey(0), 3, 3, 2, NetworkConfig((8,), (8,)), cfg, 4)
    params = {"actor": ts.actor_params, "critic": ts.critic_params}
    grads = jax.tree.map(lambda x: jnp.full_like(x, 0.1), params)

    def steps(ts, n):
        tx, state, sizes = make_optimizer(cfg, ts.total_updates), ts.opt_state, []
        for _ in range(n):
            upd, state = tx.update(grads, state, params)
            sizes.append(max(float(jnp.abs(u).max()) for u in jax.tree.leaves(upd)))
        return ts.replace(opt_state=state, step=ts.step + n), sizes

    spent, _ = steps(ts, 4)
    restarted = restart_schedule(spent, 8)
    _, after_spent = steps(spent, 1)
    _, after_restart = steps(restarted, 1)
    assert restarted.total_updates == 8 and int(restarted.step) == 0
    if schedule == "linear":
        assert after_spent == [0.0]
        np.testing.assert_allclose(after_restart, [1e-3], rtol=1e-3)
    else:
        assert after_restart == after_spent
    # Adam's own count (its bias correction) carries on.
    adam = [s for s in jax.tree.leaves(restarted.opt_state, is_leaf=_is_adam) if _is_adam(s)]
    assert [int(s.count) for s in adam] == [4]


def _is_adam(s):
    return isinstance(s, optax.ScaleByAdamState)


def test_gradient_clipping_bounds_the_update():
    # With adam_eps = 1 the first Adam step is −lr·g/(|g| + 1) per coordinate: scale-sensitive,
    # so the clipped gradient (norm 0.5) gives a step of norm ≤ lr · 0.5.
    cfg = PPOConfig(learning_rate=1.0, adam_eps=1.0, max_grad_norm=0.5, lr_schedule="constant")
    tx = make_optimizer(cfg, 10)
    g = jnp.array([300.0, -400.0])  # norm 500
    upd, _ = tx.update({"w": g}, tx.init({"w": jnp.zeros(2)}))
    g_clipped = g * 0.5 / 500.0
    np.testing.assert_allclose(upd["w"], -g_clipped / (jnp.abs(g_clipped) + 1.0), rtol=1e-4)
    assert float(jnp.linalg.norm(upd["w"])) <= 0.5


# --------------------------------------------------------------------------------- update


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _random_batch(key, n, obs_dim=4, critic_dim=6, act_dim=2):
    ks = jax.random.split(key, 5)
    return Batch(
        obs=3.0 + 2.0 * jax.random.normal(ks[0], (n, obs_dim)),
        critic_in=jax.random.normal(ks[1], (n, critic_dim)),
        actions=jax.random.normal(ks[2], (n, act_dim)),
        logp=jnp.zeros(n),
        values=jnp.zeros(n),
        advantages=jax.random.normal(ks[3], (n,)),
        returns=5.0 + jax.random.normal(ks[4], (n,)),
    )


def test_update_bookkeeping_and_first_step_ratio_is_one():
    cfg = PPOConfig(epochs=1, minibatches=1, num_envs=4, num_steps=16)
    ts = init_train_state(jax.random.PRNGKey(0), 4, 6, 2, SMALL, INIT_CFG, 100)
    warm = _random_batch(jax.random.PRNGKey(1), 64)

    @jax.jit
    def rollout(ts, key):
        ts = update_obs_stats(ts, warm.obs, warm.critic_in)  # a non-trivial normalization
        b = _random_batch(key, 64)
        actions, logp = act(ts, key, b.obs, SMALL, cfg)
        values, _ = predict_values(ts, b.critic_in, SMALL, cfg)
        return ts, b.replace(actions=actions, logp=logp, values=values)

    ts, b = rollout(ts, jax.random.PRNGKey(2))
    # The update normalizes with the rollout's statistics: its first step sees ratio 1 exactly.
    new, m = jax.jit(update, static_argnums=(3, 4))(ts, b, jax.random.PRNGKey(3), SMALL, cfg)
    assert abs(float(m["approx_kl"])) < 1e-6 and float(m["clip_fraction"]) == 0.0
    # Ratio 1 and standardized advantages: zero surrogate. The value loss compares the rollout's
    # outputs with the returns normalized by statistics that already include them.
    target = RunningStats.init().update(b.returns).normalize(b.returns)
    np.testing.assert_allclose(m["value_loss"], 0.5 * jnp.mean((b.values - target) ** 2), rtol=1e-5)
    np.testing.assert_allclose(m["policy_loss"], 0.0, atol=1e-6)
    np.testing.assert_allclose(m["entropy"], gaussian_entropy(jnp.full(2, -0.5)), rtol=1e-6)
    assert int(new.step) == 1 and float(new.obs_stats.count) == 128.0
    assert float(new.value_stats.count) == 64.0 and float(new.critic_stats.count) == 128.0
    expected = {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"}
    assert expected | {"explained_variance", "grad_norm", "learning_rate"} == set(m)
    assert float(m["learning_rate"]) == pytest.approx(3e-4)
    with pytest.raises(
        ValueError, match="batch of 64 samples does not split into minibatches = 128"
    ):
        update(ts, b, jax.random.PRNGKey(5), SMALL, PPOConfig(minibatches=128))


def test_update_without_normalization_leaves_statistics_alone():
    cfg = PPOConfig(
        epochs=2,
        minibatches=2,
        num_envs=4,
        num_steps=16,
        normalize_observations=False,
        normalize_values=False,
        normalize_advantages=False,
    )
    ts = init_train_state(jax.random.PRNGKey(0), 4, 6, 2, SMALL, INIT_CFG, 100)
    new, m = jax.jit(update, static_argnums=(3, 4))(
        ts, _random_batch(jax.random.PRNGKey(1), 64), jax.random.PRNGKey(2), SMALL, cfg
    )
    assert int(new.step) == 4 and all(np.isfinite(float(v)) for v in m.values())
    for stats in (new.obs_stats, new.critic_stats, new.value_stats):
        assert float(stats.count) == 0.0
    assert not np.allclose(new.actor_params["log_std"], ts.actor_params["log_std"])


def test_masked_samples_do_not_change_the_update():
    cfg = PPOConfig(num_envs=4, num_steps=8)
    ts = init_train_state(jax.random.PRNGKey(0), 4, 6, 2, SMALL, INIT_CFG, 100)
    b = _random_batch(jax.random.PRNGKey(1), 32)
    mask = (jnp.arange(32) % 3 != 0).astype(jnp.float32)
    garbage = jax.tree.map(
        lambda x: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)) > 0, x, 1e3), b
    )
    run = jax.jit(update, static_argnums=(3, 4))
    a, ma = run(ts, b.replace(mask=mask), jax.random.PRNGKey(2), SMALL, cfg)
    g, mg = run(ts, garbage.replace(mask=mask), jax.random.PRNGKey(2), SMALL, cfg)
    for x, y in zip(jax.tree.leaves((a, ma)), jax.tree.leaves((g, mg))):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    u, _ = run(ts, garbage.replace(mask=jnp.ones(32)), jax.random.PRNGKey(2), SMALL, cfg)
    assert not np.allclose(u.obs_stats.mean, a.obs_stats.mean)


# -------------------------------------------------------------------------------- learning


def _bandit(iters: int, seed: int = 0, magnet_coef: float | None = None):
    """One-step continuous bandit, reward −‖a − tanh(W o)‖²; (first, last-20) mean rewards,
    and the last update's metrics. With `magnet_coef`, the initial policy is the magnet."""
    net = NetworkConfig(actor_hidden=(64, 64), critic_hidden=(64, 64))
    cfg = PPOConfig(num_envs=256, num_steps=1, learning_rate=1e-3)
    w = 0.5 * jax.random.normal(jax.random.PRNGKey(100), (4, 2))
    ts = init_train_state(jax.random.PRNGKey(seed), 4, 4, 2, net, cfg, iters * cfg.steps_per_update)
    n = cfg.num_envs
    magnet = None
    if magnet_coef is not None:
        magnet = {"actor": ts.actor_params, "obs_stats": ts.obs_stats, "coef": magnet_coef}

    @jax.jit
    def iteration(ts, key):
        k_obs, k_act, k_upd = jax.random.split(key, 3)
        obs = jax.random.normal(k_obs, (n, 4))
        actions, logp = act(ts, k_act, obs, net, cfg)
        values, raw = predict_values(ts, obs, net, cfg)
        reward = -jnp.sum((actions - jnp.tanh(obs @ w)) ** 2, -1)
        ones = jnp.ones((1, n), bool)  # every step ends its episode by termination
        adv, ret = gae(
            reward[None], raw[None], jnp.zeros((1, n)), ones, ones, cfg.gamma, cfg.gae_lambda
        )
        batch = Batch(obs, obs, actions, logp, values, adv[0], ret[0])
        ts, m = update(ts, batch, k_upd, net, cfg, magnet=magnet)
        return ts, (reward.mean(), m)

    keys = jax.random.split(jax.random.PRNGKey(seed + 1), iters)
    _, (rewards, metrics) = jax.lax.scan(iteration, ts, keys)
    last = jax.tree.map(lambda x: float(x[-1]), metrics)
    return float(rewards[0]), float(rewards[-20:].mean()), last


def test_bandit_learns():
    first, last, _ = _bandit(300)
    assert first < -1.0  # E‖target‖² + 2σ² at init (σ = e^−0.5)
    assert last > -0.1


def test_gaussian_kl_closed_form_and_monte_carlo():
    # KL(N(0, 1) ‖ N(1, 2²)) = log 2 + (1 + 1) / 8 − 1/2 per dimension.
    one = gaussian_kl(jnp.zeros(1), jnp.zeros(1), jnp.ones(1), jnp.log(jnp.full(1, 2.0)))
    np.testing.assert_allclose(one, math.log(2.0) + 0.25 - 0.5, rtol=1e-6)
    mean, log_std = jnp.array([0.3, -1.0]), jnp.array([-0.5, 0.2])
    ref_mean, ref_log_std = jnp.array([0.0, 0.5]), jnp.array([0.1, -0.3])
    x = gaussian_sample(jax.random.PRNGKey(0), jnp.broadcast_to(mean, (400_000, 2)), log_std)
    mc = jnp.mean(gaussian_log_prob(x, mean, log_std) - gaussian_log_prob(x, ref_mean, ref_log_std))
    np.testing.assert_allclose(gaussian_kl(mean, log_std, ref_mean, ref_log_std), mc, rtol=0.02)
    np.testing.assert_allclose(gaussian_kl(mean, log_std, mean, log_std), 0.0, atol=1e-7)


def test_a_magnet_holds_the_policy_near_it():
    """With the initial policy as a strong magnet the bandit stays near it (low KL, little
    reward gained); without one, the same run moves far from it."""
    _, free_last, _ = _bandit(120)
    _, held_last, held = _bandit(120, magnet_coef=20.0)
    assert held["magnet_kl"] < 0.1
    assert held_last < free_last - 0.3


FLIP_O, FLIP_A = jnp.array([-1.0, 1, 1, 1]), jnp.array([-1.0, 1])
"""The mirror o₀ → −o₀, a₀ → −a₀ of the symmetry tests' 4-input, 2-action policies."""


def _mirror(obs, actions, key):
    """The `augment` of the symmetry tests: every sample mirrored."""
    return obs * FLIP_O, actions * FLIP_A


def _one_update_case(**symmetry) -> tuple:
    """(net, cfg, train state) for one full-batch SGD step with a symmetry term."""
    net = NetworkConfig(actor_hidden=(8,), critic_hidden=(8,))
    cfg = PPOConfig(
        num_envs=64, num_steps=1, epochs=1, minibatches=1, symmetry_coef=1.0, **symmetry
    )
    ts = init_train_state(jax.random.PRNGKey(0), 4, 4, 2, net, cfg, 1)
    return net, cfg, ts


def _half_bandit(iters: int, symmetry_coef: float, form: str = "surrogate") -> float:
    """A bandit seen only at o₀ > 0 whose target a* = (tanh o₀, tanh(o₁ − o₂)) is symmetric
    under o₀ → −o₀, a₀ → −a₀; the mean action's squared error on the unseen mirror half."""
    net = NetworkConfig(actor_hidden=(64, 64), critic_hidden=(64, 64))
    cfg = PPOConfig(
        num_envs=256,
        num_steps=1,
        learning_rate=1e-3,
        symmetry_coef=symmetry_coef,
        symmetry_form=form,
    )
    target = lambda o: jnp.stack([jnp.tanh(o[:, 0]), jnp.tanh(o[:, 1] - o[:, 2])], -1)
    ts = init_train_state(jax.random.PRNGKey(0), 4, 4, 2, net, cfg, iters * cfg.steps_per_update)
    n = cfg.num_envs

    def iteration(ts, key):
        k_obs, k_act, k_upd = jax.random.split(key, 3)
        obs = jnp.abs(jax.random.normal(k_obs, (n, 4))) * jnp.array([1.0, 1, 1, 0]) + 0.1
        actions, logp = act(ts, k_act, obs, net, cfg)
        values, raw = predict_values(ts, obs, net, cfg)
        reward = -jnp.sum((actions - target(obs)) ** 2, -1)
        ones = jnp.ones((1, n), bool)
        adv, ret = gae(
            reward[None], raw[None], jnp.zeros((1, n)), ones, ones, cfg.gamma, cfg.gae_lambda
        )
        batch = Batch(obs, obs, actions, logp, values, adv[0], ret[0])
        return update(ts, batch, k_upd, net, cfg, augment=_mirror)[0], None

    ts, _ = jax.lax.scan(iteration, ts, jax.random.split(jax.random.PRNGKey(1), iters))
    obs = jnp.abs(jax.random.normal(jax.random.PRNGKey(2), (512, 4))) * jnp.array([1, 1, 1, 0.0])
    unseen = (obs + 0.1) * FLIP_O
    mean, _ = act(ts, jax.random.PRNGKey(3), unseen, net, cfg, deterministic=True)
    return float(jnp.mean(jnp.sum((mean - target(unseen)) ** 2, -1)))


@pytest.mark.parametrize("form", ["surrogate", "mirror", "truncated"])
def test_symmetry_augmentation_teaches_the_mirror_half_it_never_visits(form):
    without, with_mirror = _half_bandit(200, 0.0), _half_bandit(200, 1.0, form)
    assert with_mirror < 0.05
    assert without > 4 * with_mirror


def test_the_mirror_loss_is_the_distance_to_the_image_of_the_rollout_mean():
    """`symmetry_form: mirror` reports mean ‖μ(g·s) − g·μ_old(s)‖², zero for a symmetric policy."""
    net, cfg, ts = _one_update_case(symmetry_form="mirror")
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    actions, logp = act(ts, jax.random.PRNGKey(2), obs, net, cfg)
    adv = jax.random.normal(jax.random.PRNGKey(3), (64,))
    batch = Batch(obs, obs, actions, logp, jnp.zeros(64), adv, jnp.zeros(64))
    _, metrics = update(ts, batch, jax.random.PRNGKey(4), net, cfg, augment=_mirror)
    mean, _ = actor_dist(ts.actor_params, obs, net)  # fresh stats: identity
    mean_g, _ = actor_dist(ts.actor_params, obs * FLIP_O, net)
    expected = jnp.mean(jnp.sum((mean_g - mean * FLIP_A) ** 2, -1))
    assert float(expected) > 1e-4  # a random network is not symmetric: the case is telling
    np.testing.assert_allclose(metrics["symmetry_loss"], expected, rtol=1e-4, atol=1e-7)
    # A policy that ignores o₀ and outputs a₀ = 0 is mirror-symmetric: nothing to pull.
    hidden = ts.actor_params["MLP_0"]["Dense_0"]
    head = ts.actor_params["Dense_0"]
    actor = dict(
        ts.actor_params,
        MLP_0={"Dense_0": {**hidden, "kernel": hidden["kernel"].at[0].set(0.0)}},
        Dense_0={"kernel": head["kernel"].at[:, 0].set(0.0), "bias": jnp.zeros(2)},
    )
    _, metrics = update(
        ts.replace(actor_params=actor), batch, jax.random.PRNGKey(4), net, cfg, augment=_mirror
    )
    np.testing.assert_allclose(metrics["symmetry_loss"], 0.0, atol=1e-10)


@pytest.mark.parametrize(
    ("ratio", "fraction", "form"),
    [
        ("behavior", 1.0, "surrogate"),
        ("current", 1.0, "surrogate"),
        ("behavior", 0.25, "surrogate"),
        ("behavior", 1.0, "truncated"),
    ],
)
def test_the_symmetry_surrogate_weighs_by_the_density_the_action_came_from(ratio, fraction, form):
    """The transformed action g·a was drawn from the image of the rollout policy at s, so
    `behavior` divides by π_old(a | s); `current` by π_old(g·a | g·s), a ratio of 1 here. A
    `symmetry_fraction` below 1 takes the surrogate over the shuffled minibatch's first share;
    `truncated` is −mean(min(ρ, 1 + clip)·A·log π) over the same samples."""
    net, cfg, ts = _one_update_case(
        symmetry_ratio=ratio, symmetry_fraction=fraction, symmetry_form=form
    )
    # A policy that prefers a₀ > 0 everywhere is not mirror-symmetric, so the two differ.
    actor = dict(
        ts.actor_params, Dense_0={**ts.actor_params["Dense_0"], "bias": jnp.array([0.8, 0.0])}
    )
    ts = ts.replace(actor_params=actor)
    k_obs, k_act, k_adv = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = jax.random.normal(k_obs, (64, 4))
    actions, logp = act(ts, k_act, obs, net, cfg)
    adv = jax.random.normal(k_adv, (64,))
    batch = Batch(obs, obs, actions, logp, jnp.zeros(64), adv, jnp.zeros(64))
    key = jax.random.PRNGKey(2)
    _, metrics = update(ts, batch, key, net, cfg, augment=_mirror)
    mean, log_std = actor_dist(ts.actor_params, obs * FLIP_O, net)  # fresh stats: identity
    logp_g = gaussian_log_prob(actions * FLIP_A, mean, log_std)
    # The one epoch's shuffle, as `update` draws it; the advantages are standardized over the
    # whole minibatch before the share is taken.
    first = jax.random.permutation(jax.random.split(key, 1)[0], 64)[: round(64 * fraction)]
    old, a = (logp if ratio == "behavior" else logp_g)[first], standardize(adv)[first]
    if form == "truncated":
        rho = np.minimum(np.exp(logp_g[first] - old), 1.0 + cfg.clip)
        expected = -np.mean(rho * a * logp_g[first])
    else:
        expected = policy_loss(logp_g[first], old, a, cfg.clip)[0]
    np.testing.assert_allclose(metrics["symmetry_loss"], expected, rtol=1e-4, atol=1e-6)
    if ratio == "behavior":
        assert abs(float(expected)) > 0.05  # the ratios are far from 1: the case is telling


def test_the_truncated_loss_keeps_the_negative_advantages_the_clip_drops():
    """At ratios below 1 − clip PPO's surrogate has no gradient for samples of negative advantage
    (so only the positive ones move a policy that did not draw the samples); the truncated
    form's gradient is −ρ·A / n for each, whatever the sign, and ρ is capped at 1 + clip."""
    clip = 0.2
    logp_old = jnp.zeros(4)
    logp_new = jnp.log(jnp.array([0.1, 0.3, 0.1, 3.0]))
    adv = jnp.array([1.0, -1.0, -2.0, 1.0])
    g_clip = jax.grad(lambda lp: policy_loss(lp, logp_old, adv, clip)[0])(logp_new)
    g_trunc = jax.grad(lambda lp: truncated_is_loss(lp, logp_old, adv, 1.0 + clip))(logp_new)
    np.testing.assert_allclose(g_clip[1:3], 0.0)  # negative advantages: dropped
    assert float(g_clip[0]) < 0  # positive advantage: raised
    np.testing.assert_allclose(g_trunc, -jnp.array([0.1, -0.3, -0.2, 1.2]) / 4, rtol=1e-5)


# ------------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    "cls,data,needle",
    [
        (NetworkConfig, {"actor_hidden": [256, 0]}, "actor_hidden = (256, 0) is out of range"),
        (NetworkConfig, {"critic_hidden": [8000]}, "critic_hidden = (8000,) is out of range"),
        (NetworkConfig, {"critic_hidden": []}, "critic_hidden = () must have 1 to 8 layers"),
        (
            NetworkConfig,
            {"actor_hidden": [4] * 9},
            "actor_hidden = (4, 4, 4, 4, 4, 4, 4, 4, 4) must",
        ),
        (NetworkConfig, {"activation": "gelu"}, "activation = 'gelu' is not allowed"),
        (NetworkConfig, {"log_std_init": 3.0}, "log_std_init = 3.0 is out of range"),
        (PPOConfig, {"gamma": 1.5}, "gamma = 1.5 is out of range: must be in [0, 1]"),
        (PPOConfig, {"clip": 0.0}, "clip = 0.0 is out of range: must be in (0, 1]"),
        (PPOConfig, {"lr_schedule": "step"}, "lr_schedule = 'step' is not allowed"),
        (
            PPOConfig,
            {"num_envs": 3, "num_steps": 3, "minibatches": 4},
            "minibatches = 4 must divide",
        ),
        (PPOConfig, {"epochs": 1.5}, "epochs must be an integer"),
    ],
)
def test_bad_values_raise_config_error_naming_the_field(cls, data, needle):
    with pytest.raises(ConfigError) as e:
        from_dict(cls, data)
    assert needle in str(e.value)


@pytest.mark.parametrize("cls", [NetworkConfig, PPOConfig])
def test_every_rl_field_has_a_docstring(cls):
    docs = field_docs(cls)
    assert not [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
