"""Symmetric positive definite block-tridiagonal linear systems, batched: the per-rod solve of the
linearly implicit integrator.

A matrix with diagonal blocks D_k (..., n, n), k = 0..K-1, and sub-diagonal blocks L_k = A[k, k-1]
(..., n, n), k = 1..K-1 (L_0 unused), A[k-1, k] = L_k^T. The factorisation is the block LDL^T
recursion S_0 = D_0, S_k = D_k - L_k S_{k-1}^{-1} L_k^T with the inverses S_k^{-1} stored, so a solve
is two sweeps of small matrix-vector products. The n x n inverses are Gauss-Jordan sweeps without
pivoting (valid for SPD blocks, which every Schur complement of an SPD matrix is), written as
elementwise array operations so that XLA fuses them over the batch.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from tamarl_jax.physics import rod


def spd_inverse(A):
    """Inverse of SPD matrices A (..., n, n) by n Gauss-Jordan sweeps (no pivoting)."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    M = A
    for k in range(n):
        d = M[..., k, k]
        col = M[..., :, k]
        row = M[..., k, :]
        upd = M - col[..., :, None] * row[..., None, :] / d[..., None, None]
        rk = (idx == k)[:, None]
        ck = (idx == k)[None, :]
        M = jnp.where(rk & ck, -1.0 / d[..., None, None],
                      jnp.where(rk, row[..., None, :] / d[..., None, None],
                                jnp.where(ck, col[..., :, None] / d[..., None, None], upd)))
    return -M


_mv = rod.matvec
_mtv = rod.rmatvec


def _mm(A, B):  # broadcast-reduce: measured faster than einsum for the 6 x 6 recursion on CPU
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], -2)


@struct.dataclass
class BlockTriFactor:
    """Factorisation of a block-tridiagonal SPD matrix: ``S_inv`` (..., K, n, n) inverses of the
    Schur complements, ``W`` (..., K, n, n) = L_k S_{k-1}^{-1} (W_0 = 0), ``L`` the sub-diagonal."""

    S_inv: jnp.ndarray
    W: jnp.ndarray
    L: jnp.ndarray


def factor(D, L) -> BlockTriFactor:
    """Factor the matrix with diagonal blocks D (..., K, n, n) and sub-diagonal blocks L (..., K, n, n)
    (L[..., 0] ignored)."""
    K = D.shape[-3]
    S_inv, W = [], [jnp.zeros_like(D[..., 0, :, :])]
    Si = spd_inverse(D[..., 0, :, :])
    S_inv.append(Si)
    for k in range(1, K):
        Wk = _mm(L[..., k, :, :], Si)
        S = D[..., k, :, :] - _mm(Wk, jnp.swapaxes(L[..., k, :, :], -1, -2))
        Si = spd_inverse(0.5 * (S + jnp.swapaxes(S, -1, -2)))
        W.append(Wk)
        S_inv.append(Si)
    return BlockTriFactor(S_inv=jnp.stack(S_inv, -3), W=jnp.stack(W, -3), L=L)


def solve(f: BlockTriFactor, b):
    """Solve A z = b for b (..., K, n) with the factorisation ``f``."""
    K = b.shape[-2]
    y = [b[..., 0, :]]
    for k in range(1, K):
        y.append(b[..., k, :] - _mv(f.W[..., k, :, :], y[-1]))
    z = [None] * K
    z[K - 1] = _mv(f.S_inv[..., K - 1, :, :], y[K - 1])
    for k in range(K - 2, -1, -1):
        z[k] = _mv(f.S_inv[..., k, :, :], y[k] - _mtv(f.L[..., k + 1, :, :], z[k + 1]))
    return jnp.stack(z, -2)


def dense(D, L):
    """The dense matrix (..., K n, K n) of the blocks (for tests)."""
    K, n = D.shape[-3], D.shape[-1]
    rows = []
    for i in range(K):
        row = []
        for j in range(K):
            if i == j:
                row.append(D[..., i, :, :])
            elif i == j + 1:
                row.append(L[..., i, :, :])
            elif j == i + 1:
                row.append(jnp.swapaxes(L[..., j, :, :], -1, -2))
            else:
                row.append(jnp.zeros_like(D[..., 0, :, :]))
        rows.append(jnp.concatenate(row, -1))
    return jnp.concatenate(rows, -2)
