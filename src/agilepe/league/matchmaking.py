"""Matchmaking: episode outcomes, running win rates per opponent, and PFSP opponent sampling.

    outcome   o ∈ [0, 1]       learner's result of one episode (1 = learner won)
    estimate  x_i              decayed, prior-smoothed win rate of the learner against member i
    priority  f(x)             linear 1 − x · hard (1 − x)^p · variance x(1 − x) · uniform 1
    sampling  P(i) = max(f(x_i), floor) / Σ_j max(f(x_j), floor)   over non-excluded members

Prioritized fictitious self-play (PFSP) favours opponents the learner still loses to; "uniform"
is plain FSP. Pure NumPy, used only in the outer training loop (never traced by JAX).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from agilepe.config import Validated, bounded, choice
from agilepe.env.roles import ROLES


@dataclass(frozen=True)
class LeagueConfig(Validated):
    """Opponent selection and win-rate bookkeeping of the self-play league."""

    priority: str = choice("linear", "linear", "hard", "variance", "uniform")
    """PFSP weighting f(x) of an opponent the learner beats at rate x: linear 1 − x, hard
    (1 − x)^hard_power, variance x(1 − x) (opponents of equal strength), uniform 1 (plain FSP)."""
    hard_power: float = bounded(2.0, 0.0, 16.0, lo_open=True)
    """Exponent p of the "hard" rule; larger p concentrates on the opponents the learner loses to."""
    win_threshold: float = bounded(0.5, 0.0, 1.0, lo_open=True)
    """An episode is a pursuer win if its in-FOV rate is ≥ this threshold; the evader wins otherwise."""
    soft_outcome: bool = False
    """Use the in-FOV rate itself (evader: 1 − rate) as the outcome instead of a thresholded 0 / 1."""
    decay: float = bounded(0.99, 0.0, 1.0, lo_open=True)
    """Per-game exponential decay of a member's running win and game counts (1 = no forgetting)."""
    prior: float = bounded(0.5, 0.0, 1.0)
    """Win rate assumed against a member before (and blended with) any games against it."""
    prior_games: float = bounded(4.0, 0.0, 1e6)
    """Weight of the prior in pseudo-games: x = (wins + prior · prior_games) / (games + prior_games)."""
    min_games: int = bounded(8, 0, 1_000_000_000)
    """Below this many games played (undecayed count) a member's estimate is exactly the prior."""
    priority_floor: float = bounded(0.02, 0.0, 1.0)
    """Lower clip on f(x) before normalizing, so no member's probability is exactly 0 (a beaten
    opponent is still revisited now and then, which detects forgetting); 0 disables it."""
    win_rate: str = choice("initial", "initial", "running")
    """The win rate PFSP priorities come from: `initial`, the paper's, measured when a round
    starts by a batched evaluation of the current learner against every pool member
    (`initial_episodes` each, training dynamics, deterministic actions) and held for the
    round; or `running`, a decayed rate over the round's training episodes (`decay`,
    `prior`)."""
    initial_episodes: int = bounded(32, 1, 100_000)
    """Episodes per pool member of the round-start evaluation (`win_rate: initial`)."""
    pool_capacity: int = bounded(32, 2, 4096)
    """Archived policies kept per role; when full the oldest member other than slot 0 is evicted."""
    scripted_share: float = bounded(0.0, 0.0, 1.0)
    """Share of a learner's arenas (FSP, PFSP) that meet the warm-up's scripted opponent instead
    of a pool member, drawn per arena at each episode start; 0 (the default) is the paper's
    league. Scripted episodes stay out of the win rates."""
    evader_scripted_share: float = bounded(-1.0, -1.0, 1.0)
    """The learning evader's own share, when it should differ from the pursuer's; −1 (the
    default): `scripted_share` for both."""

    magnet: float = bounded(0.0, 0.0, 100.0)
    """Weight of KL(π ‖ π_warm-up) in each learner's PPO loss in the rounds and the refinement
    (FSP, PFSP): magnetic mirror descent with the warm-up as the magnet, so a learner the game
    gives little signal does not drift from what the warm-up learned; 0 (the default): none."""
    evader_magnet: float = bounded(-1.0, -1.0, 100.0)
    """The learning evader's own magnet weight; −1 (the default): `magnet` for both."""

    pinned_share: float = bounded(-1.0, -1.0, 1.0)
    """Share of the rounds' and the refinement's episodes that start pinned at a wall
    (`train.curriculum.pinned_share`), so the warm-up can go without; −1 (the default): the
    curriculum's share throughout."""

    exploiter: str = choice("none", "none", "evader", "pursuer", "both")
    """Roles that get a main exploiter (FSP, PFSP; AlphaStar's league): a third learner on as
    many arenas as a main learner's, warm-started from the warm-up and never reset, that trains
    in the rounds only against the other role's current main learner; at each round's end its
    policy joins its role's pool as `exploitN`, so the main learner meets what it found. none
    (the default): the paper's league."""

    exploiter_exit_bonus: float = bounded(0.0, 0.0, 10000.0)
    """Reward the main evader exploiter gets each time the pursuer it plays leaves the arena
    (`train.env.reward.exit_bonus`, in its own arenas only), so it looks for the states the
    main pursuer leaves from and the pool keeps them; 0 (the default): the game's reward."""

    exploiter_symmetry: bool = True
    """Whether main exploiters train with the symmetry loss too (`train.ppo.symmetry_coef`);
    off, only the main learners do, and an exploiter answers the main policy as it plays."""

    exploiter_init: str = choice("warmup", "warmup", "fresh")
    """How a main exploiter starts: from its role's warm-up policy, playing at the curriculum's
    end; or `fresh` networks that follow `train.curriculum` over their own frames, as `agilepe
    exploit` trains a best response (a warm-up policy sits in the basin the scripts taught)."""

    exploiter_refine: bool = False
    """Whether main exploiters go on training through the refinement, against the refining
    learner, and join their pool once more halfway through it (`exploitR+1` after R rounds),
    so the refinement's pool changes too; off, they stop with the rounds."""

    def exploiter_roles(self) -> tuple[str, ...]:
        """The roles that have a main exploiter, in `ROLES` order."""
        return tuple(r for r in ROLES if self.exploiter in (r, "both"))

    def magnet_weight(self, role: str) -> float:
        """The magnet weight of a learner of `role`."""
        return _of_role(role, self.magnet, self.evader_magnet)

    def share(self, role: str) -> float:
        """The scripted share of the arenas a learner of `role` trains in."""
        return _of_role(role, self.scripted_share, self.evader_scripted_share)


def _of_role(role: str, both: float, evader_own: float) -> float:
    """A per-role league value: the evader's own where it set one (≥ 0), else the shared one."""
    return evader_own if role == "evader" and evader_own >= 0.0 else both


def _check_rates(x: np.ndarray, what: str) -> None:
    """Raise ValueError unless every entry of `x` is a finite number in [0, 1]."""
    if not np.all(np.isfinite(x)) or np.any(x < 0.0) or np.any(x > 1.0):
        raise ValueError(f"{what} must be finite and in [0, 1], got {x}")


def _check_role(role: str) -> None:
    """Raise ValueError for a learner role other than "pursuer" / "evader"."""
    if role not in ROLES:
        raise ValueError(f"learner_role must be one of {', '.join(ROLES)}, got {role!r}")


def priority(x, cfg: LeagueConfig) -> np.ndarray:
    """f(x) of the configured rule, elementwise over win rates `x` ∈ [0, 1] (no floor applied)."""
    x = np.asarray(x, np.float64)
    _check_rates(x, "win rates")
    if cfg.priority == "linear":
        return 1.0 - x
    if cfg.priority == "hard":
        return (1.0 - x) ** cfg.hard_power
    if cfg.priority == "variance":
        return x * (1.0 - x)
    return np.ones_like(x)


def sampling_probs(
    win_rates, games, cfg: LeagueConfig, exclude: Iterable[int] | None = None
) -> np.ndarray:
    """Probability of drawing each pool member: max(f(x), floor) normalized over allowed members.

    A member with fewer than `min_games` games counts as the prior (the same rule as
    :meth:`WinRates.estimate`, so raw rates may be passed too). Members in `exclude` (e.g. the
    learner itself in FSP) get probability 0. If every allowed weight is 0 (floor 0), the
    allowed members are drawn uniformly.
    """
    x = np.asarray(win_rates, np.float64).reshape(-1)
    g = np.asarray(games, np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("sampling_probs needs a nonempty pool")
    if g.shape != x.shape:
        raise ValueError(f"games has shape {g.shape}, win_rates {x.shape}")
    x = np.where(g < cfg.min_games, cfg.prior, x)
    allowed = np.ones(x.size, bool)
    for i in exclude if exclude is not None else ():
        if not 0 <= int(i) < x.size:
            raise ValueError(f"excluded index {i} is outside the pool of {x.size}")
        allowed[int(i)] = False
    if not allowed.any():
        raise ValueError("every pool member is excluded")
    w = np.where(allowed, np.maximum(priority(x, cfg), cfg.priority_floor), 0.0)
    total = w.sum()
    if total <= 0.0:
        w, total = allowed.astype(np.float64), float(allowed.sum())
    return w / total


def sample_opponents(rng: np.random.Generator, probs, n: int) -> np.ndarray:
    """`n` member indices (int64) drawn independently with replacement from `probs`."""
    probs = np.asarray(probs, np.float64).reshape(-1)
    if probs.size == 0 or np.any(probs < 0.0) or not np.isclose(probs.sum(), 1.0, atol=1e-9):
        raise ValueError(f"probs must be a nonempty distribution, got {probs}")
    if n < 0:
        raise ValueError(f"n = {n} must be ≥ 0")
    return rng.choice(probs.size, size=n, p=probs).astype(np.int64)


def outcome(in_fov_rate, cfg: LeagueConfig, learner_role: str) -> np.ndarray:
    """Learner's outcome ∈ [0, 1] per episode from the pursuer's in-FOV rate (1 = learner won).

    Thresholded: pursuer wins iff rate ≥ `win_threshold`; soft: the pursuer scores the rate
    itself. The evader's outcome is always 1 − the pursuer's, so the game is zero-sum.
    """
    _check_role(learner_role)
    r = np.asarray(in_fov_rate, np.float64)
    _check_rates(r, "in-FOV rates")
    pursuer = r if cfg.soft_outcome else (r >= cfg.win_threshold).astype(np.float64)
    return pursuer if learner_role == "pursuer" else 1.0 - pursuer


class WinRates:
    """Decayed win and game counts of one learner role against each opponent pool member.

    One instance per learner role; index i is slot i of the opposite role's :class:`Pool`.
    A batch holding k games against member i, outcomes o_0 … o_{k−1} in array order, does

        wins_i  ← decay^k · wins_i  + Σ_j decay^(k−1−j) · o_j
        games_i ← decay^k · games_i + Σ_j decay^(k−1−j)
        played_i ← played_i + k

    (exactly k single-game updates wins ← decay · wins + o, games ← decay · games + 1); members
    not played keep their counts. The estimate is

        x_i = (wins_i + prior · prior_games) / (games_i + prior_games)   if played_i ≥ min_games
        x_i = prior                                                      otherwise.
    """

    def __init__(self, cfg: LeagueConfig, role: str = "pursuer", n_members: int = 0) -> None:
        """Counts for `n_members` opponents, all at zero games."""
        _check_role(role)
        if n_members < 0:
            raise ValueError(f"n_members = {n_members} must be ≥ 0")
        self.cfg = cfg
        self.role = role
        self.wins = np.zeros(n_members, np.float64)
        self.games = np.zeros(n_members, np.float64)
        self.played = np.zeros(n_members, np.int64)

    @property
    def size(self) -> int:
        """Number of opponent members tracked."""
        return int(self.wins.size)

    def add_member(self) -> int:
        """Track one more opponent (appended, zero games); returns its index."""
        self.wins = np.append(self.wins, 0.0)
        self.games = np.append(self.games, 0.0)
        self.played = np.append(self.played, np.int64(0))
        return self.size - 1

    def remove_member(self, i: int) -> None:
        """Forget member `i`; members after it shift down one index (mirrors Pool eviction)."""
        if not 0 <= i < self.size:
            raise ValueError(f"member {i} is outside the {self.size} tracked")
        self.wins = np.delete(self.wins, i)
        self.games = np.delete(self.games, i)
        self.played = np.delete(self.played, i)

    def update(self, member_indices, outcomes) -> None:
        """Fold in a batch of finished episodes: opponent index and learner outcome ∈ [0, 1] each."""
        idx = np.asarray(member_indices).reshape(-1)
        o = np.asarray(outcomes, np.float64).reshape(-1)
        if idx.shape != o.shape:
            raise ValueError(f"{idx.size} member indices but {o.size} outcomes")
        if idx.size == 0:
            return
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"member indices must be integers, got dtype {idx.dtype}")
        if idx.min() < 0 or idx.max() >= self.size:
            raise ValueError(f"member indices must be in [0, {self.size}), got {idx}")
        _check_rates(o, "outcomes")
        idx = idx.astype(np.int64)
        counts = np.bincount(idx, minlength=self.size)
        # Rank of each episode among its member's games in this batch, so the last one weighs 1.
        order = np.argsort(idx, kind="stable")
        rank = np.empty_like(idx)
        rank[order] = np.arange(idx.size) - (np.cumsum(counts) - counts)[idx[order]]
        w = self.cfg.decay ** (counts[idx] - 1 - rank).astype(np.float64)
        shrink = self.cfg.decay ** counts.astype(np.float64)
        self.wins = shrink * self.wins + np.bincount(idx, weights=w * o, minlength=self.size)
        self.games = shrink * self.games + np.bincount(idx, weights=w, minlength=self.size)
        self.played = self.played + counts

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(win rate x_i per member, games played per member) by the formula in the class doc."""
        cfg = self.cfg
        denom = self.games + cfg.prior_games
        blended = np.divide(
            self.wins + cfg.prior * cfg.prior_games,
            denom,
            out=np.full(self.size, cfg.prior),
            where=denom > 0.0,
        )
        # Counts can drift past [0, 1] by rounding only; keep priority() inputs valid.
        blended = np.clip(blended, 0.0, 1.0)
        return np.where(self.played < cfg.min_games, cfg.prior, blended), self.played.copy()

    def state_dict(self) -> dict:
        """Plain JSON-able checkpoint (lists of floats / ints); round-trips bit for bit."""
        return {
            "role": self.role,
            "wins": self.wins.tolist(),
            "games": self.games.tolist(),
            "played": self.played.tolist(),
        }

    @classmethod
    def from_state_dict(cls, state: dict, cfg: LeagueConfig) -> WinRates:
        """Rebuild from :meth:`state_dict` output (the config is not part of the state)."""
        wr = cls(cfg, role=state["role"])
        wr.wins = np.asarray(state["wins"], np.float64).reshape(-1)
        wr.games = np.asarray(state["games"], np.float64).reshape(-1)
        wr.played = np.asarray(state["played"], np.int64).reshape(-1)
        if not wr.wins.size == wr.games.size == wr.played.size:
            raise ValueError("win-rate state has lists of different lengths")
        return wr
