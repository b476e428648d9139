"""Pool of archived policies of one role, stacked along a leading axis of fixed capacity.

    params leaf shape (capacity, *leaf shape)    slot i = member i, i < size
    slots size … capacity − 1                    copies of slot 0 (gathers never read garbage)
    gather(params, index) = tree.map(lambda p: p[index], params)

Because every round has the same shapes, a jitted training step can take the pool as an argument
and, under one `jax.vmap`, run each arena against its own opponent picked by an index array,
without recompiling when members change. Memory is bounded by capacity × one policy's params.

Members are kept in insertion order. When full, adding evicts slot 1, the oldest member except
slot 0 (the warm-up policy, which is never evicted, so the league keeps its anchor), and the
members after it shift down one slot (FIFO); the new member goes last. Mirror that in
:class:`WinRates` with `remove_member(1)` then `add_member()`.
"""

from __future__ import annotations

import copy
from typing import Any

import jax
import jax.numpy as jnp

from agilepe.policies.pool import gather, newest_main

PyTree = Any

METADATA_KEYS = ("name", "iteration", "frames", "curriculum", "parent")
"""Metadata a trainer records per member: its name (unique in the pool, required), training
iteration and frames when archived, curriculum state dict, and the name of the policy it was
copied from. Only `name` is enforced; values must be JSON-able for checkpoints."""


def _signature(tree: PyTree) -> tuple:
    """(tree structure, per-leaf (shape, dtype)): what must match between members."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)


class Pool:
    """Archived policies of one role: a stacked parameter pytree plus one metadata dict each."""

    def __init__(self, params: PyTree, metadata: list[dict], capacity: int) -> None:
        """Use :meth:`create` or :meth:`restore`; this only stores already checked fields."""
        self.params = params
        self._meta = metadata
        self.capacity = capacity

    @classmethod
    def create(cls, template_params: PyTree, capacity: int) -> Pool:
        """An empty pool whose members have the structure, shapes and dtypes of `template_params`."""
        if capacity < 2:
            raise ValueError(f"capacity = {capacity} must be ≥ 2 (slot 0 is never evicted)")
        stacked = jax.tree.map(
            lambda p: jnp.broadcast_to(jnp.asarray(p), (capacity, *jnp.shape(p))), template_params
        )
        return cls(stacked, [], capacity)

    @property
    def size(self) -> int:
        """Number of members (≤ capacity)."""
        return len(self._meta)

    @property
    def full(self) -> bool:
        """Whether the next :meth:`add` evicts a member."""
        return self.size == self.capacity

    def next_eviction(self) -> int | None:
        """Slot the next :meth:`add` evicts (1 when full), or None if it only appends."""
        return 1 if self.full else None

    def members(self) -> list[dict]:
        """Metadata of every member, in slot order (copies: editing them changes nothing)."""
        return copy.deepcopy(self._meta)

    def names(self) -> list[str]:
        """Member names in slot order."""
        return [m["name"] for m in self._meta]

    def index_of(self, name: str) -> int:
        """Slot of the member called `name` (ValueError if absent)."""
        return self.names().index(name)

    def final_slot(self) -> int:
        """Slot of the newest member a main learner archived (not an exploiter's snapshot)."""
        return self.index_of(newest_main(self.names()))

    def member_params(self, slot: int) -> PyTree:
        """Params of one member (unstacked)."""
        if not 0 <= slot < self.size:
            raise ValueError(f"slot {slot} is outside the pool of {self.size}")
        return gather(self.params, slot)

    def add(self, params: PyTree, meta: dict) -> int:
        """Archive a policy with its metadata; returns its slot (evicts slot 1 first when full)."""
        if not isinstance(meta, dict) or not isinstance(meta.get("name"), str):
            raise ValueError(f"meta must be a dict with a string 'name', got {meta!r}")
        if meta["name"] in self.names():
            raise ValueError(f"a member called {meta['name']!r} is already in the pool")
        template = gather(self.params, 0)
        if _signature(params) != _signature(template):
            raise ValueError("params do not match the pool's structure, shapes and dtypes")
        meta = copy.deepcopy(meta)
        if self.size == 0:
            # First member: fill every slot with it, so padding copies slot 0.
            self.params = jax.tree.map(
                lambda s, p: jnp.broadcast_to(jnp.asarray(p), s.shape), self.params, params
            )
            self._meta = [meta]
            return 0
        if self.full:
            self.params = jax.tree.map(
                lambda s, p: jnp.concatenate([s[:1], s[2:], jnp.asarray(p)[None]]),
                self.params,
                params,
            )
            del self._meta[1]
            self._meta.append(meta)
            return self.size - 1
        slot = self.size
        self.params = jax.tree.map(lambda s, p: s.at[slot].set(p), self.params, params)
        self._meta.append(meta)
        return slot

    def state(self) -> tuple[PyTree, list[dict]]:
        """(stacked params, metadata list) for a checkpoint; :meth:`restore` inverts it exactly."""
        return self.params, copy.deepcopy(self._meta)

    @classmethod
    def restore(cls, params: PyTree, metadata: list[dict], capacity: int) -> Pool:
        """Rebuild a pool from :meth:`state` output (leaves may be NumPy arrays), bit for bit."""
        if capacity < 2:
            raise ValueError(f"capacity = {capacity} must be ≥ 2 (slot 0 is never evicted)")
        if len(metadata) > capacity:
            raise ValueError(f"{len(metadata)} members do not fit capacity {capacity}")
        leaves = jax.tree.leaves(params)
        if not leaves or any(jnp.ndim(x) == 0 or jnp.shape(x)[0] != capacity for x in leaves):
            raise ValueError(f"every params leaf needs a leading axis of length {capacity}")
        names = [m.get("name") if isinstance(m, dict) else None for m in metadata]
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise ValueError("every metadata entry needs a unique string 'name'")
        return cls(jax.tree.map(jnp.asarray, params), copy.deepcopy(list(metadata)), capacity)
