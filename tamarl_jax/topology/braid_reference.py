"""Exact word problem in the Artin braid group B_n via the Garside left normal form.

This is a plain-Python reference, meant for tests and never for jitted code. It
decides whether two braid words represent the same element of B_n by computing
the left-weighted (Garside / Elrifai-Morton / Thurston) normal form

    beta = Delta^k * A_1 * ... * A_r,

where Delta is the positive half twist, every A_j is a simple element (positive
permutation braid) other than the identity and Delta, and every pair
(A_j, A_{j+1}) is left-weighted: S(A_{j+1}) is a subset of F(A_j). The normal
form is unique, so two words are equal in B_n iff their normal forms coincide.

Conventions
-----------
* A word is a sequence of ints: ``+i`` is sigma_i, ``-i`` is sigma_i^{-1},
  with ``1 <= i <= n-1``. Zeros are padding and are ignored. Words are read
  left to right: the word ``(a, b)`` is the product sigma_a * sigma_b, i.e.
  sigma_a is performed first.
* Strand positions are ``0 .. n-1``; sigma_i crosses the strands at positions
  ``i-1`` and ``i`` (the generator index stays 1-based).
* A permutation ``perm`` (a tuple of length n) means: the strand that starts at
  position ``p`` ends at position ``perm[p]``. Hence the permutation of a
  product ``u * v`` is ``p -> perm(v)[perm(u)[p]]``. A simple element is stored
  as its permutation; two strands cross in it iff the permutation inverts
  their order, and every crossing is positive.
* Starting set S(A) = {i : A = sigma_i * B, B positive}: the strands starting
  at positions ``i-1``, ``i`` cross, i.e. the descents of ``perm``
  (``perm[i-1] > perm[i]``). Finishing set F(A) = {i : A = B * sigma_i}: the
  strands ending at positions ``i-1``, ``i`` cross, i.e. the descents of the
  inverse permutation. (Under the opposite convention, perm mapping end
  position to start position, the two descriptions swap.)
* Delta is the permutation ``p -> n-1-p``; the Garside automorphism
  tau(x) = Delta^{-1} x Delta maps sigma_i to sigma_{n-i} and is an
  involution, acting on permutations by ``p -> n-1-perm[n-1-p]``.

Reference: D. B. A. Epstein et al., "Word Processing in Groups", ch. 9;
E. A. Elrifai and H. R. Morton, "Algorithms for positive braids" (1994).
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Sequence

Perm = tuple[int, ...]

__all__ = [
    "braid_equal",
    "exponent_sum",
    "finishing_set",
    "is_trivial",
    "left_normal_form",
    "permutation",
    "simple_to_word",
    "starting_set",
]


def _check_n(n: int) -> int:
    n = operator.index(n)
    if n < 1:
        raise ValueError(f"braid index n must be >= 1, got {n}")
    return n


def _letters(word: Iterable[int], n: int | None = None) -> list[int]:
    """Nonzero letters of ``word`` as Python ints, validated against B_n when n is given."""
    letters = []
    for raw in word:
        letter = operator.index(raw)
        if letter == 0:
            continue
        if n is not None and abs(letter) >= n:
            raise ValueError(
                f"braid letter {letter} is out of range for B_{n}: generator "
                f"indices must satisfy 1 <= |letter| <= n-1, i.e. lie in 1..{n - 1}"
            )
        letters.append(letter)
    return letters


def _swap_values(perm: Perm, i: int) -> Perm:
    """Permutation of ``perm * sigma_i`` (positions ``i-1`` and ``i`` swapped afterwards)."""
    return tuple(i if v == i - 1 else i - 1 if v == i else v for v in perm)


def _swap_entries(perm: Perm, i: int) -> Perm:
    """Permutation of ``sigma_i * perm`` (positions ``i-1`` and ``i`` swapped beforehand)."""
    out = list(perm)
    out[i - 1], out[i] = out[i], out[i - 1]
    return tuple(out)


def _inverse(perm: Perm) -> Perm:
    inv = [0] * len(perm)
    for p, q in enumerate(perm):
        inv[q] = p
    return tuple(inv)


def _tau(perm: Perm) -> Perm:
    """Garside automorphism Delta^{-1} A Delta (= Delta A Delta^{-1}) of a simple element."""
    last = len(perm) - 1
    return tuple(last - perm[last - p] for p in range(len(perm)))


def _delta(n: int) -> Perm:
    return tuple(range(n - 1, -1, -1))


def starting_set(perm: Sequence[int]) -> frozenset[int]:
    """S(A) = {i : A = sigma_i * B with B positive}: the descents of ``perm``."""
    return frozenset(i for i in range(1, len(perm)) if perm[i - 1] > perm[i])


def finishing_set(perm: Sequence[int]) -> frozenset[int]:
    """F(A) = {i : A = B * sigma_i with B positive}: the descents of ``perm``'s inverse."""
    return starting_set(_inverse(tuple(perm)))


def simple_to_word(perm: Sequence[int]) -> list[int]:
    """A positive word (length = number of inversions) for the permutation braid of ``perm``."""
    current = tuple(operator.index(v) for v in perm)
    if sorted(current) != list(range(len(current))):
        raise ValueError(f"not a permutation of 0..{len(current) - 1}: {tuple(perm)}")
    word = []
    while starts := starting_set(current):
        i = min(starts)
        word.append(i)
        current = _swap_entries(current, i)
    return word


def permutation(word: Iterable[int], n: int) -> Perm:
    """Image of the braid in S_n: the strand starting at position p ends at position perm[p]."""
    n = _check_n(n)
    position = list(range(n))
    for letter in _letters(word, n):
        i = abs(letter)
        position = [i if q == i - 1 else i - 1 if q == i else q for q in position]
    return tuple(position)


def exponent_sum(word: Iterable[int]) -> int:
    """Number of positive letters minus number of negative letters (zeros ignored)."""
    return sum(1 if letter > 0 else -1 for letter in _letters(word))


def _left_weight(a: Perm, b: Perm) -> tuple[Perm, Perm]:
    """Rewrite the product of simples ``a * b`` as a left-weighted pair with the same product."""
    while moves := starting_set(b) - finishing_set(a):
        i = min(moves)
        a, b = _swap_values(a, i), _swap_entries(b, i)
    return a, b


def _simple_factors(letters: list[int], n: int) -> tuple[int, list[Perm]]:
    """Write the braid as Delta^k * X_1 * ... * X_m with simple X_j (not yet normalised).

    sigma_i^{-1} = Delta^{-1} * (Delta sigma_i^{-1}); each Delta^{-1} is moved to
    the front, applying tau to every simple it passes.
    """
    identity = tuple(range(n))
    delta = _delta(n)
    factors: list[Perm] = []
    negatives_to_the_right = 0
    for letter in reversed(letters):
        i = abs(letter)
        simple = _swap_values(identity, i) if letter > 0 else _swap_values(delta, i)
        if negatives_to_the_right % 2:
            simple = _tau(simple)
        factors.append(simple)
        if letter < 0:
            negatives_to_the_right += 1
    factors.reverse()
    return -negatives_to_the_right, factors


def left_normal_form(word: Iterable[int], n: int) -> tuple[int, tuple[Perm, ...]]:
    """Garside left normal form (k, (A_1, ..., A_r)) of the braid Delta^k A_1 ... A_r.

    The simple factors are permutation tuples (see the module docstring); none
    is the identity or Delta, and S(A_{j+1}) is a subset of F(A_j).
    """
    n = _check_n(n)
    k, factors = _simple_factors(_letters(word, n), n)
    normal: list[Perm] = []
    for factor in factors:
        normal.append(factor)
        for j in range(len(normal) - 1, 0, -1):
            left, right = _left_weight(normal[j - 1], normal[j])
            if (left, right) == (normal[j - 1], normal[j]):
                break
            normal[j - 1], normal[j] = left, right
    delta, identity = _delta(n), tuple(range(n))
    while normal and normal[0] == delta and n > 1:
        normal.pop(0)
        k += 1
    while normal and normal[-1] == identity:
        normal.pop()
    return k, tuple(normal)


def braid_equal(w1: Iterable[int], w2: Iterable[int], n: int) -> bool:
    """Whether the words w1 and w2 represent the same element of B_n."""
    return left_normal_form(w1, n) == left_normal_form(w2, n)


def is_trivial(word: Iterable[int], n: int) -> bool:
    """Whether ``word`` represents the identity of B_n."""
    return left_normal_form(word, n) == (0, ())
