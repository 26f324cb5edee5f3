"""Tests for the exact braid-group word problem reference (Garside left normal form)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tamarl_jax.topology.braid_reference import (
    braid_equal,
    exponent_sum,
    finishing_set,
    is_trivial,
    left_normal_form,
    permutation,
    simple_to_word,
    starting_set,
)

PROPERTY = settings(max_examples=60, derandomize=True, deadline=None, database=None)


def inverse(word):
    return [-letter for letter in reversed(word)]


def delta_word(n):
    return [i for top in range(n - 1, 0, -1) for i in range(1, top + 1)]


def delta_power_word(n, k):
    return (delta_word(n) if k >= 0 else inverse(delta_word(n))) * abs(k)


def normal_form_word(k, factors, n):
    return delta_power_word(n, k) + [i for f in factors for i in simple_to_word(f)]


def inversions(perm):
    return sum(perm[a] > perm[b] for a, b in itertools.combinations(range(len(perm)), 2))


def free_reduce(word):
    out = []
    for letter in word:
        if out and out[-1] == -letter:
            out.pop()
        else:
            out.append(letter)
    return tuple(out)


def artin_action(word, n):
    """Images of the free generators x_1..x_n under Artin's faithful action of B_n on F_n."""
    images = [(j,) for j in range(1, n + 1)]
    for letter in word:
        i = abs(letter)
        if letter > 0:
            rule = {i: (i, i + 1, -i), i + 1: (i,)}
        else:
            rule = {i: (i + 1,), i + 1: (-(i + 1), i, i + 1)}

        def substitute(x):
            image = rule.get(abs(x), (abs(x),))
            return image if x > 0 else inverse(image)

        images = [free_reduce([y for x in img for y in substitute(x)]) for img in images]
    return tuple(images)


def partition(groups):
    return sorted(sorted(g) for g in groups.values())


@st.composite
def braid_words(draw, n, max_size=12):
    letters = st.integers(1, n - 1).flatmap(lambda i: st.sampled_from((i, -i)))
    return draw(st.lists(letters, max_size=max_size))


@st.composite
def words_with_n(draw, min_n=2, max_n=6, max_size=12):
    n = draw(st.integers(min_n, max_n))
    return n, draw(braid_words(n, max_size))


def relation_move(word, n, kind, position, i, j, sign):
    """Apply a defining-relation move of B_n to ``word`` (a no-op where it does not apply)."""
    word = list(word)
    position %= len(word) + 1
    i = 1 + (i % (n - 1))
    if kind == "free":
        relator = [sign * i, -sign * i]
    elif kind == "commute_insert":
        far = [g for g in range(1, n) if abs(g - i) >= 2]
        if not far:
            return word
        g = far[j % len(far)]
        relator = [sign * i, g, -sign * i, -g]
    elif kind == "braid_insert":
        if n < 3:
            return word
        g = i + 1 if i + 1 < n else i - 1
        relator = [i, g, i, -g, -i, -g]
        relator = relator if sign > 0 else inverse(relator)
    elif kind == "commute_swap":
        pair = word[position : position + 2]
        if len(pair) == 2 and abs(abs(pair[0]) - abs(pair[1])) >= 2:
            word[position : position + 2] = pair[::-1]
        return word
    elif kind == "braid_swap":
        a, b, c = (word[position : position + 3] + [0, 0, 0])[:3]
        if a == c and a * b > 0 and abs(abs(a) - abs(b)) == 1:
            word[position : position + 3] = [b, a, b]
        return word
    else:
        raise AssertionError(kind)
    return word[:position] + relator + word[position:]


moves = st.tuples(
    st.sampled_from(["free", "commute_insert", "braid_insert", "commute_swap", "braid_swap"]),
    st.integers(0, 64),
    st.integers(0, 8),
    st.integers(0, 8),
    st.sampled_from((1, -1)),
)


# --- defining relations and known (non-)equalities -------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_generator_times_inverse_is_trivial(n):
    for i in range(1, n):
        assert is_trivial([i, -i], n)
        assert is_trivial([-i, i], n)
        assert not is_trivial([i], n)
        assert not is_trivial([-i], n)


def test_far_commutation():
    assert braid_equal([1, 3], [3, 1], 4)
    assert braid_equal([-1, 3], [3, -1], 4)
    assert braid_equal([1, -4, 2], [-4, 1, 2], 5)


def test_braid_relation():
    assert braid_equal([1, 2, 1], [2, 1, 2], 3)
    assert braid_equal([-1, -2, -1], [-2, -1, -2], 3)
    assert braid_equal([2, 3, 2], [3, 2, 3], 5)


def test_equality_invisible_to_free_reduction_and_commutation():
    assert braid_equal([1, 2, 1, -2], [2, 1], 3)


def test_non_equalities():
    assert not braid_equal([1], [-1], 3)
    assert not is_trivial([1, 1], 2)
    assert not braid_equal([1, 2], [2, 1], 3)
    assert not is_trivial([1, 1, 2, 2, -1, -1, -2, -2], 3)
    assert not braid_equal([1, 2, 1], [1, 2, 2], 3)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_delta_squared_is_central_and_nontrivial(n):
    d2 = delta_power_word(n, 2)
    assert not is_trivial(d2, n)
    assert left_normal_form(d2, n) == (2, ())
    for i in range(1, n):
        assert braid_equal(d2 + [i], [i] + d2, n)
        assert braid_equal(d2 + [-i], [-i] + d2, n)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_delta_conjugation_is_tau(n):
    d = delta_word(n)
    for i in range(1, n):
        assert braid_equal(d + [i], [n - i] + d, n)
        if i != n - i:
            assert not braid_equal(d + [i], [i] + d, n)


def test_normal_form_of_half_twist():
    assert left_normal_form([1, 2, 1], 3) == (1, ())
    assert left_normal_form([2, 1, 2], 3) == (1, ())
    assert left_normal_form([1, 2, 3, 1, 2, 1], 4) == (1, ())
    assert left_normal_form([-1, -2, -1], 3) == (-1, ())
    assert left_normal_form([1], 2) == (1, ())
    assert left_normal_form([], 5) == (0, ())


def test_normal_form_examples():
    assert left_normal_form([1], 3) == (0, ((1, 0, 2),))
    assert left_normal_form([-1], 3) == (-1, (permutation([1, 2], 3),))
    assert left_normal_form([-1], 3) == (-1, ((2, 0, 1),))
    k, factors = left_normal_form([1, 1], 3)
    assert (k, factors) == (0, ((1, 0, 2), (1, 0, 2)))


def test_trivial_group_b1():
    assert left_normal_form([], 1) == (0, ())
    assert left_normal_form([0, 0], 1) == (0, ())
    assert is_trivial([], 1)
    assert permutation([], 1) == (0,)


# --- conventions ----------------------------------------------------------------------


def test_permutation_convention():
    assert permutation([1], 3) == (1, 0, 2)
    assert permutation([-2], 3) == (0, 2, 1)
    assert permutation([1, 2], 3) == (2, 0, 1)
    assert permutation([2, 1], 3) == (1, 2, 0)
    assert permutation(delta_word(5), 5) == (4, 3, 2, 1, 0)


@pytest.mark.parametrize("n", [3, 4])
def test_starting_and_finishing_sets_match_first_and_last_letters(n):
    """Brute force: S(A) / F(A) are the first / last letters of the positive words of A."""
    first, last = {}, {}
    for length in range(n * (n - 1) // 2 + 1):
        for word in itertools.product(range(1, n), repeat=length):
            perm = permutation(word, n)
            if inversions(perm) != length:
                continue
            first.setdefault(perm, set())
            last.setdefault(perm, set())
            if word:
                first[perm].add(word[0])
                last[perm].add(word[-1])
    assert len(first) == len(list(itertools.permutations(range(n))))
    for perm in first:
        assert starting_set(perm) == first[perm]
        assert finishing_set(perm) == last[perm]
        word = simple_to_word(perm)
        assert len(word) == inversions(perm) and permutation(word, n) == perm
        expected = {tuple(range(n)): (0, ()), tuple(range(n - 1, -1, -1)): (1, ())}
        assert left_normal_form(word, n) == expected.get(perm, (0, (perm,)))


def test_asymmetric_sets_pin_the_convention():
    perm = permutation([1, 2], 3)
    assert starting_set(perm) == {1}
    assert finishing_set(perm) == {2}


# --- properties -----------------------------------------------------------------------


def assert_is_normal_form(k, factors, n):
    identity, delta = tuple(range(n)), tuple(range(n - 1, -1, -1))
    for f in factors:
        assert sorted(f) == list(identity)
        assert f not in (identity, delta)
    for a, b in zip(factors, factors[1:]):
        assert starting_set(b) <= finishing_set(a)


@PROPERTY
@given(words_with_n())
def test_word_times_inverse_is_trivial(case):
    n, word = case
    assert is_trivial(word + inverse(word), n)
    assert is_trivial(inverse(word) + word, n)


@PROPERTY
@given(words_with_n(max_size=16), st.lists(moves, min_size=1, max_size=6))
def test_relation_moves_preserve_invariants(case, move_list):
    n, word = case
    moved = word
    for move in move_list:
        moved = relation_move(moved, n, *move)
    assert left_normal_form(moved, n) == left_normal_form(word, n)
    assert braid_equal(moved, word, n)
    assert exponent_sum(moved) == exponent_sum(word)
    assert permutation(moved, n) == permutation(word, n)


@PROPERTY
@given(words_with_n(max_size=20))
def test_normal_form_is_canonical(case):
    n, word = case
    k, factors = left_normal_form(word, n)
    assert_is_normal_form(k, factors, n)
    rebuilt = normal_form_word(k, factors, n)
    assert left_normal_form(rebuilt, n) == (k, factors)
    assert exponent_sum(rebuilt) == exponent_sum(word)
    assert permutation(rebuilt, n) == permutation(word, n)


@PROPERTY
@given(words_with_n(max_size=10), st.data())
def test_permutation_is_a_homomorphism(case, data):
    n, u = case
    v = data.draw(braid_words(n, 10))
    pu, pv, puv = permutation(u, n), permutation(v, n), permutation(u + v, n)
    assert puv == tuple(pv[pu[p]] for p in range(n))
    assert exponent_sum(u + v) == exponent_sum(u) + exponent_sum(v)


@PROPERTY
@given(words_with_n(max_size=10), st.data())
def test_normal_form_respects_products(case, data):
    n, u = case
    v = data.draw(braid_words(n, 10))
    ku, fu = left_normal_form(u, n)
    kv, fv = left_normal_form(v, n)
    product = normal_form_word(ku, fu, n) + normal_form_word(kv, fv, n)
    assert braid_equal(product, u + v, n)


@pytest.mark.parametrize(("n", "max_length"), [(3, 7), (4, 5)])
def test_agrees_with_faithful_artin_action(n, max_length):
    """Exhaustive: equal normal forms iff equal automorphisms of the free group F_n."""
    letters = [s * i for i in range(1, n) for s in (1, -1)]
    by_form, by_action = {}, {}
    for length in range(max_length + 1):
        for word in itertools.product(letters, repeat=length):
            by_form.setdefault(left_normal_form(word, n), []).append(word)
            by_action.setdefault(artin_action(word, n), []).append(word)
    assert partition(by_form) == partition(by_action)
    assert len(by_form) < sum(len(g) for g in by_form.values())


# --- input handling -------------------------------------------------------------------


def test_zeros_are_ignored():
    word = [1, 2, -1, 2]
    padded = [0, 1, 0, 0, 2, -1, 0, 2, 0, 0]
    assert left_normal_form(padded, 3) == left_normal_form(word, 3)
    assert permutation(padded, 3) == permutation(word, 3)
    assert exponent_sum(padded) == exponent_sum(word) == 2
    assert is_trivial([0, 0, 0], 4)


def test_accepts_numpy_arrays():
    word = np.array([1, 2, 1, -2, 0, 0], dtype=np.int32)
    assert braid_equal(word, [2, 1], 3)
    assert permutation(word, 3) == permutation([2, 1], 3)
    assert exponent_sum(word) == 2


@pytest.mark.parametrize("bad", [3, -3, 7])
def test_out_of_range_letter_raises(bad):
    for fn in (lambda w: left_normal_form(w, 3), lambda w: permutation(w, 3)):
        with pytest.raises(ValueError, match=rf"{bad}.*1\.\.2"):
            fn([1, bad])
    with pytest.raises(ValueError, match=r"1\.\.2"):
        braid_equal([1], [bad], 3)


def test_b1_rejects_every_letter():
    with pytest.raises(ValueError, match=r"1\.\.0"):
        left_normal_form([1], 1)


@pytest.mark.parametrize("n", [0, -2])
def test_invalid_braid_index_raises(n):
    with pytest.raises(ValueError, match="n must be >= 1"):
        left_normal_form([], n)


def test_simple_to_word_rejects_non_permutations():
    with pytest.raises(ValueError):
        simple_to_word((0, 0, 1))
