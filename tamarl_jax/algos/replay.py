"""Replay buffers for the off-policy algorithms: a FIFO ring buffer of transitions as a pytree
(it lives inside the jitted, seed-vmapped training state and its checkpoints), and the dual
experience pool of the topology-aware variants (a normal and a risky buffer, batches mixed in a
set proportion).

Why not flashbax: its buffers write every row of a fixed-shape ``add``. The dual pool routes each
transition of a step's fixed-shape batch to the pool its topology status picks, a data-dependent
split that flashbax's ``add`` cannot express, and flashbax's ``Mixer`` draws its fixed shares
even from a buffer that holds nothing yet. One buffer type serves both cases here: ``add`` takes
a mask, and ``sample_mixed`` takes its shares from a pool only once that pool holds data.

Every leaf of ``data`` has a leading axis of length ``capacity``. ``ptr`` is the next row
written, ``size`` the number of rows holding data (<= capacity), ``added`` the number of
transitions ever inserted (``added - size`` of them were overwritten, oldest first).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Replay:
    """A ring buffer of transitions (see the module docstring)."""

    data: dict
    ptr: jax.Array
    size: jax.Array
    added: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]

    @staticmethod
    def init(example, capacity: int) -> "Replay":
        """An empty buffer of ``capacity`` rows shaped like the single transition ``example``."""
        data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
        z = jnp.zeros((), jnp.int32)
        return Replay(data=data, ptr=z, size=z, added=z)

    def add(self, items, mask=None) -> "Replay":
        """The buffer after inserting the rows of ``items`` (leading axis B) where ``mask`` (B,)
        bool is True (all rows without a mask), in row order, overwriting the oldest rows once
        full. B must not exceed the capacity."""
        b = jax.tree.leaves(items)[0].shape[0]
        cap = self.capacity
        if b > cap:
            raise ValueError(f"replay: a batch of {b} rows exceeds the buffer's capacity {cap}")
        mask = jnp.ones((b,), bool) if mask is None else mask
        offset = jnp.cumsum(mask.astype(jnp.int32)) - 1
        rows = jnp.where(mask, (self.ptr + offset) % cap, cap)  # row ``cap`` is out of range: dropped
        data = jax.tree.map(lambda d, x: d.at[rows].set(x.astype(d.dtype), mode="drop"), self.data, items)
        k = jnp.sum(mask.astype(jnp.int32))
        return Replay(data=data, ptr=(self.ptr + k) % cap, size=jnp.minimum(self.size + k, cap), added=self.added + k)

    def sample_rows(self, key: jax.Array, n: int) -> jax.Array:
        """``n`` row indices drawn uniformly, with replacement, from the rows holding data (all 0
        while the buffer is empty)."""
        return jax.random.randint(key, (n,), 0, jnp.maximum(self.size, 1))

    def sample(self, key: jax.Array, n: int):
        """``n`` transitions drawn uniformly with replacement (see ``sample_rows``)."""
        rows = self.sample_rows(key, n)
        return jax.tree.map(lambda d: d[rows], self.data)


def mixed_counts(normal: Replay, risky: Replay, n: int, alpha_mix: float) -> jax.Array:
    """() int32: how many of a batch of ``n`` come from the normal pool: round(alpha_mix n) while
    both pools hold data, all of them while the risky pool is empty, none while only the risky
    pool holds data."""
    share = jnp.int32(round(alpha_mix * n))
    return jnp.where(risky.size == 0, n, jnp.where(normal.size == 0, 0, share)).astype(jnp.int32)


def sample_mixed(normal: Replay, risky: Replay, key: jax.Array, n: int, alpha_mix: float):
    """(batch of ``n`` transitions, () int32 number drawn from the risky pool): the first
    ``mixed_counts`` rows uniformly from the normal pool, the rest uniformly from the risky one;
    an empty pool contributes nothing (its rows are never read)."""
    k_n, k_r = jax.random.split(key)
    n_normal = mixed_counts(normal, risky, n, alpha_mix)
    from_normal = jnp.arange(n) < n_normal
    a, b = normal.sample(k_n, n), risky.sample(k_r, n)
    pick = lambda x, y: jnp.where(jnp.reshape(from_normal, (n,) + (1,) * (x.ndim - 1)), x, y)
    return jax.tree.map(pick, a, b), n - n_normal
