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
     ("friction", -1.0), ("n_arms", 2.5), ("courant", 1.5), ("integrator", "rk4"), ("command_speed", 0.0),
     ("contact_iterations", 0), ("forces", "other")],
)
def test_bad_params_raise_naming_field(field, value):
    with pytest.raises(ValueError, match=field):
        physics.RodParams(**{field: value})


def test_params_hashable_and_substeps_consistent():
    p = physics.RodParams(n_arms=10)
    assert hash(p) == hash(physics.RodParams(n_arms=10))
    assert p.action_size == 12
    assert np.isclose(p.n_substeps * p.dt, physics.control_dt(p))
    assert p.n_substeps == 4 and p.n_contact_interval == 1
    q = physics.RodParams(n_arms=10, integrator="explicit")
    assert q.dt <= q.stable_dt() * (1 + 1e-12)
    assert q.n_substeps % q.n_contact_interval == 0
    assert q.contact_omega * q.n_contact_interval * q.dt <= 1.5
    assert physics.RodParams(integrator="explicit", contact_stiffness=0.0).n_contact_interval == 1
    with pytest.raises(ValueError, match="forces"):
        physics.RodParams(forces="pyelastica")  # the PyElastica loads need the explicit scheme


def test_reference_preset_is_the_earlier_model():
    r = physics.RodParams.reference(n_arms=3)
    assert (r.n_nodes, r.integrator, r.forces, r.n_substeps, r.n_contact_interval) == (21, "explicit", "pyelastica", 96, 2)
    assert r.rot_inertia_scale == 4.0 and r.n_arms == 3
    ws = physics.default_workspace(r)
    s = physics.init_state(r, physics.default_bases(r, ws))
    s2, m = physics.step(r, s, jnp.full((3, r.action_size), 0.5), physics.Obstacles.empty(1), ws)
    assert not bool(m.nan) and float(jnp.max(jnp.abs(s2.x - s.x))) > 0


def test_stable_dt_is_the_highest_natural_frequency():
    """The explicit substep bound comes from the generalised eigenvalues of the energy Hessian and
    the mass matrix: the Courant number sets where the explicit scheme blows up."""
    from tamarl_jax.physics import modes

    p = physics.RodParams(n_arms=1, integrator="explicit")
    w = modes.frequencies(p)
    assert np.all(np.diff(w) >= -1e-6)
    # first bending mode of the clamped arm at the shortest length, 1.875^2 sqrt(EI / (mu L^4)); a
    # shortened arm keeps its mass, so mu = rho A length / length_min (measured deviation 1.7 %)
    L = p.length_min
    mu = p.density * p.area * p.length / L
    w1 = 1.875**2 * np.sqrt(p.bending_stiffness / (mu * L**4))
    assert abs(w[0] / w1 - 1) < 0.04, (w[0], w1)
    assert np.isclose(p.stable_dt(), p.courant * 2 / w[-1])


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
    """A small command change is inside the rate limit: the rest state follows the exact lag."""
    p = physics.RodParams(n_arms=1, gravity=0.0)
    ws = physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5)
    s = physics.init_state(p, physics.hanging_bases(jnp.zeros((1, 3))))
    a = jnp.zeros((1, p.action_size)).at[0, 0].set(0.02)
    s1, m = physics.step(p, s, a, physics.Obstacles.empty(1), ws)
    assert int(m.c2_command_limited) == 0
    target = float(physics.action_to_command(p, a)[0, 0, 0])
    expect = target * (1 - np.exp(-physics.control_dt(p) / p.lag_time))
    assert np.isclose(float(s1.rest[0, 0, 0]), expect, rtol=1e-4)


def test_rate_limit_bounds_the_kinematic_tip_speed():
    """A full-range command jump is rate limited: per substep the kinematic tip-displacement bound
    of the rest-state change equals command_speed x v_max x dt, and the change keeps the direction
    of the unlimited lag step."""
    from tamarl_jax.physics.actuation import lag, rate_limited_lag, tip_speed_bound

    p = physics.RodParams(n_arms=2)
    rest = physics.state.neutral_rest(p, 2, jnp.float32)
    cmd = physics.action_to_command(p, jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (2, p.action_size)),
                                                   jnp.float32))
    new, limited = rate_limited_lag(p, rest, cmd, p.dt)
    assert bool(jnp.all(limited))
    bound = tip_speed_bound(p, rest, new - rest)
    np.testing.assert_allclose(np.asarray(bound), p.command_speed * p.v_max * p.dt, rtol=1e-4)
    free = lag(p, rest, cmd, p.dt) - rest
    d = np.asarray(new - rest).reshape(2, -1)
    f = np.asarray(free).reshape(2, -1)
    cos = np.sum(d * f, -1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(f, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-5)


def test_tip_speed_bound_holds_for_a_pure_curvature_change():
    """Independent check of the bound on a single bent section: the tip of the exact arc moves by at
    most tip_speed_bound when the section curvature changes."""
    from tamarl_jax.physics.actuation import tip_speed_bound

    p = physics.RodParams(n_arms=1, n_sections=1)
    k0, dk = 2.0, 0.3
    rest = jnp.array([[[k0, 0.0, 0.0, p.length]]])
    delta = jnp.array([[[dk, 0.0, 0.0, 0.0]]])
    arc_tip = lambda k: np.array([(1 - np.cos(k * p.length)) / k, np.sin(k * p.length) / k])
    moved = np.linalg.norm(arc_tip(k0 + dk) - arc_tip(k0))
    assert moved <= float(tip_speed_bound(p, rest, delta)[0]) + 1e-9


def test_step_rejects_bad_action_shape():
    p = physics.RodParams(n_arms=2)
    ws = physics.default_workspace(p)
    s = physics.init_state(p, physics.default_bases(p, ws))
    with pytest.raises(AssertionError):
        physics.step(p, s, jnp.zeros((2, 5)), physics.Obstacles.empty(1), ws)


def test_vmap_over_envs_matches_single_runs():
    p = physics.RodParams(n_arms=2)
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
    p = physics.RodParams(n_arms=1)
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

    p = physics.RodParams(n_arms=2, n_nodes=7)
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
