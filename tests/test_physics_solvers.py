"""Numerical building blocks of the implicit integrator against independent references: the
block-tridiagonal solve (dense numpy), the closed-form Hessian and loads (autodiff of the energy),
the segment closest points (brute force) and the contact points of a line contact."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings, strategies as st

from tamarl_jax import physics
from tamarl_jax.physics import blocktri, contact, hessian, rod


def test_block_tridiagonal_solve_matches_dense():
    rng = np.random.default_rng(0)
    K, n = 7, 6
    A = rng.normal(size=(K * n, K * n))
    A = A @ A.T + K * n * np.eye(K * n)
    for i in range(K):  # keep only the block-tridiagonal band
        for j in range(K):
            if abs(i - j) > 1:
                A[i * n:(i + 1) * n, j * n:(j + 1) * n] = 0.0
    D = np.stack([A[i * n:(i + 1) * n, i * n:(i + 1) * n] for i in range(K)])
    L = np.stack([np.zeros((n, n))] + [A[i * n:(i + 1) * n, (i - 1) * n:i * n] for i in range(1, K)])
    b = rng.normal(size=(K, n))
    with jax.enable_x64(True):
        z = blocktri.solve(blocktri.factor(jnp.asarray(D), jnp.asarray(L)), jnp.asarray(b))
        np.testing.assert_allclose(np.asarray(blocktri.dense(jnp.asarray(D), jnp.asarray(L))), A, atol=1e-12)
    np.testing.assert_allclose(np.asarray(z).reshape(-1), np.linalg.solve(A, b.reshape(-1)), rtol=1e-9, atol=1e-12)


def _random_rod(rng, n_nodes=8, bend=0.3):
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes)
    base = physics.hanging_bases(jnp.zeros((1, 3), jnp.float64))
    rest = physics.action_to_command(p, jnp.asarray(rng.uniform(-1, 1, (1, p.action_size)), jnp.float64))
    x, Q = physics.state.straight_arms(p, base, rest)
    x = x + jnp.asarray(rng.normal(0, 0.01, x.shape), jnp.float64).at[:, 0].set(0.0)
    Q = rod.matmul3(rod.rotation_exp(jnp.asarray(rng.normal(0, bend, Q.shape[:-1]), jnp.float64)), Q)
    from tamarl_jax.physics.actuation import rest_geometry

    return p, x, Q, jnp.swapaxes(base.rotation, -1, -2), rest_geometry(p, rest), rod.material(p, jnp.float64)


_JITTED = {}


def _jitted(f):
    return _JITTED.setdefault(f, jax.jit(f))


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 10_000), bend=st.sampled_from([1e-4, 0.05, 0.3, 0.8]))
def test_closed_form_hessian_and_loads_equal_autodiff(seed, bend):
    with jax.enable_x64(True):
        p, x, Q, Qb, (l, lv, k), mat = _random_rod(np.random.default_rng(seed), bend=bend)
        # compiled once for the four examples (same shapes) instead of dispatched op by op
        D1, L1 = _jitted(hessian.hessian_blocks)(x, Q, Qb, l, lv, k, mat)
        D2, L2 = _jitted(hessian.hessian_blocks_autodiff)(x, Q, Qb, l, lv, k, mat)
        scale = float(jnp.max(jnp.abs(D2)))
        assert float(jnp.max(jnp.abs(D1 - D2))) < 1e-9 * scale
        assert float(jnp.max(jnp.abs(L1 - L2))) < 1e-9 * scale
        F1, t1 = _jitted(rod.internal_loads)(x, Q, Qb, l, lv, k, mat)
        F2, t2 = _jitted(rod.internal_loads_autodiff)(x, Q, Qb, l, lv, k, mat)
        np.testing.assert_allclose(np.asarray(F1), np.asarray(F2), atol=1e-10 * float(jnp.max(jnp.abs(F2))))
        np.testing.assert_allclose(np.asarray(t1), np.asarray(t2), atol=1e-10 * float(jnp.max(jnp.abs(t2))))


def test_gauss_newton_hessian_is_positive_semidefinite():
    """Without the geometric (stress) terms the Hessian is J^T K J: no negative eigenvalue."""
    with jax.enable_x64(True):
        p, x, Q, Qb, (l, lv, k), mat = _random_rod(np.random.default_rng(1), bend=0.5)
        D, L = hessian.hessian_blocks(x, Q, Qb, l, lv, k, mat, geometric=False)
        H = np.asarray(blocktri.dense(D[0], L[0]))
    assert np.linalg.eigvalsh(0.5 * (H + H.T)).min() > -1e-9 * np.abs(H).max()


@settings(max_examples=30, deadline=None)
@given(pts=st.lists(st.floats(-1, 1), min_size=12, max_size=12))
def test_segment_closest_points_are_closest(pts):
    a = np.asarray(pts, np.float32).reshape(4, 3)
    s, t = contact.segment_closest(*[jnp.asarray(v) for v in a])
    d = np.linalg.norm(a[0] + float(s) * (a[1] - a[0]) - a[2] - float(t) * (a[3] - a[2]))
    grid = np.linspace(0, 1, 101)
    P = a[0] + grid[:, None, None] * (a[1] - a[0])
    Qp = a[2] + grid[None, :, None] * (a[3] - a[2])
    brute = np.min(np.linalg.norm(P - Qp, axis=-1))
    assert d <= brute + 1e-4


def test_line_contact_is_spread_over_the_overlap():
    """Two parallel, overlapping segments of two arms: the narrowphase makes two contact points, at
    the middle and at an end of the overlap [0.2, 1], so the force is not put on one node."""
    p = physics.RodParams(n_arms=2, n_nodes=4, n_sections=1)
    # first segments parallel, 3.9 cm apart (1 mm overlap of the capsules), the rest turned away
    x = jnp.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -0.1], [-0.1, 0.0, -0.15], [-0.2, 0.0, -0.2]],
                   [[0.039, 0.0, -0.02], [0.039, 0.0, -0.12], [0.14, 0.0, -0.17], [0.24, 0.0, -0.22]]])
    pairs, ok, _ = contact.arm_pairs(p, x)
    obst = physics.Obstacles.empty(1)
    op, ook, _ = contact.obstacle_pairs(p, x, obst)
    cs = contact.narrowphase(p, x, pairs, ok, op, ook, obst)
    idx = np.asarray(cs.idx)
    act = np.asarray(cs.active & cs.arm_arm) & (idx[:, 0] == 0) & (idx[:, 2] == p.n_nodes)  # pair (A0, B0)
    assert act.sum() == 2
    w = np.asarray(cs.w)[act]
    s_vals = sorted(w[:, 1])  # weight of the first segment's end node = contact parameter s
    np.testing.assert_allclose(s_vals, [0.2, 0.6], atol=1e-5)
    np.testing.assert_allclose(np.asarray(cs.gap)[act], -0.001, atol=1e-6)


def _segment_gap_brute(p0, p1, q0, q1, n=201):
    """Smallest distance between two segments: a dense grid on the first, exact projection onto
    the second (numpy, float64)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = p0 + s * (p1 - p0)
    d = q1 - q0
    t = np.clip((pts - q0) @ d / max(d @ d, 1e-30), 0.0, 1.0)[:, None]
    return float(np.min(np.linalg.norm(pts - q0 - t * d, axis=-1)))


def test_arm_pairs_hold_every_nearest_pair_within_the_margin():
    """Random tangled arms: every pair of segments of different arms within the broadphase margin
    where one segment is the other's clearly nearest or second-nearest segment on that arm
    (brute-force gaps) is in
    the pair list, listed once; listed pairs are within the margin and join different arms (the
    default capacity would overflow on such knots, which ``overflow`` reports)."""
    p = physics.RodParams(n_arms=4, contact_pairs=300)  # room for every proposal: no overflow
    rng = np.random.default_rng(1)
    E, r = p.n_elems, p.radius
    margin = contact.broadphase_margin(p)
    checked = 0
    for _ in range(3):
        x = np.cumsum(rng.normal(0, 0.03, (4, p.n_nodes, 3)), 1) + rng.normal(0, 0.04, (4, 1, 3))
        pairs, ok, overflow = contact.arm_pairs(p, jnp.asarray(x, jnp.float32))
        assert int(overflow) == 0
        listed = [tuple(map(int, q)) for q, o in zip(np.asarray(pairs), np.asarray(ok)) if o]
        assert len(listed) == len(set(listed))
        seg = lambda i: (x[i // E, i % E], x[i // E, i % E + 1])
        g = np.full((4 * E, 4 * E), np.inf)
        for i in range(4 * E):
            for j in range(4 * E):
                if i // E != j // E:
                    g[i, j] = _segment_gap_brute(*seg(i), *seg(j)) - 2 * r
        for a, b in listed:
            assert a // E < b // E and g[a, b] < margin + 0.025 * r
        for i in range(4 * E):
            for arm in range(4):
                if arm == i // E:
                    continue
                row = g[i, arm * E:(arm + 1) * E]
                o = np.argsort(row)
                sep = np.diff(row[o[:3]]) > 0.025 * r  # nearest, second and third clearly apart
                for k in (0, 1):  # the nearest and the second nearest
                    j = arm * E + o[k]
                    if row[o[k]] < margin - 0.025 * r and sep[:k + 1].all():
                        assert (min(i, j), max(i, j)) in listed, (i, j, k, row[o[k]])
                        checked += 1
    assert checked >= 40
