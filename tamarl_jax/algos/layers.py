"""Orthogonal initialisation without LAPACK, and the dense layer every network is built from.

``jax.nn.initializers.orthogonal`` draws a Gaussian matrix Z and keeps the Q of its QR
factorisation (signs fixed by diag R > 0). On a CPU that QR is LAPACK's geqrf / orgqr, called
through jaxlib's FFI kernels, which split a batch of matrices over XLA's intra-op thread pool
and block until the pieces are done. A batch of matrices arises wherever an initialiser runs
under ``vmap`` (MASAC's and MAAC's twin critics, ``nn.vmap``; HAPPO's per-arm actors), and
XLA:CPU runs independent thunks concurrently on that same pool. On a 2-core CPU two such calls
then occupy both pool threads while each waits for pieces queued behind the other: the program
never finishes (seen in gdb: both workers in ``ParallelBatchMap``'s ``BlockingCounter::Wait``,
the main thread in ``BlockUntilReady``). ``orthogonal`` here computes the same Q with
Gram-Schmidt in plain XLA operations, so no network's initialisation calls LAPACK.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


def orthonormal_columns(z: jax.Array) -> jax.Array:
    """Q (m, n) of the QR factorisation z = Q R of a full-rank z (m, n), m >= n, with the
    unique sign convention diag R > 0: classical Gram-Schmidt with one re-orthogonalisation
    per column ("twice is enough"), so ||Q^T Q - I|| stays at the dtype's rounding level."""
    m, n = z.shape
    if m < n:
        raise ValueError(f"orthonormal_columns needs rows >= columns, got shape {z.shape}")

    dot = lambda x, y: jnp.matmul(x, y, precision=jax.lax.Precision.HIGHEST)  # no TF32 on a GPU

    def column(k, q):
        a = jax.lax.dynamic_slice_in_dim(z, k, 1, axis=1)[:, 0]
        v = a - dot(q, dot(q.T, a))  # columns k.. of q are still zero
        v = v - dot(q, dot(q.T, v))
        return jax.lax.dynamic_update_slice_in_dim(q, (v / jnp.linalg.norm(v))[:, None], k, axis=1)

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(z))


def orthogonal(scale: float = 1.0, column_axis: int = -1) -> nn.initializers.Initializer:
    """The initialiser of ``jax.nn.initializers.orthogonal(scale, column_axis)``: the same
    Gaussian draw and the same matrix up to rounding, computed by ``orthonormal_columns``, for
    real dtypes (in the dtype given: half precision gives a less orthogonal matrix)."""

    def init(key, shape, dtype=None):
        dtype = jnp.result_type(float) if dtype is None else dtype
        if len(shape) < 2:
            raise ValueError(f"orthogonal initializer needs a shape of at least 2 dimensions, got {shape}")
        if not jnp.issubdtype(dtype, jnp.floating):
            raise ValueError(f"orthogonal initializer needs a real floating dtype, got {jnp.dtype(dtype)}")
        if 0 in shape:
            return jnp.zeros(shape, dtype)
        n_rows, n_cols = math.prod(shape) // shape[column_axis], shape[column_axis]
        z = jax.random.normal(key, (max(n_rows, n_cols), min(n_rows, n_cols)), dtype)
        q = orthonormal_columns(z)
        q = q.T if n_rows < n_cols else q
        q = jnp.reshape(q, tuple(np.delete(shape, column_axis)) + (shape[column_axis],))
        return jnp.asarray(scale, dtype) * jnp.moveaxis(q, -1, column_axis)

    return init


def dense(n: int, scale: float = np.sqrt(2)) -> nn.Dense:
    """A dense layer of ``n`` outputs with orthogonal weights of gain ``scale`` and zero bias."""
    return nn.Dense(n, kernel_init=orthogonal(scale), bias_init=nn.initializers.zeros)
