"""Braid scanner (paper Algorithm 1) over the motion of N reference points, built on lax.scan.

Each arm contributes one reference point per time step (its tip by default). Points are
projected onto the plane perpendicular to ``direction``; the in-plane axes are (e1, e2) with
e1 the normalised component of x (or of y when x is parallel to ``direction``) orthogonal to
``direction`` and e2 = direction x e1, so the default vertical direction gives (x, y); ``angle``
turns both about ``direction`` (:func:`generic_angle` picks one that separates fixed points such
as arm mounts on a grid, so that no two of them tie along e1). Strands are ordered along e1. Between two time steps the points move on straight lines; whenever the
strands at positions i and i+1 (1-based) swap, the letter sigma_i^{+1} is emitted if the left
strand (the one at position i before the swap) has the larger e2 coordinate at the crossing
(it is "on top", the braidlab convention), sigma_i^{-1} otherwise. Several swaps within one step
are applied as adjacent transpositions in order of interpolated crossing time (a kinetic
bubble sort: at each stage the adjacent inverted pair with the earliest crossing swaps), so the
order after every step is exactly sorted by e1 and coincident points never crash (ties are
not inversions). Crossings with equal e2 at the crossing time (a true collision in projection)
are emitted as sigma^{-1} and counted in ``n_degenerate``.

Letters are stored as signed 1-based generator indices (+i = sigma_i, -i = sigma_i^{-1}) in a
fixed-capacity int32 buffer padded with 0. Each arriving letter is simplified at once by free
reduction across commuting letters: it cancels the last letter of the word that does not
commute with it (|i - j| <= 1) if that letter is its inverse, and is appended otherwise. The
word therefore stays reduced in the right-angled Artin group of far commutation, whose reduced
length is unique; that length is |Br|. It is a heuristic of the braid's complexity, not a braid
invariant (the braid relation is not used; see ``braid_reference`` for the exact test). A
letter that arrives when the buffer is full is dropped, ``overflow`` is set and ``n_dropped``
counts it.
"""

from __future__ import annotations

from typing import Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class BraidState:
    """Running state of the braid scanner for N strands.

    Attributes:
      e1, e2: (3,) in-plane unit axes of the projection.
      u, w: (N,) projected coordinates of the strands' last points along e1 and e2.
      order: (N,) int32, order[p] is the strand at position p (0-based, increasing e1).
      letters: (capacity,) int32 simplified word, 0-padded.
      length: () int32, |Br|, the number of letters in the simplified word.
      overflow: () bool, set once a letter was dropped for lack of capacity.
      n_dropped: () int32, letters dropped for lack of capacity.
      n_crossings: () int32, crossings detected (letters emitted before simplification).
      n_degenerate: () int32, crossings whose over/under could not be decided (equal e2).
    """

    e1: jax.Array
    e2: jax.Array
    u: jax.Array
    w: jax.Array
    order: jax.Array
    letters: jax.Array
    length: jax.Array
    overflow: jax.Array
    n_dropped: jax.Array
    n_crossings: jax.Array
    n_degenerate: jax.Array

    @property
    def permutation(self) -> jax.Array:
        """(N,) int32 strand at each position, the braid's final strand order."""
        return self.order


def projection_axes(direction: Sequence[float] | jax.Array, angle: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """Unit in-plane axes (e1, e2) of the plane perpendicular to ``direction``; ``angle`` [rad]
    turns them about ``direction`` (from the x-based e1 towards e2)."""
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0.0:
        raise ValueError(f"direction must be a finite nonzero 3-vector, got {direction!r}")
    if not np.isfinite(angle):
        raise ValueError(f"angle must be finite, got {angle!r}")
    d = d / np.linalg.norm(d)
    ref = np.array([1.0, 0.0, 0.0])
    if abs(d @ ref) > 0.9:
        ref = np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ d) * d
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    e1, e2 = np.cos(angle) * e1 + np.sin(angle) * e2, -np.sin(angle) * e1 + np.cos(angle) * e2
    return jnp.asarray(e1), jnp.asarray(e2)


def generic_angle(points: np.ndarray, direction: Sequence[float] = (0.0, 0.0, 1.0), n_angles: int = 3600) -> float:
    """Ordering angle [rad] in [0, pi) for :func:`projection_axes` that spreads the projections
    of fixed ``points`` (N, 3) (e.g. arm mounts on a grid) along e1 as evenly as possible: the
    angle on a grid of ``n_angles`` that maximises the smallest gap between two points' e1
    coordinates. With the x axis, mounts on a common grid column tie, and every small sway of
    the hanging arms would emit letters."""
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if pts.shape[0] < 2:
        return 0.0
    best, best_gap = 0.0, -1.0
    for a in np.arange(n_angles) * np.pi / n_angles:
        e1, _ = projection_axes(direction, float(a))
        u = np.sort(pts @ np.asarray(e1))
        gap = float(np.min(np.diff(u)))
        if gap > best_gap + 1e-12:
            best, best_gap = float(a), gap
    return best


def push_letter(
    letters: jax.Array, length: jax.Array, letter: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Append ``letter`` to a reduced word with free reduction across commuting letters.

    Returns (letters, length, dropped). ``letter`` = 0 is a no-op. The last letter that does
    not commute with ``letter`` (|gen difference| <= 1, the same generator included) is removed
    if it is the inverse; otherwise the letter is appended, or dropped (dropped = True) when
    the buffer is full.
    """
    capacity = letters.shape[0]
    idx = jnp.arange(capacity)
    gen = jnp.abs(letter)
    valid = idx < length
    blocks = valid & (jnp.abs(jnp.abs(letters) - gen) <= 1)
    last = jnp.max(jnp.where(blocks, idx, -1))
    cancel = (letter != 0) & (last >= 0) & (letters[jnp.maximum(last, 0)] == -letter)
    shifted = jnp.concatenate([letters[1:], jnp.zeros((1,), letters.dtype)])
    removed = jnp.where(idx >= last, shifted, letters)
    full = length >= capacity
    append = (letter != 0) & ~cancel & ~full
    appended = jnp.where(idx == length, letter, letters)
    new_letters = jnp.where(cancel, removed, jnp.where(append, appended, letters))
    new_length = length + append.astype(length.dtype) - cancel.astype(length.dtype)
    dropped = (letter != 0) & ~cancel & full
    return new_letters, new_length, dropped


def _project(state_e1, state_e2, points):
    return points @ state_e1.astype(points.dtype), points @ state_e2.astype(points.dtype)


def braid_init(
    points: jax.Array,
    *,
    direction: Sequence[float] = (0.0, 0.0, 1.0),
    capacity: int = 64,
    angle: float = 0.0,
) -> BraidState:
    """Scanner state at the first time step; points (N, 3) are the strands' reference points,
    ordered along e1 of :func:`projection_axes` (``direction``, ``angle``)."""
    chex.assert_rank(points, 2)
    chex.assert_type(points, float)
    if points.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")
    e1, e2 = projection_axes(direction, angle)
    e1, e2 = e1.astype(points.dtype), e2.astype(points.dtype)
    u, w = _project(e1, e2, points)
    zero = jnp.zeros((), jnp.int32)
    return BraidState(
        e1=e1,
        e2=e2,
        u=u,
        w=w,
        order=jnp.argsort(u, stable=True).astype(jnp.int32),
        letters=jnp.zeros((capacity,), jnp.int32),
        length=zero,
        overflow=jnp.zeros((), bool),
        n_dropped=zero,
        n_crossings=zero,
        n_degenerate=zero,
    )


def braid_update(state: BraidState, points: jax.Array) -> BraidState:
    """Advance the scanner by one time step to the new reference points (N, 3)."""
    chex.assert_shape(points, (state.u.shape[0], 3))
    n = state.u.shape[0]
    u1, w1 = _project(state.e1, state.e2, points)
    u0, w0 = state.u, state.w
    dtype = u0.dtype
    max_swaps = n * (n - 1) // 2

    def crossing_times(order):
        left, right = order[:-1], order[1:]
        inverted = u1[left] > u1[right]
        gap0 = u0[left] - u0[right]
        gap1 = u1[left] - u1[right]
        denom = jnp.where(inverted, gap0 - gap1, -1.0)
        s = jnp.clip(gap0 / denom, 0.0, 1.0)
        return inverted, jnp.where(inverted, s, jnp.inf).astype(dtype)

    def cond(carry):
        i, order, *_ = carry
        inverted, _ = crossing_times(order)
        return (i < max_swaps) & jnp.any(inverted)

    def body(carry):
        i, order, letters, length, dropped, crossings, degenerate = carry
        _, s = crossing_times(order)
        p = jnp.argmin(s)
        t = s[p]
        left, right = order[p], order[p + 1]
        wl = w0[left] + t * (w1[left] - w0[left])
        wr = w0[right] + t * (w1[right] - w0[right])
        gen = (p + 1).astype(jnp.int32)
        letter = jnp.where(wl > wr, gen, -gen)
        letters, length, drop = push_letter(letters, length, letter)
        order = order.at[p].set(right).at[p + 1].set(left)
        return (
            i + 1,
            order,
            letters,
            length,
            dropped + drop.astype(jnp.int32),
            crossings + 1,
            degenerate + (wl == wr).astype(jnp.int32),
        )

    carry = (
        jnp.zeros((), jnp.int32),
        state.order,
        state.letters,
        state.length,
        jnp.zeros((), jnp.int32),
        state.n_crossings,
        state.n_degenerate,
    )
    _, order, letters, length, dropped, crossings, degenerate = jax.lax.while_loop(
        cond, body, carry
    )
    return state.replace(
        u=u1,
        w=w1,
        order=order,
        letters=letters,
        length=length,
        overflow=state.overflow | (dropped > 0),
        n_dropped=state.n_dropped + dropped,
        n_crossings=crossings,
        n_degenerate=degenerate,
    )


def scan_braid(
    points: jax.Array,
    *,
    direction: Sequence[float] = (0.0, 0.0, 1.0),
    capacity: int = 64,
    angle: float = 0.0,
) -> BraidState:
    """Braid word of N strands whose reference points over T steps are ``points`` (T, N, 3).

    Returns the final ``BraidState``: ``letters`` (capacity,) int32 signed 1-based generators
    padded with 0, ``length`` = |Br|, ``overflow``, and ``permutation`` (the final strand order).
    """
    chex.assert_rank(points, 3)
    if points.shape[0] < 1:
        raise ValueError("points needs at least one time step (T >= 1)")
    state = braid_init(points[0], direction=direction, capacity=capacity, angle=angle)

    def step(s, p):
        return braid_update(s, p), None

    state, _ = jax.lax.scan(step, state, points[1:])
    return state


def word(state: BraidState) -> list[int]:
    """The simplified word as a Python list of signed 1-based generators (host side)."""
    letters = np.asarray(state.letters)
    return [int(x) for x in letters[: int(state.length)]]
