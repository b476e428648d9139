"""Generalized advantage estimation (Schulman et al. 2016) with termination / truncation.

Time-major arrays (T, …). With b_t the value of the true next state s_{t+1} (for an episode
that ended at t, the value of its final state before the auto-reset):

    δ_t = r_t + γ (1 − terminated_t) b_t − V(s_t)
    A_t = δ_t + γ λ (1 − done_t) A_{t+1},   A_T = 0
    R_t = A_t + V(s_t)

Termination drops the bootstrap; truncation (a time limit) keeps it but, like termination,
stops the recursion, since s_{t+1} then starts a new episode.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array, lax


def gae(
    rewards: Array,
    values: Array,
    bootstrap_values: Array,
    terminated: Array,
    done: Array,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """(advantages, returns), each (T, …), from time-major rollout arrays (T, …)."""
    rewards = jnp.asarray(rewards, jnp.float32)
    values = jnp.asarray(values, jnp.float32)
    not_terminated = 1.0 - jnp.asarray(terminated, jnp.float32)
    not_done = 1.0 - jnp.asarray(done, jnp.float32)
    deltas = rewards + gamma * not_terminated * bootstrap_values - values

    def step(next_adv: Array, xs: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, cont = xs
        adv = delta + gamma * lam * cont * next_adv
        return adv, adv

    _, advantages = lax.scan(step, jnp.zeros_like(deltas[0]), (deltas, not_done), reverse=True)
    return advantages, advantages + values
