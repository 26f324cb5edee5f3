"""The LAPACK-free orthogonal initialiser: the QR factor numpy computes, orthogonality, and no
LAPACK call in the initialisation programs of the networks (batched LAPACK QR under vmap
deadlocked XLA:CPU's thread pool, algos/layers.py)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tamarl_jax.algos import critics, networks
from tamarl_jax.algos.layers import orthogonal, orthonormal_columns
from tamarl_jax.algos.scheduler import SchedulerNet, zero_carry


def numpy_q(z: np.ndarray) -> np.ndarray:
    """Q of z = QR with diag R > 0, from LAPACK through numpy in float64."""
    q, r = np.linalg.qr(z.astype(np.float64))
    return q * np.sign(np.diag(r))[None, :]


@settings(max_examples=25, deadline=None)
@given(m=st.integers(1, 40), n=st.integers(1, 40), seed=st.integers(0, 2**16))
def test_orthonormal_columns_is_numpys_qr_factor(m, n, seed):
    m, n = max(m, n), min(m, n)
    z = np.random.default_rng(seed).standard_normal((m, n)).astype(np.float32)
    q = np.asarray(orthonormal_columns(jnp.asarray(z)))
    # float32 Gram-Schmidt against float64 Householder QR: measured up to 8e-8 cond(z) and 3e-8 m
    np.testing.assert_allclose(q, numpy_q(z), atol=3e-7 * np.linalg.cond(z))
    np.testing.assert_allclose(q.T @ q, np.eye(n), atol=1e-7 * m)


def test_orthonormal_columns_rejects_wide_matrices():
    with pytest.raises(ValueError, match="rows >= columns"):
        orthonormal_columns(jnp.ones((2, 3)))


@pytest.mark.parametrize("shape,axis", [((7, 7), -1), ((5, 12), -1), ((12, 5), -1), ((256, 64), -1), ((5, 12), 0),
                                        ((2, 3, 4), -1), ((2, 3, 4), 0), ((2, 3, 4), 1)])
def test_orthogonal_matches_jaxs_initialiser(shape, axis):
    """The same Gaussian draw and the same matrix as jax.nn.initializers.orthogonal (which
    calls LAPACK's QR), up to float32 rounding, with orthonormal rows or columns (along
    ``axis``) times the gain."""
    key = jax.random.PRNGKey(11)
    w = orthogonal(1.7, column_axis=axis)(key, shape, jnp.float32)
    np.testing.assert_allclose(w, jax.nn.initializers.orthogonal(1.7, column_axis=axis)(key, shape), atol=1e-6)
    flat = np.moveaxis(np.asarray(w, np.float64), axis, -1).reshape(-1, shape[axis]) / 1.7
    gram = flat.T @ flat if flat.shape[0] >= flat.shape[1] else flat @ flat.T
    np.testing.assert_allclose(gram, np.eye(gram.shape[0]), atol=1e-6)


def test_orthogonal_float64_empty_and_bad_dtypes():
    with jax.enable_x64(True):
        key = jax.random.PRNGKey(0)
        w = orthogonal()(key, (30, 20), jnp.float64)
        assert w.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(w).T @ np.asarray(w), np.eye(20), atol=2e-15)
        np.testing.assert_allclose(w, jax.nn.initializers.orthogonal()(key, (30, 20), jnp.float64), atol=2e-15)
    assert orthogonal()(jax.random.PRNGKey(0), (4, 0)).shape == (4, 0)
    with pytest.raises(ValueError, match="real floating dtype"):
        orthogonal()(jax.random.PRNGKey(0), (3, 3), jnp.complex64)
    with pytest.raises(ValueError, match="at least 2 dimensions"):
        orthogonal()(jax.random.PRNGKey(0), (3,))


def lapack_calls(fn, *args) -> list[str]:
    """The LAPACK custom calls of ``fn``'s program as lowered for the CPU."""
    text = jax.jit(fn).trace(*args).lower(lowering_platforms=("cpu",)).as_text()
    return sorted(set(re.findall(r"custom_call @(\w*lapack\w*)", text)))


def test_initialisation_programs_call_no_lapack():
    """Every network's init, batched as the trainers batch it (seeds under vmap, twin critics
    under nn.vmap), lowers to plain XLA operations."""
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    obs, gs, act = jnp.zeros((4, 9)), jnp.zeros((12,)), jnp.zeros((4, 2))
    twin = critics.ensemble(critics.CentralQ, 2, hidden=(32, 32))
    attn = critics.ensemble(critics.AttentionQ, 2, embed=16, heads=2, hidden=(16,))
    sched = SchedulerNet(8)
    inits = {
        "actor": lambda k: networks.Actor(2, (32, 32)).init(k, obs),
        "per-arm actors": lambda k: jax.vmap(networks.Actor(2, (32,)).init, in_axes=(0, None))(
            jax.random.split(k, 4), obs),
        "critic with risk head": lambda k: networks.Critic((32, 32), 3).init(k, gs, obs[0]),
        "deterministic actor": lambda k: critics.DeterministicActor(2, (32,)).init(k, obs),
        "Gaussian actor": lambda k: critics.GaussianActor(2, (32,)).init(k, obs),
        "quantile CentralQ": lambda k: critics.CentralQ((32,), 8).init(k, gs, obs, act),
        "twin CentralQ": lambda k: twin.init(k, gs, obs, act),
        "twin AttentionQ": lambda k: attn.init(k, gs, obs, act),
        "FactoredQ": lambda k: critics.FactoredQ((32,), 8, 16).init(k, gs, obs, act),
        "scheduler LSTM": lambda k: sched.init(k, zero_carry(8), gs, jnp.zeros((3, 4, 5))),
    }
    # the check itself sees LAPACK where it is: flax's own orthogonal init calls it
    assert lapack_calls(jax.vmap(lambda k: jax.nn.initializers.orthogonal()(k, (8, 8))), keys)
    for name, f in inits.items():
        assert lapack_calls(jax.vmap(f), keys) == [], name
