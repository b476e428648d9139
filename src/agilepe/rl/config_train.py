"""Configuration of a training run (`agilepe train`) and its presets.

A preset is a partial YAML file under `agilepe/presets/`; `--config FILE` and `--set a.b=v`
apply on top, and the resolved config is written into the run directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agilepe.config import (
    SECTIONS,
    ConfigError,
    Validated,
    bounded,
    choice,
    from_dict,
    nested,
    override,
    read_yaml,
    section_data,
)
from agilepe.env.config import EnvConfig
from agilepe.env.roles import ROLES, Role
from agilepe.policies.learned import LearnedPolicy
from agilepe.policies.networks import NetworkConfig
from agilepe.policies.scripted import resolve
from agilepe.rl.config import PPOConfig
from agilepe.rl.curriculum import CurriculumConfig

PRESETS_DIR = Path(__file__).resolve().parent.parent / "presets"
"""Where the preset YAML files live (shipped with the package)."""


@dataclass(frozen=True)
class ConvergenceConfig(Validated):
    """When a role's first stage (the warm-up) counts as converged: a windowed plateau."""

    enabled: bool = True
    """End a role's first stage early once its metric plateaus (only after the curriculum ends)."""
    window: int = bounded(20, 1, 100_000)
    """Iterations per window: the mean of the last window is compared to the window before it."""
    tolerance: float = bounded(0.01, 0.0, 1.0)
    """Converged when the newer window's mean metric improved by less than this."""
    min_iterations: int = bounded(40, 0, 10**9)
    """Iterations at full curriculum before convergence may be declared."""


@dataclass(frozen=True)
class RefineConfig(Validated):
    """The second reward stage: a higher smoothness weight under full actuator noise."""

    enabled: bool = True
    """Run the second stage after the first (warm-started from it; both checkpoints are kept)."""
    frames: int = bounded(2_000_000, 1, 10**13)
    """Training frames of the second stage, per role."""
    smooth_weight: float = bounded(0.5, 0.0, 100.0)
    """Smoothness weight reached at the end of the ramp (stage one uses env.reward.smooth)."""
    ramp_fraction: float = bounded(0.5, 0.0, 1.0)
    """Fraction of the second stage over which the weight ramps linearly up."""
    randomization: float = bounded(1.0, 0.0, 1.0)
    """Domain-randomization and actuator-noise strength during the second stage."""


@dataclass(frozen=True)
class TrainConfig(Validated):
    """One training run: who learns, against whom, for how long, and every sub-config."""

    role: str = choice("pursuer", "pursuer", "evader", "both")
    """Learning role; "both" is the paper's warm-up: the roles alternate iterations."""
    evader_opponent: str = "scripted:flee"
    """What a learning pursuer faces: scripted:<name>[:omniscient] or a run directory."""
    pursuer_opponent: str = "scripted:pn"
    """What a learning evader faces: scripted:<name>[:omniscient] or a run directory."""
    frames: int = bounded(10_000_000, 1, 10**13)
    """Training frames (arena steps) of the first stage, per role."""
    seed: int = bounded(0, 0, 2**31 - 1)
    """PRNG seed: the same seed and config give the same run."""
    checkpoint_every: int = bounded(50, 1, 10**9)
    """Iterations between periodic checkpoints."""
    keep_checkpoints: int = bounded(3, 1, 10_000)
    """Periodic checkpoints kept (stage and final checkpoints are always kept)."""
    tensorboard: bool = True
    """Write TensorBoard event files beside metrics.jsonl."""
    devices: int = bounded(0, 0, 65_536)
    """Devices the arenas are split over, data-parallel (0: every device JAX sees)."""
    env: EnvConfig = nested(EnvConfig)
    """The environment."""
    net: NetworkConfig = nested(NetworkConfig)
    """Actor and critic networks."""
    ppo: PPOConfig = nested(PPOConfig)
    """PPO / MAPPO hyperparameters."""
    curriculum: CurriculumConfig = nested(CurriculumConfig)
    """Online curriculum of the first stage."""
    convergence: ConvergenceConfig = nested(ConvergenceConfig)
    """Plateau rule that ends the first stage early."""
    refine: RefineConfig = nested(RefineConfig)
    """The second reward stage."""

    def check(self) -> None:
        """Cross-field rules: opponents are scripted names of the right role or directories;
        the arenas split evenly over the devices."""
        if self.devices and self.ppo.num_envs % self.devices:
            raise ConfigError(
                f"ppo.num_envs = {self.ppo.num_envs} must be a multiple of devices = "
                f"{self.devices}: the arenas are split evenly over the devices (--devices "
                "chooses how many)"
            )
        for field, role in (("evader_opponent", "evader"), ("pursuer_opponent", "pursuer")):
            spec = getattr(self, field)
            if spec.startswith("scripted:"):
                policy = resolve(spec)
                if policy.role != role:
                    raise ConfigError(f"{field} = {spec!r} is a {policy.role}, not a {role}")
            elif not spec:
                raise ConfigError(f"{field} must name an opponent (scripted:<name> or a run)")

    @property
    def roles(self) -> tuple[str, ...]:
        """The learning roles, in the order their iterations alternate."""
        return ROLES if self.role == "both" else (self.role,)

    def opponent_for(self, role: str) -> str:
        """The opponent spec a learner of `role` faces."""
        return self.evader_opponent if role == "pursuer" else self.pursuer_opponent

    def policy(
        self, role: Role, deterministic: bool = True, label: str = "learned"
    ) -> LearnedPolicy:
        """The learned policy of `role` these networks train (its params come separately)."""
        return LearnedPolicy(role, self.net, self.ppo, deterministic, label)

    @property
    def frames_per_iteration(self) -> int:
        """Arena steps collected per iteration: num_envs × num_steps."""
        return self.ppo.num_envs * self.ppo.num_steps


def presets() -> list[str]:
    """Names of the shipped presets."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))


def load_config(
    preset: str | None = None, file: str | None = None, sets: list[str] | None = None
) -> TrainConfig:
    """Defaults, then the preset, then a YAML file, then `field=value` overrides; validated.

    The file may be a train config or a league config (its `train` section is used); the
    overrides' paths are relative to the train config or full tree paths (`train.…`).
    """
    data: dict = {}
    if preset is not None:
        path = PRESETS_DIR / f"{preset}.yaml"
        if not path.exists():
            raise ConfigError(f"unknown preset {preset!r}: choose one of {', '.join(presets())}")
        data = _merge(data, read_yaml(path))
    if file is not None:
        extra = section_data(read_yaml(file), TrainConfig, SECTIONS["train"])
        try:
            from_dict(TrainConfig, _merge(data, extra))
        except ConfigError as e:
            raise ConfigError(f"{file}: {e}") from None
        data = _merge(data, extra)
    cfg = from_dict(TrainConfig, data)
    return override(cfg, sets or [], SECTIONS["train"])


def _merge(base: dict, extra: dict) -> dict:
    """Nested dict update: `extra` wins, sub-mappings merge."""
    if not isinstance(extra, dict):
        raise ConfigError(f"a config file must hold a mapping, got {extra!r}")
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
