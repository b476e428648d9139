"""Configuration of the RL core: PPO / MAPPO hyperparameters (the network's is `policies.networks`)."""

from __future__ import annotations

from dataclasses import dataclass

from agilepe.config import ConfigError, Validated, bounded, choice


@dataclass(frozen=True)
class PPOConfig(Validated):
    """PPO with MAPPO's practical choices (value normalization, value clipping, shared critic)."""

    num_envs: int = bounded(256, 1, 1_048_576)
    """Parallel arenas stepped in one rollout."""
    num_steps: int = bounded(64, 1, 100_000)
    """Rollout length T: environment steps per arena between two updates."""
    epochs: int = bounded(4, 1, 100)
    """Passes over the rollout batch per update."""
    minibatches: int = bounded(4, 1, 4096)
    """Minibatches per epoch; the batch size must be divisible by it."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor γ."""
    gae_lambda: float = bounded(0.95, 0.0, 1.0)
    """GAE λ: 0 is one-step TD, 1 is Monte Carlo."""
    clip: float = bounded(0.2, 0.0, 1.0, lo_open=True)
    """PPO ratio clip ε: the ratio is clipped to [1 − ε, 1 + ε]."""
    value_clip: float = bounded(0.2, 0.0, 100.0)
    """Clip of the critic output around its rollout value (normalized units); 0 disables it."""
    entropy_coef: float = bounded(0.0, 0.0, 1.0)
    """Weight of the entropy bonus in the total loss."""
    value_coef: float = bounded(0.5, 0.0, 100.0)
    """Weight of the value loss in the total loss."""
    max_grad_norm: float = bounded(0.5, 0.0, 1000.0, lo_open=True)
    """Global gradient norm clip, applied to actor and critic gradients together."""
    learning_rate: float = bounded(3e-4, 0.0, 1.0, lo_open=True)
    """Initial Adam learning rate."""
    lr_schedule: str = choice("linear", "constant", "linear", "cosine")
    """Learning-rate schedule over the run: constant, linear decay to 0, or cosine decay to 0."""
    adam_eps: float = bounded(1e-5, 0.0, 1.0, lo_open=True)
    """Adam ε (CleanRL uses 1e-5 rather than the 1e-8 default)."""
    normalize_advantages: bool = True
    """Standardize advantages within each minibatch (masked)."""
    normalize_observations: bool = True
    """Normalize actor and critic inputs by running statistics (frozen during an iteration)."""
    normalize_values: bool = True
    """Critic predicts value targets normalized by running return statistics (MAPPO ValueNorm)."""
    obs_clip: float = bounded(10.0, 0.0, 1e6, lo_open=True)
    """Normalized observations are clipped to [−obs_clip, obs_clip]."""
    symmetry_coef: float = bounded(0.0, 0.0, 10.0)
    """Weight of the policy loss on each batch mirrored and turned by the arena's symmetries
    (one random element per sample, `env.symmetry`); 0 turns it off."""
    symmetry_group: str = choice("all", "all", "mirror")
    """Which symmetries `symmetry_coef` uses: all of the floor's, or only the mirror y → −y."""
    symmetry_ratio: str = choice("behavior", "behavior", "current")
    """The transformed samples' old log-probability: the rollout's at the original sample
    (`behavior`, the density the transformed action was drawn from) or the rollout policy's
    at the transformed sample (`current`, every ratio starts at 1)."""
    symmetry_form: str = choice("surrogate", "surrogate", "mirror", "truncated")
    """How the symmetry enters the loss: the clipped surrogate on the transformed samples
    (`surrogate`), the squared distance between the mean action at each transformed
    observation and the image of the rollout policy's mean at the original (`mirror`), or
    the importance-weighted policy gradient with the ratio truncated at 1 + clip and not
    clipped below (`truncated`)."""
    symmetry_fraction: float = bounded(1.0, 0.0, 1.0, lo_open=True)
    """Share of each minibatch whose transformed copy enters the symmetry loss (its cost scales
    with it; the samples are the minibatch's first, which the shuffle makes random)."""

    def check(self) -> None:
        """Cross-field rule: the per-arena rollout splits evenly into minibatches."""
        samples = self.num_envs * self.num_steps
        if samples % self.minibatches:
            raise ConfigError(
                f"minibatches = {self.minibatches} must divide num_envs × num_steps = {samples}"
            )

    @property
    def steps_per_update(self) -> int:
        """Optimizer steps per call of `update`: epochs × minibatches."""
        return self.epochs * self.minibatches
