"""Gauss linking integrals of polylines: linking number Lk and writhe Wr (paper eqs. 6-7).

For two curves r_1, r_2 the Gauss integral is

    Lk = 1/(4 pi) * int int (r_1 - r_2) . (dr_1 x dr_2) / |r_1 - r_2|^3,

and the writhe Wr of one curve is the same integral of the curve with itself. For polylines the
double integral splits into a sum over segment pairs. Two evaluations are provided:

- ``method="exact"``: the integral over a pair of straight segments equals (up to sign) the solid
  angle that the parallelogram {r_1(s) - r_2(t)} subtends at the origin (Banchoff 1976;
  Klenin & Langowski 2000). The parallelogram is split into two triangles and each triangle's
  solid angle is evaluated with the Van Oosterom-Strackee formula
  ``Omega = 2 atan2(v1.(v2 x v3), |v1||v2||v3| + (v1.v2)|v3| + (v1.v3)|v2| + (v2.v3)|v1|)``,
  the two-atan2 form that stays accurate in float32 (Arai 2013), unlike the four-arcsin form.
  The triple product of a cell, v1 . (v2 x v3) = -(p_a - q_b) . (e_a x e_b), is the
  midpoint-form numerator. A pair of coplanar segments (zero triple product) has an
  identically vanishing integrand and contributes exactly 0, also when the segments cross.
- ``method="midpoint"``: the paper's eq. 6, one sample per segment pair at the segment midpoints,
  ``(dr_a x dr_b) . (m_a - m_b) / (|m_a - m_b|^3 + eps)``. It converges to the exact value as
  segments are refined but is biased for coarse or close segments. (Eq. 6 also writes the sum as
  b != a; for two different curves that index restriction is meaningless and is not applied.)

Curves are open chains by default, so Lk and Wr are real numbers, not integers; with
``closed=True`` the closing segment from the last node back to the first is added and Lk of
two disjoint closed curves is an integer (up to rounding). Adjacent segments of one curve share
a node; their Gauss integral is zero and they are excluded from the writhe. Lengths are in any
consistent unit (the integrals are scale free). All functions are pure and jit / vmap / grad
safe: norms and atan2 use the double-``where`` trick so that gradients are finite even at
touching or coincident segments.
"""

from __future__ import annotations

import itertools
from functools import lru_cache, partial

import chex
import jax
import jax.numpy as jnp
import numpy as np

_METHODS = ("exact", "midpoint")
_FOUR_PI = 4.0 * np.pi


def _check_method(method: str) -> None:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")


def _check_curve(name: str, curve: jax.Array, min_nodes: int = 2) -> None:
    chex.assert_rank(curve, 2)
    chex.assert_type(curve, float)
    if curve.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (M, 3), got {curve.shape}")
    if curve.shape[0] < min_nodes:
        raise ValueError(f"{name} needs at least {min_nodes} nodes, got {curve.shape[0]}")


def _tiny(dtype) -> float:
    return float(np.finfo(dtype).tiny) * 1e4


def safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """atan2(y, x) in radians with value 0 and finite gradient at y = x = 0."""
    tiny = _tiny(jnp.result_type(x))
    bad = (x * x + y * y) <= tiny
    return jnp.where(bad, 0.0, jnp.arctan2(jnp.where(bad, 0.0, y), jnp.where(bad, 1.0, x)))


def _close(curve: jax.Array) -> jax.Array:
    return jnp.concatenate([curve, curve[..., :1, :]], axis=-2)


def _components(x: jax.Array, axis: str) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Split (..., S, 3) into three (..., S, 1) ('a') or (..., 1, S) ('b') component arrays."""
    return tuple(x[..., :, None, i] if axis == "a" else x[..., None, :, i] for i in range(3))


def _sub(u, v):
    return tuple(a - b for a, b in zip(u, v))


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _norm(u):
    """Euclidean norm of a component tuple whose gradient is finite (zero) at u = 0."""
    sq = _dot(u, u)
    tiny = _tiny(sq.dtype)
    ok = sq > tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _exact_cells(p: jax.Array, q: jax.Array) -> jax.Array:
    """Gauss integral over every segment pair of polylines p (..., M, 3) and q (..., K, 3).

    Returns (..., M-1, K-1): entry [a, b] is the integral over segment a of p and segment b of q
    of (r_p - r_q) . (dr_p x dr_q) / |r_p - r_q|^3, i.e. 4 pi times that pair's share of Lk. It
    equals minus the solid angle (steradians) of the parallelogram with corners
    v1 = p_a - q_b, v2 = p_{a+1} - q_b, v3 = p_{a+1} - q_{b+1}, v4 = p_a - q_{b+1}, split into
    the triangles (v1, v2, v3) and (v1, v3, v4). Written component-wise and elementwise over the
    (a, b) grid so that XLA fuses the whole evaluation and its reduction into one kernel.
    """
    pa0, pa1 = _components(p[..., :-1, :], "a"), _components(p[..., 1:, :], "a")
    qb0, qb1 = _components(q[..., :-1, :], "b"), _components(q[..., 1:, :], "b")
    v1, v2, v3, v4 = _sub(pa0, qb0), _sub(pa1, qb0), _sub(pa1, qb1), _sub(pa0, qb1)
    ea, eb = _sub(pa1, pa0), _sub(qb1, qb0)
    cross = _cross(ea, eb)
    triple = -_dot(v1, cross)
    n1, n2, n3, n4 = _norm(v1), _norm(v2), _norm(v3), _norm(v4)
    v13 = _dot(v1, v3)
    den1 = n1 * n2 * n3 + _dot(v1, v2) * n3 + v13 * n2 + _dot(v2, v3) * n1
    den2 = n1 * n3 * n4 + v13 * n4 + _dot(v1, v4) * n3 + _dot(v3, v4) * n1
    omega = 2.0 * (safe_atan2(triple, den1) + safe_atan2(triple, den2))
    return jnp.where(triple == 0.0, 0.0, -omega)


def _midpoint_cells(p: jax.Array, q: jax.Array, eps: float) -> jax.Array:
    """Paper eq. 6 per segment pair: (e_a x e_b) . (m_a - m_b) / (|m_a - m_b|^3 + eps)."""
    pa0, pa1 = _components(p[..., :-1, :], "a"), _components(p[..., 1:, :], "a")
    qb0, qb1 = _components(q[..., :-1, :], "b"), _components(q[..., 1:, :], "b")
    ea, eb = _sub(pa1, pa0), _sub(qb1, qb0)
    r = tuple(0.5 * (a0 + a1 - b0 - b1) for a0, a1, b0, b1 in zip(pa0, pa1, qb0, qb1))
    cross = _cross(ea, eb)
    dist = _norm(r)
    return _dot(cross, r) / (dist**3 + eps)


def _cells(p, q, method: str, eps: float):
    if method == "exact":
        return _exact_cells(p, q)
    return _midpoint_cells(p, q, eps)


def _writhe_mask(n_seg: int, closed: bool) -> np.ndarray:
    """Boolean (S, S) mask of segment pairs a < b that do not share a node."""
    a, b = np.meshgrid(np.arange(n_seg), np.arange(n_seg), indexing="ij")
    mask = b >= a + 2
    if closed and n_seg >= 3:
        mask &= ~((a == 0) & (b == n_seg - 1))
    return mask


@partial(jax.jit, static_argnames=("closed", "method", "eps"))
def linking_number(
    curve_a: jax.Array,
    curve_b: jax.Array,
    *,
    closed: bool = False,
    method: str = "exact",
    eps: float = 1e-12,
) -> jax.Array:
    """Gauss linking number Lk of two polylines (M, 3) and (K, 3); dimensionless.

    Open chains (default) give a real number; ``closed=True`` closes both curves. ``eps`` is the
    regulariser of the midpoint method's denominator (in length^3) and is unused by the exact one.
    """
    _check_method(method)
    _check_curve("curve_a", curve_a)
    _check_curve("curve_b", curve_b)
    if closed:
        curve_a, curve_b = _close(curve_a), _close(curve_b)
    return jnp.sum(_cells(curve_a, curve_b, method, eps)) / _FOUR_PI


@partial(jax.jit, static_argnames=("closed", "method", "eps"))
def writhe(
    curve: jax.Array, *, closed: bool = False, method: str = "exact", eps: float = 1e-12
) -> jax.Array:
    """Writhe Wr of a polyline (M, 3), eq. 7, adjacent segments excluded; dimensionless."""
    _check_method(method)
    _check_curve("curve", curve)
    if closed:
        curve = _close(curve)
    mask = _writhe_mask(curve.shape[0] - 1, closed)
    cells = _cells(curve, curve, method, eps)
    return 2.0 * jnp.sum(jnp.where(mask, cells, 0.0)) / _FOUR_PI


@lru_cache(maxsize=None)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    pairs = np.array(list(itertools.combinations(range(n), 2)), dtype=np.int32).reshape(-1, 2)
    return pairs[:, 0], pairs[:, 1]


def _check_arms(arms: jax.Array) -> None:
    chex.assert_rank(arms, 3)
    chex.assert_type(arms, float)
    if arms.shape[-1] != 3 or arms.shape[1] < 2:
        raise ValueError(f"arms must have shape (N, M >= 2, 3), got {arms.shape}")


@partial(jax.jit, static_argnames=("method", "eps"))
def linking_and_writhe(
    arms: jax.Array, *, method: str = "exact", eps: float = 1e-12
) -> tuple[jax.Array, jax.Array]:
    """Pairwise Lk (N, N) with zero diagonal and writhes Wr (N,) of N open polylines (N, M, 3).

    One fused evaluation over the N(N-1)/2 distinct arm pairs and the N self pairs; Lk is
    symmetric by construction (Lk_jk = Lk_kj for the Gauss integral).
    """
    _check_method(method)
    _check_arms(arms)
    n, m, _ = arms.shape
    jj, kk = _pairs(n)
    diag = np.arange(n, dtype=np.int32)
    p = arms[np.concatenate([jj, diag])]
    q = arms[np.concatenate([kk, diag])]
    cells = _cells(p, q, method, eps)
    n_pairs = jj.shape[0]
    lk_pairs = jnp.sum(cells[:n_pairs], axis=(-1, -2)) / _FOUR_PI
    mask = _writhe_mask(m - 1, closed=False)
    wr = 2.0 * jnp.sum(jnp.where(mask, cells[n_pairs:], 0.0), axis=(-1, -2)) / _FOUR_PI
    lk = jnp.zeros((n, n), arms.dtype).at[jj, kk].set(lk_pairs).at[kk, jj].set(lk_pairs)
    return lk, wr


@partial(jax.jit, static_argnames=("method", "eps"))
def linking_matrix(arms: jax.Array, *, method: str = "exact", eps: float = 1e-12) -> jax.Array:
    """Pairwise open-chain linking numbers (N, N) of arms (N, M, 3), zero diagonal."""
    _check_method(method)
    _check_arms(arms)
    n = arms.shape[0]
    jj, kk = _pairs(n)
    lk_pairs = jnp.sum(_cells(arms[jj], arms[kk], method, eps), axis=(-1, -2)) / _FOUR_PI
    return jnp.zeros((n, n), arms.dtype).at[jj, kk].set(lk_pairs).at[kk, jj].set(lk_pairs)


@partial(jax.jit, static_argnames=("method", "eps"))
def writhes(arms: jax.Array, *, method: str = "exact", eps: float = 1e-12) -> jax.Array:
    """Open-chain writhes (N,) of arms (N, M, 3)."""
    _check_method(method)
    _check_arms(arms)
    mask = _writhe_mask(arms.shape[1] - 1, closed=False)
    cells = _cells(arms, arms, method, eps)
    return 2.0 * jnp.sum(jnp.where(mask, cells, 0.0), axis=(-1, -2)) / _FOUR_PI
