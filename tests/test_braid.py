"""Braid scanner (Algorithm 1) against constructed motions and the exact Garside reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tamarl_jax import topology as T
from tamarl_jax.topology.braid_reference import braid_equal, exponent_sum, is_trivial, permutation

SETTINGS = settings(max_examples=20, deadline=None, derandomize=True, database=None)
scan = jax.jit(T.scan_braid, static_argnames=("direction", "capacity"))


def circling(half_turns: float, steps_per_half: int = 20, ccw: bool = True):
    """Two tips on a unit circle, diametrically opposite, rotating by half_turns * pi."""
    t = np.linspace(0.0, np.pi * half_turns, int(steps_per_half * half_turns) + 1)
    t = t if ccw else -t
    p = np.zeros((len(t), 2, 3))
    p[:, 0, 0], p[:, 0, 1] = np.cos(t), np.sin(t)
    p[:, 1, 0], p[:, 1, 1] = -np.cos(t), -np.sin(t)
    return p


def run(points, **kw):
    return scan(jnp.asarray(points, jnp.float32), **kw)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_two_tips_circling_k_times(k):
    """k full turns counter-clockwise seen from +z: 2k crossings, the left strand passing
    below (smaller y) each time, so the word is sigma_1^{-2k}; clockwise gives sigma_1^{+2k}."""
    s = run(circling(2 * k))
    assert T.word(s) == [-1] * (2 * k) and int(s.length) == 2 * k
    assert int(s.n_crossings) == 2 * k and not bool(s.overflow)
    assert T.word(run(circling(2 * k, ccw=False))) == [1] * (2 * k)


def test_circling_then_back_is_trivial():
    there = circling(4)
    s = run(np.concatenate([there, there[::-1][1:]]))
    assert T.word(s) == [] and int(s.length) == 0 and int(s.n_crossings) == 8
    np.testing.assert_array_equal(np.asarray(s.permutation), [1, 0])


def test_three_strands_simultaneous_swaps_in_one_step():
    """Three linear motions in ONE step with crossing times 1/3 (0,1), 4/11 (0,2), 2/5 (1,2):
    applied in time order as adjacent transpositions, sigma_1 sigma_2 sigma_1 with signs from
    the y coordinates; a finely resampled copy of the same straight-line motion agrees."""
    p0 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [1.0, -0.5, 0.0]])
    p1 = np.array([[2.0, 1.0, 0.0], [0.0, 0.5, 0.0], [-1.5, -0.5, 0.0]])
    s = run(np.stack([p0, p1]))
    w = T.word(s)
    assert [abs(x) for x in w] == [1, 2, 1] and int(s.n_crossings) == 3
    y = lambda i, t: p0[i, 1] + t * (p1[i, 1] - p0[i, 1])
    left_on_top = [y(0, 1 / 3) > y(1, 1 / 3), y(0, 4 / 11) > y(2, 4 / 11), y(1, 0.4) > y(2, 0.4)]
    assert [x > 0 for x in w] == left_on_top
    assert w == [-1, 2, 1]
    fine = np.linspace(0.0, 1.0, 200)[:, None, None] * (p1 - p0)[None] + p0[None]
    assert T.word(run(fine)) == w
    np.testing.assert_array_equal(np.asarray(s.permutation), [2, 1, 0])


def random_polyline_motion(seed, n_strands, n_knots):
    rng = np.random.default_rng(seed)
    knots = rng.uniform(-1.0, 1.0, size=(n_knots, n_strands, 3))
    return knots


def subdivide(knots, k):
    out = [knots[i] * (1 - s) + knots[i + 1] * s for i in range(len(knots) - 1) for s in np.arange(k) / k]
    out.append(knots[-1])
    return np.array(out)


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(2, 5))
def test_coarse_steps_equal_fine_steps_of_the_same_motion(seed, n):
    """A piecewise-linear motion scanned at its knots (many swaps per step) and at 25 substeps
    per segment (about one swap per step) gives the same braid, exactly as words."""
    knots = random_polyline_motion(seed, n, 6)
    coarse = run(knots, capacity=128)
    fine = run(subdivide(knots, 25), capacity=128)
    assert braid_equal(T.word(coarse), T.word(fine), n)
    assert T.word(coarse) == T.word(fine)
    np.testing.assert_array_equal(np.asarray(coarse.permutation), np.asarray(fine.permutation))


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(2, 5))
def test_permutation_and_order_match_the_word(seed, n):
    """The final strand order is the initial order permuted by the word's permutation."""
    knots = random_polyline_motion(seed, n, 8)
    s = run(knots, capacity=128)
    order0 = np.argsort(knots[0, :, 0], kind="stable")
    perm = permutation(T.word(s), n)
    final = np.asarray(s.permutation)
    for p in range(n):
        assert final[perm[p]] == order0[p]
    np.testing.assert_array_equal(final, np.argsort(knots[-1, :, 0], kind="stable"))


letters = st.lists(st.integers(-4, 4).filter(lambda x: x != 0), max_size=40)


@SETTINGS
@given(raw=letters)
def test_incremental_simplification_preserves_the_braid(raw):
    """push_letter gives a word equal in B_5 to the raw word, never longer, with the same
    exponent sum, and reduced: no letter cancels against another across commuting letters."""
    buf, length = jnp.zeros((64,), jnp.int32), jnp.zeros((), jnp.int32)
    push = jax.jit(T.push_letter)
    for x in raw:
        buf, length, dropped = push(buf, length, jnp.int32(x))
        assert not bool(dropped)
    w = [int(v) for v in np.asarray(buf)[: int(length)]]
    assert all(v != 0 for v in w) and np.all(np.asarray(buf)[int(length):] == 0)
    assert braid_equal(w, raw, 5) and len(w) <= len(raw)
    assert exponent_sum(w) == exponent_sum(raw)
    for i in range(len(w)):
        for j in range(i + 1, len(w)):
            if abs(abs(w[j]) - abs(w[i])) <= 1:
                assert w[j] != -w[i]
                break


def test_simplification_is_not_a_normal_form():
    """sigma_1 sigma_2 sigma_1 sigma_2^-1 equals sigma_2 sigma_1 in B_3 but stays length 4:
    |Br| is a heuristic, the Garside reference decides equality."""
    buf, length = jnp.zeros((8,), jnp.int32), jnp.zeros((), jnp.int32)
    for x in (1, 2, 1, -2):
        buf, length, _ = T.push_letter(buf, length, jnp.int32(x))
    assert int(length) == 4 and braid_equal([1, 2, 1, -2], [2, 1], 3)
    buf, length = jnp.zeros((8,), jnp.int32), jnp.zeros((), jnp.int32)
    for x in (1, 3, 2, -2, -1, -3):
        buf, length, _ = T.push_letter(buf, length, jnp.int32(x))
    assert int(length) == 0 and is_trivial([1, 3, 2, -2, -1, -3], 4)


def test_overflow_is_flagged_and_counted():
    s = run(circling(8), capacity=3)
    assert bool(s.overflow) and int(s.length) == 3 and int(s.n_dropped) == 5
    assert int(s.n_crossings) == 8
    ok = run(circling(8), capacity=8)
    assert not bool(ok.overflow) and int(ok.n_dropped) == 0


def test_coincident_points_do_not_crash():
    p = np.zeros((6, 3, 3))
    p[3:, 0, 0] = 1.0
    s = run(p)
    assert int(s.n_crossings) >= 0 and np.all(np.isfinite(np.asarray(s.u)))
    assert sorted(np.asarray(s.permutation).tolist()) == [0, 1, 2]
    collide = np.zeros((2, 2, 3))
    collide[0, 0, 0], collide[0, 1, 0] = -1.0, 1.0
    collide[1, 0, 0], collide[1, 1, 0] = 1.0, -1.0
    c = run(collide)
    assert int(c.n_degenerate) == 1 and T.word(c) == [-1]


def test_step_by_step_equals_scan_and_vmap():
    pts = jnp.asarray(random_polyline_motion(3, 4, 10), jnp.float32)
    s = T.braid_init(pts[0])
    update = jax.jit(T.braid_update)
    for p in pts[1:]:
        s = update(s, p)
    ref = run(pts)
    assert T.word(s) == T.word(ref)
    batch = jnp.stack([pts, pts[::-1]])
    vs = jax.jit(jax.vmap(T.scan_braid))(batch)
    assert [int(x) for x in np.asarray(vs.letters[0])[: int(vs.length[0])]] == T.word(ref)
    assert [int(x) for x in np.asarray(vs.letters[1])[: int(vs.length[1])]] == T.word(run(pts[::-1]))


def test_projection_direction():
    """Scanning along d = x sees the plane (y, z); relabelling the axes of a vertical scan gives
    the same word."""
    pts = random_polyline_motion(9, 3, 8)
    relabelled = pts[..., [2, 0, 1]]
    assert T.word(run(relabelled, direction=(1.0, 0.0, 0.0))) == T.word(run(pts))
    with pytest.raises(ValueError, match="direction"):
        T.braid_init(jnp.zeros((2, 3)), direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="capacity"):
        T.braid_init(jnp.zeros((2, 3)), capacity=0)


@settings(max_examples=8, deadline=None, derandomize=True, database=None)  # each angle compiles anew
@given(seed=st.integers(0, 10_000), n=st.integers(2, 5), angle=st.floats(0.0, 3.0))
def test_ordering_angle_is_a_rotation_of_the_points(seed, n, angle):
    """Scanning with the in-plane axes turned by ``angle`` equals scanning the points turned by
    -angle about the vertical with the default axes."""
    knots = subdivide(random_polyline_motion(seed, n, 6), 5)
    c, s = np.cos(angle), np.sin(angle)
    turned = knots.copy()
    turned[..., 0], turned[..., 1] = c * knots[..., 0] + s * knots[..., 1], -s * knots[..., 0] + c * knots[..., 1]
    a = T.scan_braid(jnp.asarray(knots), capacity=128, angle=float(angle))
    b = T.scan_braid(jnp.asarray(turned), capacity=128)
    assert T.word(a) == T.word(b)


def test_generic_angle_separates_mount_grids():
    """Mounts on a grid tie along x (an idle arm's sway swaps them and emits letters); the
    generic angle keeps every pair of mounts apart along e1 by at least a quarter of the spacing,
    and the environment's braid scanner uses it."""
    from tamarl_jax.envs import make_env
    from tamarl_jax.envs.config import load
    from tamarl_jax.envs.layout import mount_positions

    for name in ("simple", "medium", "complex"):
        cfg = load(name)
        m = mount_positions(cfg)
        assert np.min(np.diff(np.sort(m[:, 0]))) == 0.0  # ties on the x axis
        e1, _ = T.projection_axes((0.0, 0.0, 1.0), T.generic_angle(m))
        gap = np.min(np.diff(np.sort(m @ np.asarray(e1))))
        assert gap >= 0.25 * cfg.mount_spacing, (name, gap)
    env = make_env("simple")
    assert env.braid_angle == T.generic_angle(mount_positions(env.cfg))
    e1, _ = T.projection_axes((0.0, 0.0, 1.0), env.braid_angle)
    braid = env.reset(jax.random.PRNGKey(0)).pipeline_state.braid
    np.testing.assert_allclose(np.asarray(braid.e1), np.asarray(e1), atol=1e-6)
