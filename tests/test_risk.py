"""Risk score TP (eq. 21), status thresholds, dynamic discount (eq. 28), concurrency (eq. 27)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tamarl_jax import topology as T
from tests.curves import coiled_arm, crossing_arm, hanging_arm

SETTINGS = settings(max_examples=30, deadline=None, derandomize=True, database=None)


def lk_matrix(n, j, k, value):
    m = np.zeros((n, n), np.float32)
    m[j, k] = m[k, j] = value
    return jnp.asarray(m)


@SETTINGS
@given(lk=st.floats(-3, 3, width=32), br=st.integers(0, 60), c1=st.floats(0.5, 50))
def test_topo_risk_matches_eq21(lk, br, c1):
    cfg = T.TopoConfig(c1=c1)
    m = lk_matrix(4, 1, 3, lk)
    ent = abs(lk) >= 0.5
    expect = abs(lk) + math.tanh(br / c1) + 5.0 * ent
    assert abs(float(T.topo_risk(m, br, cfg)) - expect) < 1e-5
    assert bool(T.is_entangled(m, br, cfg)) == ent
    status = int(T.topo_status(m, br, cfg))
    assert status == (T.ENTANGLED if ent else T.WARNING if expect >= cfg.tp_warning else T.SAFE)


def test_status_thresholds_and_braid_criterion():
    cfg = T.TopoConfig(tp_warning=0.3, br_entangled=6)
    zero = jnp.zeros((3, 3))
    assert int(T.topo_status(zero, 0, cfg)) == T.SAFE
    assert int(T.topo_status(lk_matrix(3, 0, 1, 0.31), 0, cfg)) == T.WARNING
    assert int(T.topo_status(lk_matrix(3, 0, 1, 0.5), 0, cfg)) == T.ENTANGLED
    assert int(T.topo_status(zero, 6, cfg)) == T.ENTANGLED
    assert int(T.topo_status(zero, 5, cfg)) == T.WARNING


def test_dynamic_discount_and_concurrency():
    g = T.dynamic_discount(jnp.array([T.SAFE, T.WARNING, T.ENTANGLED]))
    np.testing.assert_allclose(np.asarray(g), [0.99, 0.95, 0.90], rtol=1e-6)
    cfg = T.TopoConfig(n_min=2, n_max=8, alpha=0.5)
    for br in range(0, 30):
        expect = max(2, math.floor(8 / (1 + 0.5 * br)))
        assert int(T.n_concurrent(br, cfg)) == expect
    assert int(jax.jit(lambda b: T.n_concurrent(b, cfg))(0)) == 8


def test_features_on_constructed_arms():
    """A coiled pair is ENTANGLED with TP > a3; a crossing pair stays below the threshold."""
    arms = jnp.asarray(np.stack([hanging_arm((0.0, 0.0), n=41), coiled_arm(), hanging_arm((0.4, 0.0), n=41)]), jnp.float32)
    f = jax.jit(T.topo_features)(arms, 0)
    assert int(f.status) == T.ENTANGLED and bool(f.entangled) and float(f.tp) > 5.9
    assert bool(f.pairs[0, 1]) and not bool(f.pairs[0, 2])
    cross = jnp.asarray(np.stack([hanging_arm((0.0, 0.0)), crossing_arm(offset=0.03)]), jnp.float32)
    g = T.topo_features(cross, 0)
    assert int(g.status) == T.WARNING and not bool(g.entangled) and float(g.tp) < 0.5
    apart = jnp.asarray(np.stack([hanging_arm((0.0, 0.0)), hanging_arm((0.2, 0.0))]), jnp.float32)
    assert int(T.topo_features(apart, 0).status) == T.SAFE


@pytest.mark.parametrize(
    "kwargs, field",
    [({"c1": 0.0}, "c1"), ({"a3": -1.0}, "a3"), ({"lk_entangled": 0.0}, "lk_entangled"),
     ({"gammas": (0.99, 1.5, 0.9)}, "gammas"), ({"n_max": 0}, "n_max"), ({"br_entangled": 0}, "br_entangled"),
     ({"tp_warning": -1.0}, "tp_warning"), ({"alpha": -0.1}, "alpha"), ({"lk_release": 0.6}, "lk_release"),
     ({"gammas": (0.99, -0.5, 0.9)}, "gammas"), ({"gammas": (0.99, 0.0, 0.9)}, "gammas")],
)
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"TopoConfig\.{field} must be"):
        T.TopoConfig(**kwargs)


def test_config_accepts_the_edges_of_its_ranges():
    """The smallest braid threshold (1), discounts of exactly 1 and lk_release = lk_entangled are valid."""
    cfg = T.TopoConfig(br_entangled=1, gammas=(1.0, 1.0, 1.0), lk_release=0.5, lk_entangled=0.5)
    assert cfg.br_entangled == 1 and cfg.gammas == (1.0, 1.0, 1.0)


def test_tp_gradient_matches_central_differences_in_float64():
    """dTP/dx through the Lk matrix of three arms (unique largest |Lk|, below the entanglement
    threshold) against central differences; the braid term does not depend on the shapes."""
    rng = np.random.default_rng(6)
    arms = np.stack([np.cumsum(rng.normal(scale=0.1, size=(6, 3)), axis=0) + np.array([0.2 * i, 0.0, 0.0])
                     for i in range(3)])
    with jax.enable_x64(True):
        tp = jax.jit(lambda x: T.topo_features(x, 4, T.TopoConfig()).tp)
        lk = np.abs(np.asarray(T.linking_matrix(jnp.asarray(arms))))[np.triu_indices(3, 1)]
        assert 0.05 < lk.max() < 0.45 and np.sort(lk)[-1] - np.sort(lk)[-2] > 0.01
        g = np.asarray(jax.grad(tp)(jnp.asarray(arms)))
        h, fd = 1e-6, np.zeros_like(arms)
        for idx in np.ndindex(arms.shape):
            e = np.zeros_like(arms)
            e[idx] = h
            fd[idx] = (float(tp(jnp.asarray(arms + e))) - float(tp(jnp.asarray(arms - e)))) / (2 * h)
    assert np.max(np.abs(g - fd)) < 1e-6 * max(1.0, np.max(np.abs(fd))) and np.max(np.abs(fd)) > 1e-3
