"""Nash equilibrium of a zero-sum meta-game between pursuer and evader policies, by linear programming.

    payoff A (m, n)   A_ij = pursuer i's in-FOV rate against evader j; pursuers (rows) maximize
    row LP            max v  s.t.  Aᵀ x ≥ v·1,  Σ x = 1,  x ≥ 0
    col LP            min w  s.t.  A y ≤ w·1,   Σ y = 1,  y ≥ 0
    value             v = w = xᵀ A y            (strong LP duality: the minimax theorem)

Both LPs are solved with HiGHS (`scipy.optimize.linprog`), so each player's strategy is an
optimal one on its own rather than read off the other's duals.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog

SUPPORT_TOL = 1e-6
"""A pure strategy is in the support if its equilibrium probability exceeds this."""

_HIGHS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
"""Tighter than HiGHS' default 1e-7, so exploitability of the result is ≲ 1e-9 on [0, 1] payoffs."""


class NashResult(NamedTuple):
    """Equilibrium of a zero-sum matrix game (row player maximizes)."""

    value: float
    """Game value xᵀ A y: the row player's guaranteed payoff (the column player's guaranteed cap)."""
    row_strategy: np.ndarray
    """Row (pursuer) mixed strategy, shape (m,), nonnegative, sums to 1."""
    col_strategy: np.ndarray
    """Column (evader) mixed strategy, shape (n,), nonnegative, sums to 1."""
    row_support: np.ndarray
    """Row indices with probability > SUPPORT_TOL."""
    col_support: np.ndarray
    """Column indices with probability > SUPPORT_TOL."""


def _check_payoff(payoff) -> np.ndarray:
    """The payoff as a float64 (m, n) array; ValueError unless 2-D, nonempty and finite."""
    a = np.asarray(payoff, np.float64)
    if a.ndim != 2:
        raise ValueError(f"payoff must be a 2-D matrix, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"payoff must be nonempty, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("payoff must be finite (no NaN or inf)")
    return a


def _check_strategy(p, n: int, who: str) -> np.ndarray:
    """A mixed strategy over `n` actions as float64; ValueError unless a distribution."""
    p = np.asarray(p, np.float64).reshape(-1)
    if p.size != n or not np.all(np.isfinite(p)) or np.any(p < -1e-12):
        raise ValueError(f"{who} strategy must be {n} nonnegative probabilities, got {p}")
    if abs(p.sum() - 1.0) > 1e-6:
        raise ValueError(f"{who} strategy must sum to 1, got {p.sum()}")
    return p


def _maximin(a: np.ndarray) -> np.ndarray:
    """Optimal mixed strategy of the maximizing row player of `a` (m, n)."""
    m, n = a.shape
    # Variables (x_1 … x_m, v): minimize −v subject to v − (Aᵀ x)_j ≤ 0 for every column j.
    c = np.zeros(m + 1)
    c[-1] = -1.0
    a_ub = np.hstack([-a.T, np.ones((n, 1))])
    a_eq = np.hstack([np.ones((1, m)), np.zeros((1, 1))])
    bounds = [(0.0, None)] * m + [(None, None)]
    res = linprog(
        c, A_ub=a_ub, b_ub=np.zeros(n), A_eq=a_eq, b_eq=[1.0], bounds=bounds, options=_HIGHS
    )
    if res.status != 0:
        raise RuntimeError(f"meta-game LP failed: {res.message}")
    # Solver round-off can leave tiny negatives; a strategy must be an exact distribution.
    x = np.clip(res.x[:m], 0.0, None)
    return x / x.sum()


def solve_zero_sum(payoff) -> NashResult:
    """Nash equilibrium of the zero-sum game `payoff` (m, n): rows maximize, columns minimize."""
    a = _check_payoff(payoff)
    row = _maximin(a)
    # The minimizing column player of A is the maximizing row player of −Aᵀ.
    col = _maximin(-a.T)
    return NashResult(
        value=float(row @ a @ col),
        row_strategy=row,
        col_strategy=col,
        row_support=np.flatnonzero(row > SUPPORT_TOL),
        col_support=np.flatnonzero(col > SUPPORT_TOL),
    )


def exploitability(payoff, row, col) -> float:
    """NashConv: max_i (A y)_i − min_j (xᵀ A)_j, both players' total gain from best-responding.

    Nonnegative, and 0 exactly at an equilibrium; a pair with exploitability ε is an ε-Nash
    equilibrium (neither player can gain more than ε by deviating).
    """
    a = _check_payoff(payoff)
    x = _check_strategy(row, a.shape[0], "row")
    y = _check_strategy(col, a.shape[1], "column")
    return float(np.max(a @ y) - np.min(x @ a))
