"""Configuration of the pursuit-evasion environment (static shapes and nominal values)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from agilepe.config import ConfigError, Validated, bounded, choice, nested
from agilepe.sim.config import SimConfig


@dataclass(frozen=True)
class RewardConfig(Validated):
    """Default reward weights and limits; the weights travel at runtime in `EnvParams`."""

    d_max: float = bounded(10.0, 0.1, 100.0)
    """D_max (m): the distance the FOV-distance core uses when the evader is not seen."""
    fov_dist: float = bounded(1.0, 0.0, 100.0)
    """Weight of the zero-sum core: pursuer gets w·(1 − d̃/D_max), evader the negative."""
    speed_limit: float = bounded(5.0, 0.1, 50.0)
    """Structural speed limit (m/s) above which the overspeed cost applies."""
    speed: float = bounded(0.1, 0.0, 100.0)
    """Weight of the overspeed cost w·(exp(k·(|v| − v_max)) − 1) above the limit."""
    speed_sharpness: float = bounded(2.0, 0.0, 20.0)
    """k (s/m) of the exponential overspeed cost."""
    speed_cap: float = bounded(10.0, 0.0, 1e6)
    """Largest unweighted overspeed cost per step: a diverging drone pays w·cap, not e^(k·Δv)."""
    edge_margin: float = bounded(0.75, 0.0, 1.5)
    """Distance (m) from walls, floor and ceiling inside which the boundary cost applies."""
    edge_brake: float = bounded(5.0, 0.0, 50.0)
    """Deceleration (m/s²) the boundary cost assumes a drone can brake at: it is also charged
    where the drone would stop, p + v·(lag + |v| / (2·brake)), so a dash at a wall costs before
    the wall is within the margin; 0 charges the position only (the paper's form)."""
    edge_lag: float = bounded(0.15, 0.0, 2.0)
    """Seconds (s) before braking starts in that prediction: actuator delay and the turn of
    the thrust axis at the rate limit."""
    edge: float = bounded(2.0, 0.0, 100.0)
    """Weight of the quadratic boundary cost w·Σ((margin − distance)/margin)².

    Strong enough that hugging a wall costs more than the view it buys: at 0.5 / 0.5 m learned
    pursuers still left the arena in 11 % of evaluation episodes after 64 M frames; at
    2.0 / 0.75 m in under 1 % after 24 M."""
    close: float = bounded(0.5, 0.0, 100.0)
    """Weight of the quadratic proximity cost below the safety distance."""
    smooth: float = bounded(0.05, 0.0, 100.0)
    """Weight of the smoothness cost w·‖a_t − a_{t−1}‖² on normalized CTBR commands."""
    out_of_bounds: float = bounded(100.0, 0.0, 10000.0)
    """Terminal penalty for leaving the arena, touching the floor or hitting an obstacle.

    One discounted horizon of the worst core reward (w_fov / (1 − γ) = 100 at γ = 0.99), so that
    a watched evader never gains by crashing now; `alive` removes the gain from crashing later."""
    collision: float = bounded(100.0, 0.0, 10000.0)
    """Terminal penalty for both agents of a mid-air collision (as large, for the same reason)."""
    alive: float = bounded(1.0, 0.0, 100.0)
    """Reward per step to every agent while the episode goes on (and, at an early end, the rest
    of it to each agent that did not fail): ending an episode then costs the agent that ends it.

    The evader's zero-sum core is never positive, so without it an early end saves the evader
    the rest of the episode's cost: at 0 the warm-up evader left the arena in 87 % of its
    training episodes after 6 M frames (README, "Why learned drones left the arena")."""
    forfeit: float = bounded(0.0, 0.0, 10.0)
    """Weight (× `fov_dist`) of the zero-sum core over the steps an early end leaves unplayed,
    scored like the in-FOV rate: a lost evader (left, crashed or captured) as seen at distance
    0 for the rest, a crashed pursuer as blind; paid at the last step."""
    exit_bonus: float = bounded(0.0, 0.0, 10000.0)
    """Reward to every evader at the step a pursuer leaves the arena or flies into an obstacle;
    0 (the game) pays none. A static weight: a league's main evader exploiter trains with it
    (`league.exploiter_exit_bonus`) to look for states the pursuer leaves from."""
    forfeit_horizon: float = bounded(100.0, 1.0, 1e6)
    """H (steps): the unplayed rest of an episode is worth Σ_k≤R (1 − 1/H)^k steps, its
    discounted length at PPO's γ = 1 − 1/H (0.99 ⇔ 100)."""


@dataclass(frozen=True)
class EnvConfig(Validated):
    """The arena, the teams, perception, episode limits and reward."""

    STORED_BEFORE: ClassVar[dict[str, str]] = {"own_attitude": "quaternion", "obs_frame": "world"}
    """Fields added since configs were first stored, each with the value that a complete
    stored config without it (a checkpoint's, a run's config.yaml) was trained with."""

    sim: SimConfig = nested(SimConfig)
    """Flight dynamics, actuator and domain randomization."""
    num_pursuers: int = bounded(1, 1, 8)
    """Pursuers (listed first in every per-agent array)."""
    num_evaders: int = bounded(1, 1, 8)
    """Evaders (listed after the pursuers)."""
    arena: tuple[float, float, float] = bounded((6.0, 6.0, 3.0), 1.0, 100.0)
    """Arena size (m): x and y centred on the origin, z from the floor (0) up."""
    num_obstacles: int = bounded(0, 0, 16)
    """Vertical cylinder obstacles placed per episode (0 in the paper's experiments)."""
    obstacle_radius: tuple[float, float] = bounded((0.2, 0.4), 0.01, 2.0)
    """Range of obstacle radii (m)."""
    obstacle_height: tuple[float, float] = bounded((1.5, 3.0), 0.1, 100.0)
    """Range of obstacle heights (m) from the floor."""
    obstacle_gap: float = bounded(0.3, 0.0, 5.0)
    """Least free gap (m) between obstacles, and between an obstacle and a spawn."""
    spawn_separation: tuple[float, float] = bounded((1.5, 4.0), 0.0, 100.0)
    """Range of each evader's initial distance to the nearest pursuer (m)."""
    spawn_margin: float = bounded(0.8, 0.0, 5.0)
    """Least distance (m) of a spawn from the walls."""
    spawn_height: tuple[float, float] = bounded((1.0, 2.0), 0.05, 100.0)
    """Range of spawn heights (m)."""
    pinned_bearing: float = bounded(30.0, 0.0, 180.0)
    """Half-width (°) of the evader's bearing off the pursuer's heading in a pinned start
    (`arena.pinned_start`): 30 keeps it in the cone, 90 reaches beside the pursuer."""
    fov_half_angle: float = bounded(45.0, 0.1, 180.0)
    """Nominal FOV cone half-angle (degrees) about body +x; used by the reward and metrics."""
    detection_range: float = bounded(10.0, 0.1, 1000.0)
    """Detection range (m) of the FOV cone."""
    dropout_rate: float = bounded(0.0, 0.0, 10.0)
    """Rate (1/s) at which each opponent's detection starts to drop out of the observation, at
    full randomization strength (scaled by it, so 0 at nominal evaluation; off when
    `sim.randomization` is disabled). Reward and metrics keep the true cone."""
    dropout_duration: tuple[float, float] = bounded((0.3, 2.0), 0.0, 30.0)
    """Range (s) of one dropout's length, drawn uniformly."""
    pose_latency: float = bounded(0.0, 0.0, 0.1)
    """Age (s) of the positions and attitudes the observation is built from: a mocap pose's
    latency plus its wait for the control tick (about 8 ms for 120 Hz poses arriving 4 ms
    late); 0 observes the present. Reward, metrics and visibility keep the true state."""
    velocity_latency: float = bounded(0.0, 0.0, 0.1)
    """Age (s) of the velocities in the observation: the pose's age plus the estimator's lag
    (a 5-sample slope of 120 Hz poses lags 17 ms, so about 25 ms in all)."""
    latency_jitter: float = bounded(0.5, 0.0, 1.0)
    """Relative per-episode spread of both ages at full randomization strength: each drone's
    age is nominal × (1 ± jitter · strength), held for the episode."""
    history: int = bounded(5, 1, 64)
    """H: steps of opponent history in the observation."""
    history_mode: str = choice("steps", "steps", "sightings")
    """What the H history entries are: the last H control steps, masked where the opponent
    was not visible (`steps`), or the last H steps it was visible, each seen from the drone's
    current position and flagged 0.5 once older than this step (`sightings`: a memory of
    where it went, its age in `since_seen`)."""
    command_history: int = bounded(3, 1, 16)
    """Past CTBR commands (normalized) of the agent itself in its observation."""
    observed_obstacles: int = bounded(2, 0, 16)
    """Nearest obstacles in each observation (padded and flagged when there are fewer)."""
    mask_value: float = bounded(0.0, -100.0, 100.0)
    """Fill value of opponent entries that were not visible at that step."""
    own_attitude: str = choice("quaternion", "quaternion", "positive", "axes")
    """How an agent observes its own attitude: the integrated quaternion (it enters w < 0
    after a turn past 180°, a half spawns never start in), the quaternion with w ≥ 0
    (`positive`: the spawns' half, with a jump where a level drone faces yaw 180°), or its body
    x and z axes (`axes`: continuous and unique, as the opponent's attitude is observed). In the
    heading frame the first two are both the yaw-free tilt quaternion, and the axes are turned
    with the heading."""
    obs_frame: str = choice("heading", "world", "heading")
    """The frame the observation's vectors are in: the agent's heading frame, turned with its
    yaw (`heading`: adds the heading and 8 wall rays), or the world's axes (`world`)."""
    observe_heading: bool = True
    """In the heading frame, include the own heading (cos ψ, sin ψ). Without it nothing in the
    observation tells one side wall from another, so a policy acts alike at each quarter turn
    of a square arena (limited scripts then read their own yaw from the state)."""
    wall_nearness: float = bounded(0.0, 0.0, 10.0)
    """How the heading frame's wall rays are observed: 0 as distances d (m), > 0 as the
    nearness exp(−d / wall_nearness), which is near 0 away from the walls and so stands out,
    after the input normalization, close to one."""
    episode_steps: int = bounded(1250, 1, 1_000_000)
    """Time limit in control steps (1250 × 16 ms = 20 s); reaching it truncates."""
    collision_distance: float = bounded(0.25, 0.01, 5.0)
    """Inter-agent distance (m) below which agents collide (ends the episode; a capture)."""
    safety_distance: float = bounded(0.6, 0.01, 10.0)
    """Inter-agent distance (m) below which the proximity cost applies."""
    drone_radius: float = bounded(0.1, 0.0, 1.0)
    """Drone radius (m) for obstacle contact."""
    reward: RewardConfig = nested(RewardConfig)
    """Reward weights and limits."""

    def check(self) -> None:
        """Cross-field rules: ordered ranges, spawns that fit the arena."""
        for name in (
            "obstacle_radius",
            "obstacle_height",
            "spawn_separation",
            "spawn_height",
            "dropout_duration",
        ):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ConfigError(f"{name} = {(lo, hi)!r} must satisfy low <= high")
        if self.spawn_height[1] >= self.arena[2]:
            raise ConfigError(
                f"spawn_height = {self.spawn_height!r} must stay below the ceiling {self.arena[2]}"
            )
        if 2 * self.spawn_margin >= min(self.arena[:2]):
            raise ConfigError(
                f"spawn_margin = {self.spawn_margin} leaves no room in arena {self.arena!r}"
            )
        cell = 2.0 * self.obstacle_radius[1] + self.obstacle_gap
        cells = int(min(self.arena[:2]) // cell) ** 2
        if self.num_obstacles > cells:
            raise ConfigError(
                f"num_obstacles = {self.num_obstacles} does not fit: at most {cells} cylinders of radius "
                f"{self.obstacle_radius[1]} with gap {self.obstacle_gap} in arena {self.arena[:2]}"
            )
        if self.wall_nearness > 0 and self.obs_frame != "heading":
            raise ConfigError(
                f"wall_nearness = {self.wall_nearness} needs obs_frame = heading (it is "
                f"{self.obs_frame!r}): only the heading frame observes the walls"
            )
        if not self.observe_heading and self.obs_frame != "heading":
            raise ConfigError(
                f"observe_heading = false needs obs_frame = heading (it is {self.obs_frame!r}): "
                "only the heading frame observes the heading"
            )
        if self.safety_distance < self.collision_distance:
            raise ConfigError("safety_distance must be >= collision_distance")

    @property
    def num_agents(self) -> int:
        """Pursuers plus evaders."""
        return self.num_pursuers + self.num_evaders

    @property
    def heading_observed(self) -> bool:
        """Whether the observation holds the own heading (the heading frame, unless left out)."""
        return self.obs_frame == "heading" and self.observe_heading

    @property
    def max_opponents(self) -> int:
        """Opponent slots in each observation (the larger team's size)."""
        return max(self.num_pursuers, self.num_evaders)
