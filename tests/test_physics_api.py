"""Physics API: parameter validation, action mapping, lag, shapes, vmap and dtypes."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax import physics


@pytest.mark.parametrize(
    "field,value",
    [("n_nodes", 2), ("radius", -0.01), ("youngs_modulus", 0.0), ("length_min", 0.6), ("v_max", 0.0),
     ("friction", -1.0), ("n_arms", 2.5), ("courant", 1.5)],
)
def test_bad_params_raise_naming_field(field, value):
    with pytest.raises(ValueError, match=field):
        physics.RodParams(**{field: value})


def test_params_hashable_and_substeps_consistent():
    p = physics.RodParams(n_arms=10)
    assert hash(p) == hash(physics.RodParams(n_arms=10))
    assert p.action_size == 12
    assert np.isclose(p.n_substeps * p.dt, physics.control_dt(p))
    assert p.dt <= p.stable_dt() * (1 + 1e-12)
    assert p.n_substeps % p.n_contact_interval == 0
    assert p.contact_omega * p.n_contact_interval * p.dt <= 1.5
    assert physics.RodParams(contact_stiffness=0.0).n_contact_interval == 1


def test_action_mapping_limits_and_lengths():
    p = physics.RodParams(n_arms=1)
    grid = np.linspace(-1, 1, 9)
    ax, ay = np.meshgrid(grid, grid)
    a = np.zeros((ax.size, p.action_size), np.float32)
    a[:, 0], a[:, 1] = ax.ravel(), ay.ravel()
    a[:, 2] = 1.0
    cmd = np.asarray(physics.action_to_command(p, jnp.asarray(a)))
    kb = np.hypot(cmd[:, 0, 0], cmd[:, 0, 1])
    assert kb.max() <= p.kappa_max * (1 + 1e-6)
    assert np.isclose(kb.max(), p.kappa_max, rtol=1e-6)  # corners reach the limit
    assert np.allclose(cmd[:, 0, 2], p.tau_max)
    lo = physics.action_to_command(p, -jnp.ones((1, p.action_size)))
    hi = physics.action_to_command(p, jnp.ones((1, p.action_size)))
    assert np.isclose(float(lo[0, :, 3].sum()), p.length_min, rtol=1e-6)
    assert np.isclose(float(hi[0, :, 3].sum()), p.length_max, rtol=1e-6)


def test_rest_state_lags_command_first_order():
    p = physics.RodParams(n_arms=1, gravity=0.0)
    ws = physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5)
    s = physics.init_state(p, physics.hanging_bases(jnp.zeros((1, 3))))
    a = jnp.zeros((1, p.action_size)).at[0, 0].set(1.0)
    s1, _ = physics.step(p, s, a, physics.Obstacles.empty(1), ws)
    target = float(physics.action_to_command(p, a)[0, 0, 0])
    expect = target * (1 - np.exp(-physics.control_dt(p) / p.lag_time))
    assert np.isclose(float(s1.rest[0, 0, 0]), expect, rtol=1e-4)


def test_step_rejects_bad_action_shape():
    p = physics.RodParams(n_arms=2)
    ws = physics.default_workspace(p)
    s = physics.init_state(p, physics.default_bases(p, ws))
    with pytest.raises(AssertionError):
        physics.step(p, s, jnp.zeros((2, 5)), physics.Obstacles.empty(1), ws)


def test_vmap_over_envs_matches_single_runs():
    p = physics.RodParams(n_arms=2, n_nodes=11)
    ws = physics.default_workspace(p)
    s = physics.init_state(p, physics.default_bases(p, ws))
    obst = physics.Obstacles.empty(2)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (2, 2, p.action_size), minval=-1, maxval=1)
    batch = lambda t: jax.tree.map(lambda x: jnp.stack([x, x]), t)
    sb, mb = jax.jit(jax.vmap(lambda s, a, o, w: physics.step(p, s, a, o, w)))(batch(s), acts, batch(obst), batch(ws))
    for i in range(2):
        si, mi = physics.step(p, s, acts[i], obst, ws)
        np.testing.assert_allclose(np.asarray(sb.x[i]), np.asarray(si.x), atol=1e-5)
        assert int(mb.c2_limited_count[i]) == int(mi.c2_limited_count)


def test_float64_step_keeps_dtype_and_matches_float32():
    p = physics.RodParams(n_arms=1, n_nodes=11)
    a = jnp.full((1, p.action_size), 0.3)
    ws32 = physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5)
    s32, _ = physics.step(p, physics.init_state(p, physics.hanging_bases(jnp.zeros((1, 3)))), a,
                          physics.Obstacles.empty(1), ws32)
    with jax.enable_x64(True):
        z = jnp.zeros((1, 3), jnp.float64)
        s = physics.init_state(p, physics.hanging_bases(z))
        ws = physics.Workspace(lo=-jnp.ones(3, jnp.float64) * 5, hi=jnp.ones(3, jnp.float64) * 5)
        s64, m = physics.step(p, s, a.astype(jnp.float64), physics.Obstacles.empty(1, jnp.float64), ws)
        assert s64.x.dtype == jnp.float64 and s64.Q.dtype == jnp.float64
        assert not bool(m.nan)
        np.testing.assert_allclose(np.asarray(s64.x), np.asarray(s32.x), atol=1e-4)


def test_small_product_paths_agree():
    """The accelerator (multiply-reduce) and CPU (einsum) forms of the 3 x 3 products agree."""
    from tamarl_jax.physics import rod

    p = physics.RodParams(n_arms=2, n_nodes=6, substeps=8)
    ws = physics.default_workspace(p)
    s = physics.init_state(p, physics.default_bases(p, ws))
    a = jax.random.uniform(jax.random.PRNGKey(3), (2, p.action_size), minval=-1, maxval=1)
    out = {}
    for mode in ("einsum", "reduce"):
        rod.SMALL_PRODUCTS = mode
        try:
            f = jax.jit(lambda st: physics.step.__wrapped__(p, st, a, physics.Obstacles.empty(1), ws)[0])
            st = s
            for _ in range(3):
                st = f(st)
            out[mode] = np.asarray(st.x)
        finally:
            rod.SMALL_PRODUCTS = "auto"
    np.testing.assert_allclose(out["einsum"], out["reduce"], atol=1e-5)


def test_zero_capacity_obstacles_rejected():
    p = physics.RodParams(n_arms=1, n_nodes=6)
    ws = physics.default_workspace(p)
    s = physics.init_state(p, physics.default_bases(p, ws))
    with pytest.raises(ValueError, match="Obstacles"):
        physics.step(p, s, jnp.zeros((1, p.action_size)), physics.Obstacles.empty(0), ws)
