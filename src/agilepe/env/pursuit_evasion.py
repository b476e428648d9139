"""The pursuit-evasion environment: one arena per call, pure, batched with `jax.vmap`.

    env = PursuitEvasion(EnvConfig())
    obs, state = env.reset(key)                       # obs (num_agents, obs_dim)
    obs, state, reward, done, info = env.step(key, state, actions)   # actions (num_agents, 4)

Agents are pursuers first, then evaders. When an episode ends, `step` resets the arena itself
and returns the first observation of the new episode; `info["episode"]` then holds the finished
episode's metrics. Runtime values that training changes (the observation FOV of the online
curriculum, the randomization strength, reward weights) live in `state.params`, so changing
them never recompiles; see :meth:`PursuitEvasion.with_params`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import Array

from agilepe import sim
from agilepe.env import arena, observation, reward, sensing
from agilepe.env.config import EnvConfig
from agilepe.env.reward import RewardWeights
from agilepe.env.roles import check_role
from agilepe.env.visibility import cone_cosine, segment_blocked, within
from agilepe.sim import quaternion as Q
from agilepe.sim import randomization
from agilepe.sim.actuator import uniforms as actuator_uniforms
from agilepe.sim.commands import clip_action, hover_action

_DROPOUT_SALT = 0x6D2B79F5
"""Mixed into a drone's noise seed for its detection-dropout stream (one more per slot)."""


@struct.dataclass
class EnvParams:
    """Runtime-changeable values (scalars), carried in the state."""

    obs_half_angle: Array
    """Half-angle (rad) of the cone that masks *observations*; nominal … π (sees all)."""
    randomization: Array
    """Domain-randomization strength ∈ [0, 1] for episodes started from now on."""
    reward: RewardWeights
    """Reward weights."""
    spawn_scale: Array = 1.0
    """Scale on `spawn_separation` for episodes started from now on (a curriculum eases it)."""
    spawn_speed: Array = 0.0
    """Largest initial speed (m/s) of new episodes' drones: each starts with a velocity of
    uniform direction and magnitude in [0, spawn_speed]; 0 (evaluation) starts at rest."""
    pinned_share: Array = 0.0
    """Share of new episodes that start with pursuer 0 pinned at a wall by evader 0
    (`arena.pinned_start`); 0 (evaluation) never does."""


@struct.dataclass
class EpisodeStats:
    """Running sums of the current episode."""

    steps: Array
    in_fov: Array
    """Steps each evader was in some pursuer's nominal cone, unoccluded (M,)."""
    distance: Array
    """Sum over steps of each evader's distance to its nearest pursuer (M,)."""
    smooth: Array
    """Sum over steps of the agents' mean ‖Δa‖²."""
    captured: Array
    out_of_bounds: Array


ADDED_STATE = ("sensed_window", "sensing_age", "rate_accel_scale")
"""EnvState fields newer than some checkpoints: a run written before them resumes with their
fresh values, which are read only with `env.pose_latency` / `velocity_latency` on (the
first two) or `env.sim.randomization.rate_accel_limit_spread` above 1 (the last; 1 exactly
otherwise), options that such a run's config cannot hold."""


@struct.dataclass
class EnvState:
    """Everything one arena needs to continue."""

    drones: sim.DroneState
    """All agents' drones (A,)."""
    obstacles: Array
    """Cylinders (K, 4): x, y, radius, height."""
    commands: Array
    """Last normalized actions (A, C, 4), newest first."""
    history: Array
    """Opponent history (A, O, H·7), newest entry first, masked where not visible.

    Kept flat: a 4-D window costs XLA's CPU concatenation several times more to lay out."""
    opp_attitude: Array
    """Opponent attitude window (A, O, H·6): body x and z axes, newest first, masked like
    `history` (its entries share the history's visible flags)."""
    since_seen: Array
    """Seconds since each opponent slot was last visible (A, O)."""
    dropout: Array
    """Seconds each opponent slot's detection stays dropped out (A, O); 0 when detected."""
    sensed_window: Array
    """True states (A, K·10) at the last K control steps, newest first, that observations are
    read from with `env.pose_latency` (K = 0 when observations see the present)."""
    sensing_age: Array
    """Each drone's observation ages (A, 2) in seconds for this episode: [pose, velocity]."""
    t: Array
    """Control steps since the episode began."""
    stats: EpisodeStats
    """Running episode sums."""
    params: EnvParams
    """Runtime values."""


def uniform16(key: Array, n: int) -> Array:
    """n uniform numbers in [0, 1) at 16-bit resolution, two per 32-bit PRNG word.

    Spawn points, headings and dynamics parameters need no finer grid than 1/65536 (0.1 mm
    across the arena), and the PRNG is the largest cost of the auto-reset on a CPU.
    """
    bits = jax.random.bits(key, ((n + 1) // 2,), jnp.uint32)
    halves = jnp.concatenate([bits & 0xFFFF, bits >> 16])[:n]
    return (halves.astype(jnp.float32) + 0.5) / 65536.0


def take(x: Array, index: np.ndarray) -> Array:
    """x[index] for a static NumPy index table, as slices: under vmap a gather with constant
    indices stays a gather on the CPU, while slices fuse into the surrounding arithmetic."""
    return jnp.stack([jnp.stack([x[j] for j in row]) for row in index])


class PursuitEvasion:
    """N-vs-M quadrotor pursuit-evasion in a 6 × 6 × 3 m arena (1 vs 1 by default)."""

    def __eq__(self, other: object) -> bool:
        """Environments with equal configs are interchangeable (jit caches hit across them)."""
        return type(other) is type(self) and other.cfg == self.cfg

    def __hash__(self) -> int:
        return hash(self.cfg)

    def __init__(self, cfg: EnvConfig | None = None):
        self.cfg = cfg or EnvConfig()
        self.num_pursuers = self.cfg.num_pursuers
        self.num_evaders = self.cfg.num_evaders
        self.num_agents = self.cfg.num_agents
        self.obs_layout = observation.layout(self.cfg)
        self.obs_dim = observation.obs_dim(self.cfg)
        self._tables = observation.team_tables(self.cfg)
        self.nominal_half_angle = math.radians(self.cfg.fov_half_angle)

    def team(self, role: str) -> range:
        """Agent indices of a role: pursuers first, then evaders."""
        n = self.num_pursuers
        check_role(role)
        return range(n) if role == "pursuer" else range(n, self.num_agents)

    # ----- runtime parameters -------------------------------------------------------------

    def default_params(self) -> EnvParams:
        """Nominal FOV for observations, full randomization, configured reward weights."""
        return EnvParams(
            obs_half_angle=jnp.float32(self.nominal_half_angle),
            randomization=jnp.float32(1.0),
            reward=RewardWeights.from_config(self.cfg),
            spawn_scale=jnp.float32(1.0),
            spawn_speed=jnp.float32(0.0),
            pinned_share=jnp.float32(0.0),
        )

    @staticmethod
    def with_params(state: EnvState, **changes) -> EnvState:
        """A state with some runtime params replaced, e.g. `obs_half_angle=jnp.pi`."""
        return state.replace(params=state.params.replace(**changes))

    # ----- reset ------------------------------------------------------------------------

    def reset(self, key: Array, params: EnvParams | None = None) -> tuple[Array, EnvState]:
        """Start an episode: obstacles, spawns, random yaw at rest, fresh dynamics parameters."""
        state = self._initial_state(key, self.default_params() if params is None else params)
        return self.observe(state), state

    def _initial_state(self, key: Array, params: EnvParams) -> EnvState:
        cfg = self.cfg
        a = self.num_agents
        # One PRNG call for obstacles, spawns, headings and dynamics parameters: on a CPU the
        # auto-reset runs every step, and a few large draws cost far less than many small ones.
        sizes = [
            arena.obstacle_uniforms(cfg),
            arena.spawn_uniforms(cfg),
            a * randomization.UNIFORMS_PER_DRONE,
            a,
        ]
        u_obs, u_spawn, u_dyn, u_yaw = jnp.split(uniform16(key, sum(sizes)), np.cumsum(sizes)[:-1])
        obstacles = arena.place_obstacles(u_obs, cfg)
        pos = arena.spawn_positions(u_spawn, cfg, obstacles, params.spawn_scale)
        dyn = randomization.sample_from_uniform(u_dyn.reshape(a, -1), cfg.sim, params.randomization)
        yaw = jnp.pi * (2.0 * u_yaw - 1.0)
        zeros = jnp.zeros_like(yaw)
        # The starts' motion (and pinning) take one draw of their own, so the other initial
        # conditions stay the same whatever their values.
        u_move = jax.random.uniform(
            jax.random.fold_in(key, 1), (a * 3 + arena.PINNED_UNIFORMS + 1,)
        )
        vel = initial_velocity(u_move[: a * 3].reshape(a, 3), params.spawn_speed)
        pos, yaw, vel = self._pin(u_move[a * 3 :], params, obstacles, pos, yaw, vel)
        drones = sim.reset(key, cfg.sim, pos, Q.from_euler(zeros, zeros, yaw), vel, params=dyn)
        o, m = cfg.max_opponents, self.num_evaders
        state = EnvState(
            drones=drones,
            obstacles=obstacles,
            commands=jnp.broadcast_to(hover_action(cfg.sim), (a, cfg.command_history, 4)),
            history=jnp.tile(
                jnp.array([cfg.mask_value] * 6 + [0.0], jnp.float32), (a, o, cfg.history)
            ),
            opp_attitude=jnp.full(
                (a, o, observation.ATTITUDE * cfg.history), cfg.mask_value, jnp.float32
            ),
            since_seen=jnp.full((a, o), observation.SINCE_SEEN_CAP),
            dropout=jnp.zeros((a, o)),
            sensed_window=sensing.initial_window(cfg, drones.pos, drones.vel, drones.quat),
            sensing_age=sensing.draw_ages(cfg, drones.params.seed, params.randomization),
            t=jnp.int32(0),
            stats=EpisodeStats(
                steps=jnp.int32(0),
                in_fov=jnp.zeros(m),
                distance=jnp.zeros(m),
                smooth=jnp.float32(0.0),
                captured=jnp.bool_(False),
                out_of_bounds=jnp.bool_(False),
            ),
            params=params,
        )
        # A fresh window holds the initial state alone, so what it shows is the present.
        seen = (drones.pos, drones.vel, drones.quat)
        return self._perceive(state, self._opponent_geometry(state)[1], seen)

    def _pin(self, u: Array, params: EnvParams, obstacles: Array, pos, yaw, vel):
        """Pursuer 0 and evader 0 moved to a pinned start in a `pinned_share` of episodes,
        from `u` (PINNED_UNIFORMS + 1,) uniform numbers."""
        two, yaw_p, v2, clear = arena.pinned_start(u[1:], self.cfg, obstacles)
        e = self.num_pursuers
        others = np.flatnonzero(~np.isin(np.arange(self.num_agents), [0, e]))
        if others.size:  # N vs M: the pinned pair keeps the safety distance from the rest
            gaps = jnp.linalg.norm(two[:, None] - pos[others][None], axis=-1)
            clear = clear & jnp.all(gaps >= self.cfg.safety_distance)
        pin = (u[0] < params.pinned_share) & clear
        pos = jnp.where(pin, pos.at[0].set(two[0]).at[e].set(two[1]), pos)
        yaw = jnp.where(pin, yaw.at[0].set(yaw_p), yaw)
        vel = jnp.where(pin, vel.at[0].set(v2[0]).at[e].set(v2[1]), vel)
        return pos, yaw, vel

    # ----- geometry and perception -------------------------------------------------------

    def _opponent_geometry(self, state: EnvState):
        """Opponent positions (A, O, 3), observation visibility (A, O), nominal visibility (A, O)."""
        d = state.drones
        return self.sight(d.pos, d.quat, state.obstacles, state.params.obs_half_angle)

    def sight(self, pos: Array, quat: Array, obstacles: Array, obs_half_angle: Array | float):
        """Who sees whom from poses alone: opponent positions (A, O, 3), visibility through the
        observation cone (A, O) and through the nominal cone (A, O).

        Pure in its arguments, so a deployment runtime calls it on estimated poses."""
        tgt = take(pos, self._tables["opp"])
        pos = jnp.broadcast_to(pos[:, None, :], tgt.shape)
        quat = jnp.broadcast_to(quat[:, None, :], (*tgt.shape[:-1], 4))
        free = ~segment_blocked(pos, tgt, obstacles) & self._tables["opp_ok"]
        rng = self.cfg.detection_range
        cos_angle, dist = cone_cosine(pos, quat, tgt)
        vis_obs = within(cos_angle, dist, obs_half_angle, rng) & free
        vis_nom = within(cos_angle, dist, self.nominal_half_angle, rng) & free
        return tgt, vis_obs, vis_nom

    def _perceive(
        self, state: EnvState, vis_obs: Array, seen: tuple[Array, Array, Array]
    ) -> EnvState:
        """Push this step's (masked) opponent entries, from the drones' states as observed
        (`seen`: position, velocity, quaternion), into the history and attitude windows."""
        pos, vel, quat = seen
        history, attitude, since = self.perceive(
            pos, vel, quat, vis_obs, state.history, state.opp_attitude, state.since_seen
        )
        return state.replace(history=history, opp_attitude=attitude, since_seen=since)

    def perceive(
        self,
        pos: Array,
        vel: Array,
        quat: Array,
        vis_obs: Array,
        history: Array,
        opp_attitude: Array,
        since_seen: Array,
    ) -> tuple[Array, Array, Array]:
        """(history, opp_attitude, since_seen) with this step's masked opponent entries pushed
        into the windows (pure)."""
        opp = self._tables["opp"]
        rel = jnp.concatenate(
            [take(pos, opp) - pos[:, None], take(vel, opp) - vel[:, None]], axis=-1
        )
        seen = vis_obs[..., None]
        rel = jnp.where(seen, rel, self.cfg.mask_value)
        entry = jnp.concatenate([rel, seen.astype(rel.dtype)], axis=-1)
        axes = jnp.where(seen, observation.body_axes(take(quat, opp)), self.cfg.mask_value)
        sightings = self.cfg.history_mode == "sightings"
        if sightings:
            history = self._aged_sightings(history, vel)
        pushed = jnp.concatenate([entry, history[..., : -observation.ENTRY]], axis=-1)
        attitude = jnp.concatenate([axes, opp_attitude[..., : -observation.ATTITUDE]], axis=-1)
        if sightings:  # only a sighting enters the window
            pushed = jnp.where(seen, pushed, history)
            attitude = jnp.where(seen, attitude, opp_attitude)
        history = pushed
        since = jnp.where(
            vis_obs,
            0.0,
            jnp.minimum(since_seen + self.cfg.sim.control_dt, observation.SINCE_SEEN_CAP),
        )
        return history, attitude, since

    @property
    def dropout_on(self) -> bool:
        """Whether detections can drop out (a static switch: off, the step is unchanged)."""
        return self.cfg.dropout_rate > 0.0 and self.cfg.sim.randomization.enabled

    def _dropout(self, state: EnvState) -> Array:
        """Each slot's remaining dropout (A, O) after this step: a running one counts down,
        an idle one starts with probability 1 − exp(−rate·strength·dt).

        Drawn from the drones' per-episode noise seeds and step counters, like the actuator
        noise: no PRNG key through the step, and a resumed run replays it."""
        cfg = self.cfg
        d = state.drones
        dt = cfg.sim.control_dt
        p = 1.0 - jnp.exp(-cfg.dropout_rate * state.params.randomization * dt)
        lo, hi = cfg.dropout_duration
        slots = []
        for o in range(cfg.max_opponents):
            seed = d.params.seed ^ jnp.uint32(_DROPOUT_SALT + o)
            u = actuator_uniforms(seed, d.actuator.step, (0, 1))
            left = state.dropout[:, o]
            start = (left <= 0.0) & (u[:, 0] < p)
            slots.append(jnp.where(start, lo + (hi - lo) * u[:, 1], jnp.maximum(left - dt, 0.0)))
        return jnp.stack(slots, axis=1)

    def _aged_sightings(self, history: Array, vel: Array) -> Array:
        """Stored sightings (A, O, H·7) one step older: seen from where each drone is now
        (relative positions less this step's own displacement, vel·dt, the opponent taken as
        staying where it was seen) and flagged `REMEMBERED`; empty entries stay as they are."""
        a, o = history.shape[:2]
        h = history.reshape(a, o, self.cfg.history, observation.ENTRY)
        held = h[..., 6:7] > 0.0
        step = (vel * self.cfg.sim.control_dt)[:, None, None, :]
        moved = jnp.where(held, h[..., :3] - step, h[..., :3])
        flag = jnp.where(held, observation.REMEMBERED, 0.0)
        return jnp.concatenate([moved, h[..., 3:6], flag], axis=-1).reshape(history.shape)

    # ----- observation ------------------------------------------------------------------

    def sensed(self, state: EnvState) -> tuple[Array, Array, Array]:
        """(position, velocity, quaternion) of every drone as its observations see them: the
        present, or with `env.pose_latency` / `velocity_latency` the state of a moment ago."""
        d = state.drones
        if not sensing.enabled(self.cfg):
            return d.pos, d.vel, d.quat
        return sensing.sensed(state.sensed_window, state.sensing_age, self.cfg.sim.control_dt)

    def observe(self, state: EnvState) -> Array:
        """Every agent's observation (A, obs_dim), laid out as `self.obs_layout` names."""
        pos, vel, quat = self.sensed(state)
        return self.assemble(
            pos,
            quat,
            vel,
            state.commands,
            state.history,
            state.opp_attitude,
            state.since_seen,
            state.obstacles,
        )

    def assemble(
        self,
        pos: Array,
        quat: Array,
        vel: Array,
        commands: Array,
        history: Array,
        opp_attitude: Array,
        since_seen: Array,
        obstacles: Array,
    ) -> Array:
        """The observation (A, obs_dim) from its parts (pure): what :meth:`observe` reads out of a
        state, and what a deployment runtime passes in from its estimates."""
        cfg, t = self.cfg, self._tables
        a = self.num_agents
        framed = cfg.obs_frame == "heading"
        if framed:
            head = observation.heading(quat)
            c, s = head[:, :1], -head[:, 1:]  # the turn by −ψ into the heading frame

        def turned(v: Array, valid: Array | None = None) -> Array:
            """World vectors (A, …, k·3) in the frame the observation uses; masked stay masked."""
            if not framed:
                return v
            shape = v.shape
            v3 = v.reshape(a, -1, 3)
            out = observation.turn_xy(v3, c[:, None], s[:, None]).reshape(shape)
            return out if valid is None else jnp.where(valid, out, v)

        own = quat
        if cfg.own_attitude == "axes":
            own = turned(observation.body_axes(quat))
        elif framed:  # the yaw-free (tilt) quaternion: w ≥ 0 unless the drone is upside down
            own = Q.positive(Q.multiply(Q.conjugate(observation.half_turn(head)), quat))
        elif cfg.own_attitude == "positive":  # q and −q are one attitude: show the w ≥ 0 one
            own = Q.positive(quat)
        parts = [
            turned(pos),
            own,
            *([head] if cfg.heading_observed else []),
            turned(vel),
            commands.reshape(a, -1),
        ]
        if framed:
            h = cfg.history
            entries = history.reshape(a, cfg.max_opponents, h, observation.ENTRY)
            seen = entries[..., -1:] > 0.0  # 0.5: a remembered sighting
            entries = entries.at[..., :6].set(turned(entries[..., :6], seen))
            history = entries.reshape(history.shape)
            axes = opp_attitude.reshape(a, cfg.max_opponents, h, observation.ATTITUDE)
            opp_attitude = turned(axes, seen).reshape(opp_attitude.shape)
        present = t["opp_ok"].astype(jnp.float32)
        for o in range(cfg.max_opponents):
            parts += [
                history[:, o],
                opp_attitude[:, o],
                since_seen[:, o : o + 1],
                present[:, o : o + 1],
            ]
        if cfg.max_opponents > 1:
            mate = t["mate"]
            rel = jnp.concatenate(
                [take(pos, mate) - pos[:, None], take(vel, mate) - vel[:, None]], -1
            )
            ok = t["mate_ok"][..., None]
            rel = turned(jnp.where(ok, rel, 0.0))
            parts.append(jnp.concatenate([rel, ok.astype(jnp.float32)], -1).reshape(a, -1))
        if cfg.observed_obstacles > 0:
            rows = self._nearest_obstacles(pos, obstacles)
            if framed:
                rows = observation.turn_xy(rows, c[:, None], s[:, None])
            parts.append(rows.reshape(a, -1))
        if framed:
            rays = observation.wall_rays(pos, head, cfg.arena)
            parts.append(observation.wall_code(rays, cfg.wall_nearness))
        return jnp.concatenate(parts, axis=-1)

    def _nearest_obstacles(self, pos: Array, cyl: Array) -> Array:
        """(A, K_obs, 5) nearest cylinders as [rel x, rel y, radius, height, present]."""
        k_obs = self.cfg.observed_obstacles
        a = self.num_agents
        if cyl.shape[0] == 0:
            return jnp.zeros((a, k_obs, 5))
        gap = jnp.linalg.norm(pos[:, None, :2] - cyl[None, :, :2], axis=-1) - cyl[None, :, 2]
        k = min(k_obs, cyl.shape[0])
        # k rounds of "take the nearest, then rule it out", as elementwise selects: under
        # vmap, top_k, gathers and tiny matmuls each cost a slow pass of their own on a CPU.
        chosen = []
        for _ in range(k):
            best = jnp.argmin(gap, axis=-1)
            pick = jnp.zeros((a, 4))
            for j in range(cyl.shape[0]):
                pick = jnp.where((best == j)[:, None], cyl[j], pick)
            chosen.append(pick)
            gap = jnp.where(jnp.arange(cyl.shape[0]) == best[:, None], jnp.inf, gap)
        near = jnp.stack(chosen, axis=1)
        rows = jnp.concatenate(
            [near[..., :2] - pos[:, None, :2], near[..., 2:], jnp.ones((a, k, 1))], -1
        )
        return jnp.concatenate([rows, jnp.zeros((a, k_obs - k, 5))], axis=1)

    def global_state(self, state: EnvState) -> Array:
        """Privileged state for centralized critics (A, G): one shared vector plus an agent one-hot.

        Shared part: every agent's pos (3), quat (4), vel (3) and last action (4), in agent
        order; every obstacle's [x, y, radius, height]; the elapsed fraction of the time limit.
        Every attitude is here unmasked (the quaternions), so the critic sees what the masked
        opponent attitude windows of the observations hide.
        """
        d = state.drones
        shared = jnp.concatenate(
            [
                jnp.concatenate([d.pos, d.quat, d.vel, state.commands[:, 0]], -1).reshape(-1),
                state.obstacles.reshape(-1),
                jnp.atleast_1d(state.t / self.cfg.episode_steps).astype(jnp.float32),
            ]
        )
        a = self.num_agents
        return jnp.concatenate([jnp.broadcast_to(shared, (a, shared.shape[0])), jnp.eye(a)], -1)

    @property
    def global_state_dim(self) -> int:
        """Length of one row of :meth:`global_state`."""
        return 14 * self.num_agents + 4 * self.cfg.num_obstacles + 1 + self.num_agents

    # ----- step -------------------------------------------------------------------------

    def step(self, key: Array, state: EnvState, actions: Array):
        """Advance one control step; auto-resets a finished arena with `key`."""
        stepped, total, done, info = self.advance(state, actions)
        state = _select(done, self._initial_state(key, state.params), stepped)
        return self.observe(state), state, total, done, info

    def advance(self, state: EnvState, actions: Array):
        """One control step without the auto-reset: (state, reward, done, info).

        The returned state is the end of the step even when `done`; :meth:`step` and
        :func:`batch_step` replace finished arenas with fresh episodes.
        """
        cfg = self.cfg
        n = self.num_pursuers
        w = state.params.reward
        actions = clip_action(actions)
        drones = sim.step(state.drones, actions, cfg.sim)
        stepped = state.replace(drones=drones, t=state.t + 1)
        pos, vel = drones.pos, drones.vel
        if sensing.enabled(cfg):
            window = sensing.push(state.sensed_window, pos, vel, drones.quat)
            stepped = stepped.replace(sensed_window=window)

        tgt, vis_obs, vis_nom = self._opponent_geometry(stepped)
        if self.dropout_on:
            stepped = stepped.replace(dropout=self._dropout(stepped))
            vis_obs = vis_obs & (stepped.dropout <= 0.0)
        dist_opp = jnp.linalg.norm(tgt - pos[:, None], axis=-1)
        pe_dist = dist_opp[:n, : self.num_evaders]
        pe_seen = vis_nom[:n, : self.num_evaders]
        core_p, core_e = reward.fov_dist_core(cfg, w.fov_dist, pe_dist, pe_seen)
        pair = jnp.linalg.norm(pos[:, None] - pos[None], axis=-1)
        smooth, delta = reward.smooth_cost(w.smooth, actions, state.commands[:, 0])

        left = arena.out_of_bounds(pos, cfg) | arena.inside_obstacle(
            pos, state.obstacles, cfg.drone_radius
        )
        off_diag = ~jnp.eye(self.num_agents, dtype=bool)
        collided = jnp.any((pair < cfg.collision_distance) & off_diag, axis=-1)
        terminated = jnp.any(left) | jnp.any(collided)
        n = cfg.num_pursuers
        lost = left[n:] | jnp.any(pe_dist < cfg.collision_distance, axis=0)
        alive, forfeit = reward.forfeit_terms(
            cfg, w, terminated, cfg.episode_steps - stepped.t, left | collided, lost
        )
        terms = {
            "fov_dist": jnp.concatenate([core_p, core_e]),
            "speed": reward.speed_cost(cfg, w.speed, vel),
            "edge": reward.edge_cost(cfg, w.edge, pos, vel),
            "close": reward.close_cost(cfg, w.close, pair),
            "smooth": smooth,
            "out_of_bounds": jnp.where(left, -w.out_of_bounds, 0.0),
            "collision": jnp.where(collided, -w.collision, 0.0),
            "alive": alive,
            "forfeit": forfeit,
        }
        if cfg.reward.exit_bonus > 0.0:  # static: only an exit-seeking exploiter's arenas
            paid = jnp.where(jnp.any(left[:n]), cfg.reward.exit_bonus, 0.0)
            terms["exit_bonus"] = jnp.where(jnp.arange(self.num_agents) >= n, paid, 0.0)
        total = sum(terms.values())

        truncated = (stepped.t >= cfg.episode_steps) & ~terminated
        done = terminated | truncated

        seen_any = jnp.any(pe_seen, axis=0)
        s = state.stats
        captured_pe = jnp.any(pe_dist < cfg.collision_distance)
        stats = EpisodeStats(
            steps=s.steps + 1,
            in_fov=s.in_fov + seen_any,
            distance=s.distance + jnp.min(pe_dist, axis=0),
            smooth=s.smooth + jnp.mean(delta),
            captured=s.captured | captured_pe,
            out_of_bounds=s.out_of_bounds | jnp.any(left),
        )
        commands = jnp.concatenate([actions[:, None], state.commands[:, :-1]], axis=1)
        stepped = stepped.replace(stats=stats, commands=commands)
        stepped = self._perceive(stepped, vis_obs, self.sensed(stepped))

        steps = stats.steps.astype(jnp.float32)
        # An episode that ends early is scored over the full horizon: the steps it did not play
        # go to the side that did not fail. An evader that crashes or is captured counts as seen
        # for the rest; a pursuer that crashes leaves it unseen. Crashing on purpose never pays.
        forfeit = jnp.where(terminated & lost, cfg.episode_steps - steps, 0.0)
        info = {
            "terminated": terminated,
            "truncated": truncated,
            "left": left,
            "reward_terms": terms,
            "in_fov": jnp.any(pe_seen, axis=1),
            "episode": {
                "in_fov_rate": jnp.mean(stats.in_fov + forfeit) / cfg.episode_steps,
                "mean_distance": jnp.mean(stats.distance) / steps,
                "capture": stats.captured,
                "out_of_bounds": stats.out_of_bounds,
                "length": stats.steps,
                "smoothness": stats.smooth / steps,
            },
        }
        return stepped, total, done, info

    # ----- helpers for users ------------------------------------------------------------

    def describe_observation(self) -> list[tuple[str, int, int]]:
        """(name, start, stop) of every observation part, for documentation and deployment."""
        return [(k, s.start, s.stop) for k, s in self.obs_layout.items()]

    def random_actions(self, key: Array) -> Array:
        """Uniform random normalized actions (A, 4)."""
        return jax.random.uniform(key, (self.num_agents, 4), minval=-1.0, maxval=1.0)


def initial_velocity(u: Array, top_speed: Array) -> Array:
    """Velocities (agents, 3) of uniform direction on the sphere and speed in [0, top_speed],
    from uniform numbers `u` (agents, 3) in [0, 1)."""
    cos_t, phi = 2.0 * u[:, 0] - 1.0, 2.0 * jnp.pi * u[:, 1]
    sin_t = jnp.sqrt(jnp.maximum(1.0 - cos_t * cos_t, 0.0))
    unit = jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t], axis=-1)
    return unit * (top_speed * u[:, 2])[:, None]


def batch_reset(env: PursuitEvasion, key: Array, num_envs: int, params: EnvParams | None = None):
    """Reset `num_envs` arenas at once, in one compiled program (op by op it is slow)."""
    params = env.default_params() if params is None else params
    return _batch_reset_jit(env, jax.random.split(key, num_envs), params)


@functools.partial(jax.jit, static_argnums=0)
def _batch_reset_jit(env: PursuitEvasion, keys: Array, params: EnvParams):
    return jax.vmap(lambda k: env.reset(k, params))(keys)


def batch_step(
    env: PursuitEvasion, key: Array, state: EnvState, actions: Array, max_resets: int | None = None
):
    """Step a batch of B arenas (actions (B, A, 4)); finished arenas start fresh episodes.

    Same contract as `jax.vmap(env.step)`, but cheaper: a vmapped step must sample a fresh
    episode for every arena every step (a select cannot skip work), while here only the
    arenas that finished are reset. Up to `max_resets` (default B/32) finished arenas are
    gathered, reset and scattered back; on a step where more finish (e.g. a batch started
    together reaching the time limit) every arena is reset and selected, as vmap would.
    Fresh episodes are drawn from `key` per reset slot, so the run is deterministic but its
    episodes differ from those of `jax.vmap(env.step)`.
    """
    stepped, reward, done, info = jax.vmap(env.advance)(state, actions)
    state = reset_finished(env, key, stepped, done, max_resets)
    return jax.vmap(env.observe)(state), state, reward, done, info


def reset_finished(
    env: PursuitEvasion, key: Array, stepped: EnvState, done: Array, max_resets: int | None = None
) -> EnvState:
    """Replace the finished arenas of a stepped batch by fresh episodes (see :func:`batch_step`).

    Training calls it between `advance` and `observe` to read the final state of an episode
    (for bootstrapping a time-out) before it is replaced.
    """
    b = done.shape[0]
    r = max(1, b // 32) if max_resets is None else max(1, min(max_resets, b))

    def some(stepped):
        idx = jnp.nonzero(done, size=r, fill_value=b)[0]
        params = jax.tree.map(lambda p: p[jnp.minimum(idx, b - 1)], stepped.params)
        fresh = jax.vmap(env._initial_state)(jax.random.split(key, r), params)
        return jax.tree.map(lambda s, f: s.at[idx].set(f, mode="drop"), stepped, fresh)

    def every(stepped):
        fresh = jax.vmap(env._initial_state)(jax.random.split(key, b), stepped.params)
        return select_arenas(done, fresh, stepped)

    return jax.lax.cond(jnp.sum(done) <= r, some, every, stepped)


def select_arenas(done: Array, fresh, stepped):
    """Per arena of a batch (leading axis): `fresh` where `done`, else `stepped` (any pytree)."""
    return jax.vmap(_select)(done, fresh, stepped)


def _select(done: Array, fresh: EnvState, stepped: EnvState) -> EnvState:
    """One arena's state after a step: the fresh episode if it finished, else the stepped one."""
    return jax.tree.map(lambda f, s: jnp.where(done, f, s), fresh, stepped)


__all__ = [
    "EnvParams",
    "EnvState",
    "EpisodeStats",
    "PursuitEvasion",
    "batch_reset",
    "batch_step",
    "reset_finished",
    "select_arenas",
]
