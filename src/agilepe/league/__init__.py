"""League: opponent pools, win-rate bookkeeping and (prioritized) fictitious self-play sampling."""

from agilepe.league.matchmaking import (
    LeagueConfig,
    WinRates,
    outcome,
    priority,
    sample_opponents,
    sampling_probs,
)
from agilepe.league.pool import Pool

__all__ = [
    "LeagueConfig",
    "Pool",
    "WinRates",
    "outcome",
    "priority",
    "sample_opponents",
    "sampling_probs",
]
