"""League: opponent pools, win-rate bookkeeping and (prioritized) fictitious self-play sampling."""

from agilepe.league.matchmaking import (
    ROLES,
    LeagueConfig,
    WinRates,
    outcome,
    priority,
    sample_opponents,
    sampling_probs,
)
from agilepe.league.pool import Pool, gather

__all__ = [
    "ROLES",
    "LeagueConfig",
    "Pool",
    "WinRates",
    "gather",
    "outcome",
    "priority",
    "sample_opponents",
    "sampling_probs",
]
