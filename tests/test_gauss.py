"""Linking number and writhe against known invariants and reference values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from tamarl_jax import topology as T
from tests.curves import coiled_arm, crossing_arm, hanging_arm, hopf, refine, ring, torus_link, whitehead

f32 = lambda x: jnp.asarray(x, jnp.float32)
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, database=None)


def random_curve(seed, n=7, scale=1.0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=(n, 3)) * scale, axis=0)


def rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("n", [8, 64])
def test_hopf_link_is_plus_one_even_coarse(n):
    a, b = hopf(n)  # float32 round-off, measured at most 2.4e-7 (n = 8)
    assert abs(float(T.linking_number(f32(a), f32(b), closed=True)) - 1.0) < 1e-6
    b_rev = b[::-1]
    assert abs(float(T.linking_number(f32(a), f32(b_rev), closed=True)) + 1.0) < 1e-6


def test_unlinked_rings_give_zero():
    a = ring(16)
    b = ring(16, center=(3.0, 0.0, 0.0), plane="xz")
    assert abs(float(T.linking_number(f32(a), f32(b), closed=True))) < 1e-7  # measured 1.4e-8


@pytest.mark.parametrize("k", [1, 2, 3])
def test_torus_links_t2_2k(k):
    a, b = torus_link(k)
    assert abs(abs(float(T.linking_number(f32(a), f32(b), closed=True))) - k) < 5e-7  # measured at most 1.2e-7


def test_whitehead_link_zero():
    a, b = whitehead()
    assert abs(float(T.linking_number(f32(a), f32(b), closed=True))) < 5e-8  # measured 1.1e-8


def test_planar_curves_have_zero_writhe():
    """A planar spiral (also tilted out of the xy-plane) and a self-crossing planar random walk
    (exactly in z = 0, where crossing segments are coplanar) have writhe 0."""
    t = np.linspace(0.0, 6 * np.pi, 40)
    spiral = np.stack([(1 + t) * np.cos(t), (1 + t) * np.sin(t), np.zeros_like(t)], -1)
    walk = np.concatenate([np.random.default_rng(3).normal(size=(12, 2)), np.zeros((12, 1))], -1)
    for c in (spiral, spiral @ rotation(4).T, walk):  # float32 round-off: at most 1.8e-8 measured
        assert abs(float(T.writhe(f32(c)))) < 1e-7
        assert abs(float(T.writhe(f32(c), method="midpoint"))) < 1e-7
    ellipse = ring(24) * np.array([2.0, 0.5, 0.0])
    for c in (walk, ellipse @ rotation(5).T):  # at most 3.1e-9 measured
        assert abs(float(T.writhe(f32(c), closed=True))) < 2e-8


def test_writhe_of_closed_ring_and_straight_line_is_zero():
    assert abs(float(T.writhe(f32(ring(32)), closed=True))) < 1e-7  # both exactly 0 as measured
    assert abs(float(T.writhe(f32(hanging_arm((0.0, 0.0)))))) < 1e-7


def _elastica(fn, *curves):
    """PyElastica's numba Klenin-Langowski sum (an independent implementation of the same
    polyline integrals) on (n, 3) curves, float64."""
    from elastica.rod import knot_theory as kt

    args = [np.ascontiguousarray(np.asarray(c, np.float64).T[None]) for c in curves]
    return float(getattr(kt, fn)(*args)[0])


def _closed(c):
    return np.concatenate([c, c[:1]])


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_lk_and_wr_equal_pyelastica_on_random_open_and_closed_curves(seed):
    """Absolute values, not only signs: Lk of two random polylines and Wr of each, open and
    closed (closed = the first node appended), against PyElastica's _compute_link /
    _compute_writhe in float64."""
    rng = np.random.default_rng(seed)
    a = np.cumsum(rng.normal(size=(9, 3)), axis=0)
    b = np.cumsum(rng.normal(size=(7, 3)), axis=0) + rng.normal(size=3)
    with jax.enable_x64(True):
        for closed in (False, True):
            ca, cb = (_closed(a), _closed(b)) if closed else (a, b)
            lk = float(T.linking_number(jnp.asarray(a), jnp.asarray(b), closed=closed))
            # float64 round-off: at most 3.0e-15 over these 6 seeds (2-core AMD EPYC, JAX 0.10.2)
            assert abs(lk - _elastica("_compute_link", ca, cb)) < 1.5e-14
            for c, cc in ((a, ca), (b, cb)):
                wr = float(T.writhe(jnp.asarray(c), closed=closed))
                assert abs(wr - _elastica("_compute_writhe", cc)) < 1.5e-14
    if seed == 0:  # the float32 path agrees with the float64 reference too (measured 3.0e-8)
        assert abs(float(T.writhe(f32(a))) - _elastica("_compute_writhe", a)) < 1.5e-7


def _torus_curve(t, a):
    """(1, 3) torus curve ((1 + a cos 3t) cos t, (1 + a cos 3t) sin t, a sin 3t): an unknot that
    coils three times round a ring, chiral, with non-zero writhe."""
    r = 1 + a * np.cos(3 * t)
    return np.stack([r * np.cos(t), r * np.sin(t), a * np.sin(3 * t)], -1)


def _fuller_writhe(a, n=8192):
    """Wr of the torus curve by Fuller's formula against the planar unit circle (Wr = 0),
    Wr = (1/2pi) closed-integral of (T0 x T) . (T0' + T') / (1 + T0 . T) dt, valid as T never
    points opposite to the circle's tangent T0; analytic tangents, spectral derivatives. A
    single integral over the tangent indicatrix, independent of the Gauss double integral."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r, dr = 1 + a * np.cos(3 * t), -3 * a * np.sin(3 * t)
    d = np.stack([dr * np.cos(t) - r * np.sin(t), dr * np.sin(t) + r * np.cos(t), 3 * a * np.cos(3 * t)], -1)
    tan = d / np.linalg.norm(d, axis=-1, keepdims=True)
    tan0 = np.stack([-np.sin(t), np.cos(t), 0 * t], -1)
    k = np.fft.fftfreq(n, d=1.0 / n)
    der = lambda f: np.real(np.fft.ifft(1j * k[:, None] * np.fft.fft(f, axis=0), axis=0))
    assert np.min(np.sum(tan0 * tan, -1)) > -0.5
    return float(np.mean(np.sum(np.cross(tan0, tan) * (der(tan0) + der(tan)), -1) / (1 + np.sum(tan0 * tan, -1))))


def test_writhe_of_a_coiled_ring_matches_fullers_formula():
    """The torus curve's writhe (Fuller: -0.7527 for a = 0.3) is matched by the polyline Gauss
    integral to second order in the segment length: error 1.3e-3 at 200 nodes, 3.2e-4 at 400."""
    ref = _fuller_writhe(0.3)
    assert abs(ref + 0.7527) < 1e-4
    with jax.enable_x64(True):
        err = [float(T.writhe(jnp.asarray(_torus_curve(np.linspace(0, 2 * np.pi, m, endpoint=False), 0.3)),
                              closed=True)) - ref for m in (200, 400)]
    assert abs(err[1]) < 1e-3 and 3.5 < err[0] / err[1] < 4.5


def test_helix_writhe_sign_and_reference_value():
    """An open right-handed helix: positive writhe, equal to PyElastica's sum on the same
    polyline (0.844 here)."""
    t = np.linspace(0, 4 * np.pi, 41)
    helix = np.stack([np.cos(t), np.sin(t), 0.3 * t], -1)
    ref = _elastica("_compute_writhe", helix)
    assert 0.8 < ref < 0.9
    assert abs(float(T.writhe(f32(helix))) - ref) < 1e-4


curve_strategy = st.integers(0, 10_000)


@SETTINGS
@given(seed=curve_strategy, shift=arrays(np.float64, 3, elements=st.floats(-5, 5)), scale=st.floats(0.1, 10))
def test_invariance_under_rigid_motion_and_scaling(seed, shift, scale):
    a, b = random_curve(seed), random_curve(seed + 1) + 0.5
    rot = rotation(seed + 2)
    lk = float(T.linking_number(f32(a), f32(b)))
    wr = float(T.writhe(f32(a)))
    move = lambda c: scale * (c @ rot.T) + shift
    # float32 round-off, largest over 4,000 draws of these curves and motions (2-core CPU, the
    # suite's optimisation level 0; about the same at full optimisation): 2.1e-6 (Lk), 6.8e-6 (Wr)
    assert abs(float(T.linking_number(f32(move(a)), f32(move(b)))) - lk) < 6e-6
    assert abs(float(T.writhe(f32(move(a)))) - wr) < 2e-5


@SETTINGS
@given(seed=curve_strategy)
def test_symmetry_reversal_and_mirror(seed):
    a, b = random_curve(seed), random_curve(seed + 7) + 0.3
    lk = float(T.linking_number(f32(a), f32(b)))
    wr = float(T.writhe(f32(a)))
    mirror = np.array([1.0, 1.0, -1.0])
    # float32 round-off, largest over 4,000 draws of these curves (2-core CPU, optimisation level
    # 0): swapped 1.7e-6, reversed 5.1e-6 (Lk) and 7.6e-6 (Wr); the mirror image flips the sign
    # of every term exactly (0 measured)
    assert abs(float(T.linking_number(f32(b), f32(a))) - lk) < 5e-6
    assert abs(float(T.linking_number(f32(a[::-1]), f32(b))) + lk) < 1e-5
    assert abs(float(T.writhe(f32(a[::-1]))) - wr) < 1e-5
    assert abs(float(T.linking_number(f32(a * mirror), f32(b * mirror))) + lk) < 1e-7
    assert abs(float(T.writhe(f32(a * mirror))) + wr) < 1e-7


@SETTINGS
@given(seed=curve_strategy)
def test_two_straight_segments_never_reach_half(seed):
    """The parallelogram of two segments subtends less than 2 pi: |Lk| < 1/2 for any two
    straight arms, which is why 0.5 separates crossing from wrapping."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    lk = float(T.linking_number(f32(a), f32(b)))
    assert abs(lk) < 0.5


def test_midpoint_converges_to_exact():
    a, b = random_curve(11, n=6), random_curve(12, n=6) + 0.4
    with jax.enable_x64(True):
        exact = float(T.linking_number(jnp.asarray(a), jnp.asarray(b)))
        exact_wr = float(T.writhe(jnp.asarray(a)))
        errs, errs_wr = [], []
        for k in (1, 4, 16, 64):
            ra, rb = jnp.asarray(refine(a, k)), jnp.asarray(refine(b, k))
            assert abs(float(T.linking_number(ra, rb)) - exact) < 1e-10
            errs.append(abs(float(T.linking_number(ra, rb, method="midpoint")) - exact))
            errs_wr.append(abs(float(T.writhe(ra, method="midpoint")) - exact_wr))
    assert errs[-1] < 1e-3 and errs_wr[-1] < 1e-3
    assert errs[-1] < errs[1] and errs_wr[-1] < errs_wr[1]


def _cases():
    a, b = hopf(8)
    yield a, b, True
    a, b = torus_link(2)
    yield a, b, True
    a, b = whitehead()
    yield a, b, True
    yield hanging_arm((0.0, 0.0), n=41), coiled_arm(), False
    yield hanging_arm((0.0, 0.0)), crossing_arm(offset=0.01), False
    yield random_curve(5), random_curve(6) + 0.2, False


def test_float32_exact_agrees_with_float64():
    for a, b, closed in _cases():
        lk32 = float(T.linking_number(f32(a), f32(b), closed=closed))
        wr32 = float(T.writhe(f32(b), closed=closed))
        with jax.enable_x64(True):
            lk64 = float(T.linking_number(jnp.asarray(a), jnp.asarray(b), closed=closed))
            wr64 = float(T.writhe(jnp.asarray(b), closed=closed))
        assert abs(lk32 - lk64) < 1e-4
        assert abs(wr32 - wr64) < 1e-4


def test_matrix_functions_match_pairwise_calls_and_vmap():
    rng = np.random.default_rng(0)
    arms = f32(np.cumsum(rng.normal(size=(4, 9, 3)) * 0.3, axis=1) + rng.normal(size=(4, 1, 3)))
    lk, wr = T.linking_and_writhe(arms)
    np.testing.assert_allclose(np.diag(np.asarray(lk)), 0.0)
    np.testing.assert_allclose(np.asarray(lk), np.asarray(lk).T)
    for j in range(4):
        assert abs(float(wr[j]) - float(T.writhe(arms[j]))) < 1e-6
        for k in range(4):
            if j != k:
                assert abs(float(lk[j, k]) - float(T.linking_number(arms[j], arms[k]))) < 1e-6
    np.testing.assert_allclose(np.asarray(T.linking_matrix(arms)), np.asarray(lk), atol=1e-7)
    np.testing.assert_allclose(np.asarray(T.writhes(arms)), np.asarray(wr), atol=1e-7)
    batch = jnp.stack([arms, arms[::-1]])
    lk_b, wr_b = jax.jit(jax.vmap(T.linking_and_writhe))(batch)
    np.testing.assert_allclose(np.asarray(lk_b[0]), np.asarray(lk), atol=1e-6)
    np.testing.assert_allclose(np.asarray(wr_b[1]), np.asarray(wr[::-1]), atol=1e-6)


def test_gradients_finite_at_contact_and_coincidence():
    arm = hanging_arm((0.0, 0.0), n=9)
    touching = hanging_arm((0.0, 0.0), n=9)[::-1] + np.array([0.0, 0.0, 0.0])
    crossing = np.stack([np.linspace(-0.2, 0.2, 9), np.zeros(9), np.full(9, -0.25)], -1)
    doubled = arm.copy()
    doubled[3] = doubled[4]
    for other in (touching, crossing, doubled, arm):
        arms = f32(np.stack([arm, other]))
        for method in ("exact", "midpoint"):
            g = jax.grad(lambda x: jnp.sum(T.linking_matrix(x, method=method)) + jnp.sum(T.writhes(x, method=method)))(arms)
            assert np.all(np.isfinite(np.asarray(g)))
    near = f32(np.stack([arm, crossing + np.array([0.0, 1e-4, 0.0])]))
    g = jax.grad(lambda x: T.linking_matrix(x)[0, 1])(near)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.max(jnp.abs(g))) > 0


def test_coiled_arm_is_entangled_crossing_arm_is_not():
    straight = hanging_arm((0.0, 0.0), n=41)
    coil = float(T.linking_number(f32(straight), f32(coiled_arm(turns=1.0))))
    twice = float(T.linking_number(f32(straight), f32(coiled_arm(turns=2.0))))
    assert 0.9 < abs(coil) < 1.1 and 1.9 < abs(twice) < 2.1
    for offset in (0.005, 0.02, 0.1):
        for sweep in (0.1, 0.3, 1.0):
            lk = float(T.linking_number(f32(hanging_arm((0.0, 0.0))), f32(crossing_arm(offset=offset, sweep=sweep))))
            assert abs(lk) < 0.5
    cfg = T.TopoConfig()
    arms = f32(np.stack([straight, coiled_arm(), hanging_arm((0.3, 0.0), n=41)]))
    lk = T.linking_matrix(arms)
    pairs = np.asarray(T.entangled_pairs(lk, cfg))
    assert pairs[0, 1] and pairs[1, 0] and not pairs[0, 2] and not pairs[1, 2]


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="method"):
        T.linking_number(f32(np.zeros((3, 3))), f32(np.ones((3, 3))), method="simpson")
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        T.writhe(f32(np.zeros((4, 2))))
    with pytest.raises(ValueError, match="at least 2 nodes"):
        T.writhe(f32(np.zeros((1, 3))))
    with pytest.raises(ValueError, match="arms"):
        T.linking_matrix(f32(np.zeros((3, 4, 2))))
    with pytest.raises(ValueError, match=r"M >= 2"):
        T.linking_and_writhe(f32(np.zeros((2, 1, 3))))
    # the smallest valid arm is one segment: two parallel segments neither link nor writhe
    lk, wr = T.linking_and_writhe(f32(np.array([[[0, 0, 0], [0, 0, 1]], [[1, 0, 0], [1, 0, 1]]])))
    np.testing.assert_array_equal(np.asarray(lk), 0.0)
    np.testing.assert_array_equal(np.asarray(wr), 0.0)


def test_lk_gradient_matches_central_differences_in_float64():
    """dLk/dx of two random polylines (all node coordinates) against central differences (h 1e-6)."""
    rng = np.random.default_rng(3)
    a = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    b = np.cumsum(rng.normal(size=(5, 3)), axis=0) + 0.7
    with jax.enable_x64(True):
        f = jax.jit(lambda x, y: T.linking_number(x, y))
        ga, gb = jax.grad(f, argnums=(0, 1))(jnp.asarray(a), jnp.asarray(b))
        h = 1e-6
        for g, base, which in ((ga, a, 0), (gb, b, 1)):
            fd = np.zeros_like(base)
            for idx in np.ndindex(base.shape):
                e = np.zeros_like(base)
                e[idx] = h
                args = [a, b]
                args[which] = base + e
                plus = float(f(*map(jnp.asarray, args)))
                args[which] = base - e
                fd[idx] = (plus - float(f(*map(jnp.asarray, args)))) / (2 * h)
            assert np.max(np.abs(np.asarray(g) - fd)) < 1e-7 * max(1.0, np.max(np.abs(fd)))
            assert np.max(np.abs(fd)) > 1e-3
