"""The two roles of the game and their vocabulary: `Role`, `ROLES`, `other(role)`.

Agents are ordered pursuers first, then evaders (`PursuitEvasion.team(role)` gives a role's
agent indices); every layer names a role with these two strings.
"""

from __future__ import annotations

from typing import Literal

Role = Literal["pursuer", "evader"]
"""A side of the game."""

ROLES: tuple[Role, Role] = ("pursuer", "evader")
"""Both roles, in agent order (pursuers first)."""


def check_role(role: str) -> Role:
    """`role` itself, or a ValueError naming the allowed values."""
    if role not in ROLES:
        raise ValueError(f"role must be 'pursuer' or 'evader', got {role!r}")
    return role  # type: ignore[return-value]


def other(role: str) -> Role:
    """The opposing role."""
    return "evader" if check_role(role) == "pursuer" else "pursuer"
