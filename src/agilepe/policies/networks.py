"""Actor and critic MLPs (flax.linen) and the diagonal-Gaussian policy math.

    actor:  obs → MLP → mean (…, A);  log_std (A,) is a free, state-independent parameter
    critic: x   → MLP → V (…,)

Actions are unbounded Gaussian samples (the environment clips them to [−1, 1]); deterministic
evaluation uses the mean. Every function takes any leading batch dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import Array

from agilepe.config import ConfigError, Validated, bounded, choice

MAX_LAYERS = 8
"""Deepest MLP a config may ask for (hidden layers)."""


@dataclass(frozen=True)
class NetworkConfig(Validated):
    """Actor and critic MLPs: widths, activation, normalization, initialization."""

    actor_hidden: tuple[int, ...] = bounded((256, 256), 1, 4096)
    """Hidden layer widths of the actor MLP (1 to 8 layers, each 1 to 4096 units)."""
    critic_hidden: tuple[int, ...] = bounded((256, 256), 1, 4096)
    """Hidden layer widths of the critic MLP (1 to 8 layers, each 1 to 4096 units)."""
    activation: str = choice("tanh", "tanh", "relu", "elu", "silu")
    """Nonlinearity after every hidden layer."""
    layer_norm: bool = False
    """Apply LayerNorm after every hidden Dense layer, before the activation."""
    init: str = choice("orthogonal", "orthogonal", "lecun")
    """Weight init: orthogonal (gain √2 hidden, 0.01 policy head, 1 value head) or LeCun normal."""
    log_std_init: float = bounded(-0.5, -5.0, 2.0)
    """Initial state-independent log standard deviation of the Gaussian policy."""

    def check(self) -> None:
        """Cross-field rule: each MLP has between 1 and MAX_LAYERS hidden layers."""
        for name in ("actor_hidden", "critic_hidden"):
            hidden = getattr(self, name)
            if not 1 <= len(hidden) <= MAX_LAYERS:
                raise ConfigError(
                    f"{name} = {hidden!r} must have 1 to {MAX_LAYERS} layers, got {len(hidden)}"
                )


LOG_2PI = math.log(2.0 * math.pi)

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu, "silu": nn.silu}
"""The nonlinearities NetworkConfig.activation may name."""


def _kernel_init(scheme: str, gain: float) -> nn.initializers.Initializer:
    """Orthogonal init with `gain` (CleanRL), or LeCun normal (gain ignored: flax's default)."""
    if scheme == "orthogonal":
        return nn.initializers.orthogonal(gain)
    return nn.initializers.lecun_normal()


def _dense(features: int, scheme: str, gain: float) -> nn.Dense:
    """Dense layer with the configured kernel init and zero bias."""
    return nn.Dense(
        features, kernel_init=_kernel_init(scheme, gain), bias_init=nn.initializers.zeros
    )


class MLP(nn.Module):
    """Hidden layers Dense → (LayerNorm) → activation; returns the last hidden features."""

    hidden: tuple[int, ...]
    activation: str = "tanh"
    layer_norm: bool = False
    init_scheme: str = "orthogonal"  # not `init`: that name is flax's Module.init

    @nn.compact
    def __call__(self, x: Array) -> Array:
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            x = _dense(width, self.init_scheme, math.sqrt(2.0))(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = act(x)
        return x


class Actor(nn.Module):
    """Gaussian policy: (mean (…, A), log_std (A,))."""

    act_dim: int
    cfg: NetworkConfig

    @nn.compact
    def __call__(self, obs: Array) -> tuple[Array, Array]:
        c = self.cfg
        h = MLP(c.actor_hidden, c.activation, c.layer_norm, c.init)(obs)
        # A 0.01 head starts the policy near mean 0 for every observation (CleanRL, Andrychowicz
        # et al. 2021), so early behaviour is set by log_std alone.
        mean = _dense(self.act_dim, c.init, 0.01)(h)
        log_std = self.param(
            "log_std", nn.initializers.constant(c.log_std_init), (self.act_dim,), jnp.float32
        )
        return mean, log_std


class Critic(nn.Module):
    """Value function: scalar per input row."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, x: Array) -> Array:
        c = self.cfg
        h = MLP(c.critic_hidden, c.activation, c.layer_norm, c.init)(x)
        return _dense(1, c.init, 1.0)(h)[..., 0]


def init_actor(key: Array, obs_dim: int, act_dim: int, cfg: NetworkConfig) -> dict:
    """Fresh actor parameters for observations of size `obs_dim` and actions of size `act_dim`."""
    return Actor(act_dim, cfg).init(key, jnp.zeros((1, obs_dim), jnp.float32))["params"]


def init_critic(key: Array, in_dim: int, cfg: NetworkConfig) -> dict:
    """Fresh critic parameters for inputs of size `in_dim`."""
    return Critic(cfg).init(key, jnp.zeros((1, in_dim), jnp.float32))["params"]


def actor_dist(params: dict, obs: Array, cfg: NetworkConfig) -> tuple[Array, Array]:
    """(mean, log_std), both (…, act_dim), of the policy at normalized `obs` (…, obs_dim)."""
    # The action size is read from the parameters so callers need not carry it around.
    mean, log_std = Actor(params["log_std"].shape[-1], cfg).apply({"params": params}, obs)
    return mean, jnp.broadcast_to(log_std, mean.shape)


def critic_value(params: dict, x: Array, cfg: NetworkConfig) -> Array:
    """Critic output (…,) at (already normalized) inputs `x` (…, in_dim)."""
    return Critic(cfg).apply({"params": params}, x)


def gaussian_sample(key: Array, mean: Array, log_std: Array) -> Array:
    """Sample of the diagonal Gaussian N(mean, exp(log_std)²), shape of `mean`."""
    noise = jax.random.normal(key, jnp.shape(mean), jnp.result_type(mean))
    return mean + jnp.exp(log_std) * noise


def gaussian_log_prob(x: Array, mean: Array, log_std: Array) -> Array:
    """log N(x; mean, exp(log_std)²) summed over the last (action) axis → (…,)."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * LOG_2PI, axis=-1)


def gaussian_kl(mean: Array, log_std: Array, ref_mean: Array, ref_log_std: Array) -> Array:
    """KL(N(mean, σ²) ‖ N(ref_mean, σ_ref²)) of diagonal Gaussians, summed over the last axis."""
    ratio = jnp.exp(2.0 * (log_std - ref_log_std))
    z = (mean - ref_mean) * jnp.exp(-ref_log_std)
    return jnp.sum(0.5 * (ratio + z * z - 1.0) - (log_std - ref_log_std), axis=-1)


def gaussian_entropy(log_std: Array) -> Array:
    """Entropy of the diagonal Gaussian, summed over the last axis → (…,)."""
    return jnp.sum(log_std + 0.5 * (1.0 + LOG_2PI), axis=-1)
