"""PPO / MAPPO update: clipped surrogate, clipped value loss on normalized targets, entropy bonus.

    L = −E[min(ρ Â, clip(ρ, 1 ± ε) Â)]                                  ρ = π(a|o) / π_old(a|o)
        + c_v · ½ E[max((V − R̂)², (V_old + clip(V − V_old, ±ε_v) − R̂)²)]
        − c_e · E[H(π)]

Statistics stay frozen for a whole iteration (rollout + update), so the log-probabilities of the
rollout and of the first minibatch agree exactly (ρ = 1 before the first step):

1. rollout: `act` and `predict_values` normalize raw inputs with the train state's statistics;
   GAE runs on raw rewards and raw values (`predict_values` returns both spaces);
2. `update` gets a flat `Batch` of RAW observations / critic inputs, normalizes them with the
   same statistics, folds the returns into `value_stats` first (the critic regresses on
   returns normalized with the new statistics), runs epochs × minibatches of shuffled SGD, and
   only at the end folds the batch's raw inputs into `obs_stats` / `critic_stats`.

Call `update_obs_stats` yourself only to warm the statistics up before training; `update`
already counts every batch once. Configs are static: jit with `static_argnames` or close over.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax import Array, lax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from agilepe.policies import normalize as N
from agilepe.policies.learned import policy_dist, policy_params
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
from agilepe.rl.config import PPOConfig

EPS = 1e-8


@struct.dataclass
class TrainState:
    """Parameters, optimizer state and normalization statistics of one actor-critic pair."""

    actor_params: dict
    critic_params: dict
    opt_state: optax.OptState
    """One optimizer state over {"actor": actor_params, "critic": critic_params}."""
    obs_stats: RunningStats
    """Actor observation statistics (they belong to the policy: export them with it)."""
    critic_stats: RunningStats
    """Critic input statistics."""
    value_stats: RunningStats
    """Return statistics: the critic predicts (R − mean) / std when normalize_values."""
    step: Array
    """Optimizer steps taken (int32); the learning-rate schedule runs on it."""
    total_updates: int = struct.field(pytree_node=False, default=1)
    """Optimizer steps over the whole run (the schedule's horizon); static."""


@struct.dataclass
class Batch:
    """Flat rollout samples (leading dim = samples) for `update`; inputs are RAW (unnormalized)."""

    obs: Array
    critic_in: Array
    actions: Array
    logp: Array
    """log π_old(a|o) at the rollout."""
    values: Array
    """Critic outputs at the rollout (normalized when normalize_values): see `predict_values`."""
    advantages: Array
    returns: Array
    """Raw (unnormalized) value targets, advantages + raw values."""
    mask: Array | None = None
    """Sample weights (1 = real sample, 0 = padding / inactive agent); None = all ones."""


def masked_mean(x: Array, mask: Array | None = None) -> Array:
    """Mean of `x` weighted by `mask` (plain mean when None); 0 when every weight is 0."""
    if mask is None:
        return jnp.mean(x)
    m = jnp.asarray(mask, jnp.float32)
    return jnp.sum(x * m) / jnp.maximum(jnp.sum(m), EPS)


def standardize(x: Array, mask: Array | None = None) -> Array:
    """(x − mean) / (std + EPS) with the masked mean and (population) std."""
    mu = masked_mean(x, mask)
    return (x - mu) / (jnp.sqrt(masked_mean((x - mu) ** 2, mask)) + EPS)


def policy_loss(
    logp_new: Array, logp_old: Array, adv: Array, clip: float, mask: Array | None = None
) -> tuple[Array, Array, Array]:
    """(clipped surrogate loss, clip fraction, approx KL (k3: (ρ − 1) − log ρ)), masked means."""
    log_ratio = logp_new - logp_old
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv)
    loss = -masked_mean(surrogate, mask)
    clip_fraction = masked_mean((jnp.abs(ratio - 1.0) > clip).astype(jnp.float32), mask)
    approx_kl = masked_mean((ratio - 1.0) - log_ratio, mask)
    return loss, lax.stop_gradient(clip_fraction), lax.stop_gradient(approx_kl)


def truncated_is_loss(
    logp_new: Array, logp_old: Array, adv: Array, cap: float, mask: Array | None = None
) -> Array:
    """Off-policy policy-gradient loss −mean(sg(min(ρ, cap))·A·log π), ρ = π / π_old.

    Unlike the clipped surrogate, a ratio far below 1 shrinks the gradient of every sample alike
    instead of zeroing only those of negative advantage, so it carries no bias towards a wider
    policy (the surrogate's on samples the policy did not draw).
    """
    weight = lax.stop_gradient(jnp.minimum(jnp.exp(logp_new - logp_old), cap))
    return -masked_mean(weight * adv * logp_new, mask)


def value_loss(
    v_new: Array, v_old: Array, target: Array, clip: float, mask: Array | None = None
) -> Array:
    """½ masked mean of max(unclipped, clipped) squared error; clip 0 → plain squared error."""
    unclipped = (v_new - target) ** 2
    clipped = (v_old + jnp.clip(v_new - v_old, -clip, clip) - target) ** 2
    # With clip 0 the clipped branch would pin V to V_old, so 0 means "off", not "frozen".
    err = jnp.where(clip > 0, jnp.maximum(unclipped, clipped), unclipped)
    return 0.5 * masked_mean(err, mask)


def entropy_bonus(entropy: Array, mask: Array | None = None) -> Array:
    """Masked mean policy entropy (the total loss subtracts entropy_coef times it)."""
    return masked_mean(entropy, mask)


def explained_variance(pred: Array, target: Array, mask: Array | None = None) -> Array:
    """1 − Var(target − pred) / Var(target), masked; NaN when the target is constant."""
    var_t = masked_mean((target - masked_mean(target, mask)) ** 2, mask)
    res = target - pred
    var_r = masked_mean((res - masked_mean(res, mask)) ** 2, mask)
    return jnp.where(var_t > 0, 1.0 - var_r / jnp.maximum(var_t, EPS), jnp.nan)


def make_schedule(cfg: PPOConfig, total_updates: int) -> optax.Schedule:
    """Learning rate per SGD step: constant, or linear / cosine decay to 0 at total_updates."""
    if cfg.lr_schedule == "linear":
        return optax.linear_schedule(cfg.learning_rate, 0.0, total_updates)
    if cfg.lr_schedule == "cosine":
        return optax.cosine_decay_schedule(cfg.learning_rate, total_updates)
    return optax.constant_schedule(cfg.learning_rate)


def make_optimizer(cfg: PPOConfig, total_updates: int) -> optax.GradientTransformation:
    """Global-norm gradient clip → Adam with the configured schedule (total_updates SGD steps)."""
    if total_updates < 1:
        raise ValueError(f"total_updates = {total_updates} must be at least 1 optimizer step")
    return optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm),
        optax.adam(make_schedule(cfg, total_updates), eps=cfg.adam_eps),
    )


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6))
def init_train_state(
    key: Array,
    obs_dim: int,
    critic_dim: int,
    act_dim: int,
    net_cfg: NetworkConfig,
    ppo_cfg: PPOConfig,
    total_updates: int,
) -> TrainState:
    """Fresh networks, optimizer, statistics; total_updates = iterations × steps_per_update."""
    # Jitted as a whole (sizes and configs static): eager flax init dispatches op by op, slowly.
    k_actor, k_critic = jax.random.split(key)
    actor = init_actor(k_actor, obs_dim, act_dim, net_cfg)
    critic = init_critic(k_critic, critic_dim, net_cfg)
    tx = make_optimizer(ppo_cfg, total_updates)
    return TrainState(
        actor_params=actor,
        critic_params=critic,
        opt_state=tx.init({"actor": actor, "critic": critic}),
        obs_stats=N.init((obs_dim,)),
        critic_stats=N.init((critic_dim,)),
        value_stats=N.init(()),
        step=jnp.zeros((), jnp.int32),
        total_updates=total_updates,
    )


def restart_schedule(ts: TrainState, total_updates: int) -> TrainState:
    """`ts` with its learning-rate schedule started afresh over `total_updates` optimizer steps
    (networks, statistics and Adam's moments kept): a warm start's new training phase."""

    # A warm state's schedule has run to its own end: a linear decay would stay at 0.
    def zero(s):
        if isinstance(s, optax.ScaleByScheduleState):
            return s._replace(count=jnp.zeros_like(s.count))
        return s

    opt_state = jax.tree.map(
        zero, ts.opt_state, is_leaf=lambda s: isinstance(s, optax.ScaleByScheduleState)
    )
    return ts.replace(
        opt_state=opt_state, step=jnp.zeros_like(ts.step), total_updates=total_updates
    )


def _actor_in(ts: TrainState, obs: Array, cfg: PPOConfig) -> Array:
    """Raw observations → what the actor sees (normalized and clipped, if enabled)."""
    return N.normalize(ts.obs_stats, obs, cfg.obs_clip) if cfg.normalize_observations else obs


def _critic_in(ts: TrainState, x: Array, cfg: PPOConfig) -> Array:
    """Raw critic inputs → what the critic sees (normalized and clipped, if enabled)."""
    return N.normalize(ts.critic_stats, x, cfg.obs_clip) if cfg.normalize_observations else x


def act(
    ts: TrainState,
    key: Array,
    obs: Array,
    net_cfg: NetworkConfig,
    ppo_cfg: PPOConfig,
    deterministic: bool = False,
) -> tuple[Array, Array]:
    """(action (…, A), log π(a|o) (…,)) at raw `obs` (…, obs_dim); the mean when deterministic."""
    mean, log_std = policy_dist(policy_params(ts), obs, net_cfg, ppo_cfg)
    action = mean if deterministic else gaussian_sample(key, mean, log_std)
    return action, gaussian_log_prob(action, mean, log_std)


def predict_values(
    ts: TrainState, critic_in: Array, net_cfg: NetworkConfig, ppo_cfg: PPOConfig
) -> tuple[Array, Array]:
    """(critic output for Batch.values, raw value for GAE), each (…,), at raw `critic_in`."""
    v = critic_value(ts.critic_params, _critic_in(ts, critic_in, ppo_cfg), net_cfg)
    raw = N.denormalize(ts.value_stats, v) if ppo_cfg.normalize_values else v
    return v, raw


def update_obs_stats(
    ts: TrainState, obs: Array, critic_in: Array, mask: Array | None = None
) -> TrainState:
    """Fold raw actor observations and critic inputs (any leading dims, `mask` weights) in."""
    return ts.replace(
        obs_stats=N.update(ts.obs_stats, obs, mask),
        critic_stats=N.update(ts.critic_stats, critic_in, mask),
    )


def update(
    ts: TrainState,
    batch: Batch,
    key: Array,
    net_cfg: NetworkConfig,
    ppo_cfg: PPOConfig,
    mesh: Mesh | None = None,
    magnet: dict | None = None,
    augment: Callable[[Array, Array, Array], tuple[Array, Array]] | None = None,
) -> tuple[TrainState, dict[str, Array]]:
    """One PPO update on a flat batch: epochs × minibatches shuffled SGD steps; (state, metrics).

    With a `magnet` ({"actor", "obs_stats"} of a fixed policy and its weight "coef", a runtime
    scalar) the loss adds coef · KL(π ‖ π_magnet) on the batch's observations: magnetic mirror
    descent (Sokota et al., 2023), which pulls self-play towards a regularized equilibrium
    near the magnet instead of letting the policy drift where the game's signal is weak.

    With `augment` ((raw obs, actions, key) → the same samples in a transformed but equivalent
    world, e.g. `env.symmetry`) and `symmetry_coef` > 0, the loss adds symmetry_coef times the
    clipped surrogate on the transformed samples with the same advantages: what the policy
    learns at one wall it learns at every wall. A transformed action was drawn from the image
    of the rollout policy at the original observation, so by default (`symmetry_ratio`
    "behavior") its old log-probability is the original sample's (the transformations keep
    volume); "current" takes the rollout policy's at the transformed sample instead, which
    is not the density the action came from unless the policy is already symmetric. With
    `symmetry_form` "mirror" the term is instead the squared distance between the mean action
    at each transformed observation and the transformed mean of the rollout policy at the
    original (the mirror loss of Yu et al., 2018): no importance ratio, so no clipping that
    keeps only the transformed samples of positive advantage when the ratios start far from
    1. `truncated` weighs each transformed sample's policy gradient by its ratio (truncated at
    1 + clip) without PPO's clip, which would keep only the positive advantages there. Only
    the first `symmetry_fraction` of each (shuffled) minibatch enters the term.

    With a `mesh` (data parallelism, `rl.devices`) each minibatch is split over its devices:
    each computes its share of the forward and backward pass, and the losses' means (so the
    gradients) become all-reduces. The shuffle is the same permutation of the whole batch as on
    one device, so k devices take the same SGD steps; it costs one exchange of samples between
    the devices per update (XLA gathers the batch before the epochs).
    """
    cfg = ppo_cfg
    n, m = batch.logp.shape[0], cfg.minibatches
    if n % m:
        raise ValueError(
            f"batch of {n} samples does not split into minibatches = {m}: "
            f"the sample count must be a multiple of it"
        )
    mask = jnp.ones((n,), jnp.float32) if batch.mask is None else batch.mask.astype(jnp.float32)
    value_stats = ts.value_stats
    values_raw, targets = batch.values, batch.returns
    if cfg.normalize_values:
        values_raw = N.denormalize(value_stats, batch.values)
        value_stats = N.update(value_stats, batch.returns, mask)
        targets = N.normalize(value_stats, batch.returns)
    data = {
        "obs": _actor_in(ts, batch.obs, cfg),
        "critic_in": _critic_in(ts, batch.critic_in, cfg),
        "actions": batch.actions,
        "logp": batch.logp,
        # The value clip is a trust region on the critic's output, as in MAPPO: around the
        # rollout's output itself, not re-expressed in the new statistics (after a large shift
        # of the return statistics that would put every prediction outside it and freeze the
        # critic for the update).
        "values": batch.values,
        "advantages": batch.advantages,
        "targets": targets,
        "mask": mask,
    }
    if augment is not None and cfg.symmetry_coef > 0:
        k_aug = jax.random.fold_in(key, 1)
        if cfg.symmetry_form == "mirror":
            # The image of the mean is the mean of the image: the action maps are linear.
            mean0, _ = actor_dist(ts.actor_params, data["obs"], net_cfg)
            obs_aug, data["mirror_target"] = augment(batch.obs, mean0, k_aug)
        else:
            obs_aug, data["actions_aug"] = augment(batch.obs, batch.actions, k_aug)
        data["obs_aug"] = _actor_in(ts, obs_aug, cfg)
        if cfg.symmetry_form != "mirror" and cfg.symmetry_ratio == "current":
            # "behavior" divides by the batch's own logp
            mean0, log_std0 = actor_dist(ts.actor_params, data["obs_aug"], net_cfg)
            data["logp_aug"] = gaussian_log_prob(data["actions_aug"], mean0, log_std0)
    share = max(1, round(cfg.symmetry_fraction * (n // m)))  # per minibatch, static
    if magnet is not None:  # the magnet is fixed: its outputs once per update, not per step
        data["magnet_mean"], data["magnet_log_std"] = policy_dist(magnet, batch.obs, net_cfg, cfg)
    tx = make_optimizer(cfg, ts.total_updates)
    schedule = make_schedule(cfg, ts.total_updates)

    def loss_fn(params: dict, mb: dict) -> tuple[Array, dict]:
        mean, log_std = actor_dist(params["actor"], mb["obs"], net_cfg)
        logp = gaussian_log_prob(mb["actions"], mean, log_std)
        adv = mb["advantages"]
        if cfg.normalize_advantages:
            adv = standardize(adv, mb["mask"])
        pl, clip_fraction, approx_kl = policy_loss(logp, mb["logp"], adv, cfg.clip, mb["mask"])
        v = critic_value(params["critic"], mb["critic_in"], net_cfg)
        vl = value_loss(v, mb["values"], mb["targets"], cfg.value_clip, mb["mask"])
        ent = entropy_bonus(gaussian_entropy(log_std), mb["mask"])
        total = pl + cfg.value_coef * vl - cfg.entropy_coef * ent
        aux = {
            "policy_loss": pl,
            "value_loss": vl,
            "entropy": ent,
            "approx_kl": approx_kl,
            "clip_fraction": clip_fraction,
        }
        if "obs_aug" in mb:
            k = share
            mean_g, log_std_g = actor_dist(params["actor"], mb["obs_aug"][:k], net_cfg)
            if "mirror_target" in mb:
                err = jnp.sum((mean_g - mb["mirror_target"][:k]) ** 2, -1)
                aux["symmetry_loss"] = masked_mean(err, mb["mask"][:k])
            else:
                logp_g = gaussian_log_prob(mb["actions_aug"][:k], mean_g, log_std_g)
                old = mb.get("logp_aug", mb["logp"])[:k]
                if cfg.symmetry_form == "truncated":
                    aux["symmetry_loss"] = truncated_is_loss(
                        logp_g, old, adv[:k], 1.0 + cfg.clip, mb["mask"][:k]
                    )
                else:
                    aux["symmetry_loss"], _, _ = policy_loss(
                        logp_g, old, adv[:k], cfg.clip, mb["mask"][:k]
                    )
            total = total + cfg.symmetry_coef * aux["symmetry_loss"]
        if magnet is not None:
            kl = gaussian_kl(mean, log_std, mb["magnet_mean"], mb["magnet_log_std"])
            aux["magnet_kl"] = masked_mean(kl, mb["mask"])
            total = total + magnet["coef"] * aux["magnet_kl"]
        return total, aux

    def sgd_step(carry: tuple, mb: dict) -> tuple[tuple, dict]:
        params, opt_state, step = carry
        grads, metrics = jax.grad(loss_fn, has_aux=True)(params, mb)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        metrics["grad_norm"] = optax.tree.norm(grads)
        metrics["learning_rate"] = jnp.asarray(schedule(step), jnp.float32)
        return (params, opt_state, step + 1), metrics

    # Without the constraint GSPMD may leave the gathered minibatches whole on every device and
    # repeat the SGD there; a minibatch that does not split evenly is left to it.
    spread = mesh is not None and mesh.size > 1 and (n // m) % mesh.size == 0

    def epoch(carry: tuple, k: Array) -> tuple[tuple, dict]:
        perm = jax.random.permutation(k, n)
        mbs = jax.tree.map(lambda x: x[perm].reshape((m, n // m) + x.shape[1:]), data)
        if spread:
            axis = mesh.axis_names[0]
            mbs = lax.with_sharding_constraint(mbs, NamedSharding(mesh, P(None, axis)))
        return lax.scan(sgd_step, carry, mbs)

    params = {"actor": ts.actor_params, "critic": ts.critic_params}
    carry = (params, ts.opt_state, ts.step)
    (params, opt_state, step), per_step = lax.scan(epoch, carry, jax.random.split(key, cfg.epochs))
    metrics = jax.tree.map(jnp.mean, per_step)
    metrics["learning_rate"] = per_step["learning_rate"][-1, -1]
    metrics["explained_variance"] = explained_variance(values_raw, batch.returns, mask)
    ts = ts.replace(
        actor_params=params["actor"],
        critic_params=params["critic"],
        opt_state=opt_state,
        value_stats=value_stats,
        step=step,
    )
    if cfg.normalize_observations:
        ts = update_obs_stats(ts, batch.obs, batch.critic_in, mask)
    return ts, metrics
