"""The safety layer: projections against an independent QP solve (scipy SLSQP), their gradients
against central finite differences (also at the kink where the constraint becomes active), the
risk model's Jacobian against finite differences of the rod dynamics in float64, the modes, vmap
and config errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import minimize

from tamarl_jax import physics
from tamarl_jax.checks import ConfigError
from tamarl_jax.safety import SafetyConfig, make_layer, project_halfspace, project_qp
from tamarl_jax.safety.risk import linearise, lookahead_params, pair_linking, predict_shapes

N_DIM = 6


def slsqp_projection(a0, G, c0, tau, lo=-1.0, hi=1.0):
    """Reference: argmin ||a - a0||^2 s.t. box and c0_i + G_i (a - a0) <= tau_i, by scipy."""
    a0, G, c0, tau = (np.asarray(v, np.float64) for v in (a0, G, c0, tau))
    cons = [{"type": "ineq", "fun": lambda a, i=i: tau[i] - c0[i] - G[i] @ (a - a0), "jac": lambda a, i=i: -G[i]}
            for i in range(G.shape[0])]
    r = minimize(lambda a: np.sum((a - a0) ** 2), a0, jac=lambda a: 2 * (a - a0), bounds=[(lo, hi)] * a0.size,
                 constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    return r.x


def _problem(seed, m):
    rng = np.random.default_rng(seed)
    a0 = rng.uniform(-0.95, 0.95, N_DIM)
    G = rng.normal(size=(m, N_DIM))
    c0 = rng.uniform(0.0, 1.5, m)
    tau = np.full(m, 0.5)
    return a0, G, c0, tau


BOX = (-np.ones(N_DIM), np.ones(N_DIM))


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 10_000))
def test_halfspace_projection_is_the_box_and_halfspace_projection(seed):
    a0, G, c0, tau = _problem(seed, 1)
    with jax.enable_x64(True):
        p = project_halfspace(jnp.asarray(a0), jnp.asarray(G[0]), c0[0], tau[0], *map(jnp.asarray, BOX))
        a = np.asarray(p.action)
    assert np.all(a >= -1) and np.all(a <= 1)
    lin = c0[0] + G[0] @ (a - a0)
    if c0[0] <= tau[0]:
        np.testing.assert_array_equal(a, a0)  # inactive: unchanged
        return
    # feasible within the box iff the box point minimising G a reaches the bound
    best = c0[0] + G[0] @ (-np.sign(G[0]) - a0)
    if best <= tau[0] - 1e-9:
        assert lin <= tau[0] + 1e-9 and float(p.violation) <= 1e-9
        np.testing.assert_allclose(a, slsqp_projection(a0, G, c0, tau), atol=1e-6)
    else:
        np.testing.assert_allclose(a, -np.sign(G[0]), atol=1e-9)  # best effort: the corner
        assert float(p.violation) == pytest.approx(best - tau[0], abs=1e-9)


def test_without_the_box_the_halfspace_step_is_dalals_closed_form():
    a0, G, c0, tau = _problem(3, 1)
    a0 = a0 * 0.01
    g = G[0] * 0.1                               # small step: no coordinate reaches the box
    with jax.enable_x64(True):
        a = np.asarray(project_halfspace(jnp.asarray(a0), jnp.asarray(g), 0.6, 0.5, *map(jnp.asarray, BOX)).action)
    lam = (0.6 - 0.5) / (g @ g)
    np.testing.assert_allclose(a, a0 - lam * g, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 5, 8])
def test_qp_projection_matches_an_independent_solve(seed):
    a0, G, c0, tau = _problem(seed, 3)
    c0 = 0.2 + 0.5 * c0                           # in [0.2, 0.95]: some rows active, the problem feasible
    with jax.enable_x64(True):
        p = project_qp(*(jnp.asarray(v) for v in (a0, G, c0, tau)), *map(jnp.asarray, BOX))
        a = np.asarray(p.action)
    ref = slsqp_projection(a0, G, c0, tau)
    assert np.all(c0 + G @ (ref - a0) <= tau + 1e-7), "reference infeasible: choose another case"
    np.testing.assert_allclose(a, ref, atol=2e-5)
    assert np.all(c0 + G @ (a - a0) <= tau + 2e-5) and float(p.violation) <= 2e-5
    if np.all(c0 <= tau):
        np.testing.assert_allclose(a, a0, atol=1e-6)


def _fd(f, x, h=1e-6):
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def _fixed_halfspace(a, g, b):
    """Projection onto {box, g . x <= b} (a fixed half-space) as a function of the proposal a."""
    return project_halfspace(a, g, jnp.dot(g, a), b, -jnp.ones_like(a), jnp.ones_like(a)).action


def test_halfspace_projection_gradients_match_finite_differences_and_the_kink():
    rng = np.random.default_rng(4)
    w = rng.normal(size=N_DIM)
    with jax.enable_x64(True):
        g = jnp.asarray(rng.normal(size=N_DIM))
        a_in = jnp.asarray(rng.uniform(-0.5, 0.5, N_DIM))
        loss = lambda a, b: float(jnp.sum(jnp.asarray(w) * jnp.sin(_fixed_halfspace(a, g, b))))
        grad = lambda a, b: np.asarray(jax.grad(lambda x: jnp.sum(jnp.asarray(w) * jnp.sin(_fixed_halfspace(x, g, b))))(a))
        # active, with some coordinates pushed onto the box; inactive
        for b in (float(g @ a_in) - 1.5, float(g @ a_in) + 0.5):
            np.testing.assert_allclose(grad(a_in, b), _fd(lambda x: loss(jnp.asarray(x), b), np.asarray(a_in)), atol=1e-7)
        # at the kink (g . a = b): the gradient is the one-sided derivative from the safe side,
        # and just outside it is the projected one
        b = float(g @ a_in)
        u = np.asarray(g) / np.linalg.norm(np.asarray(g))
        for x, side in ((np.asarray(a_in), -1.0), (np.asarray(a_in) + 1e-4 * u, 1.0)):
            h = 1e-7
            one_sided = np.array([(loss(jnp.asarray(x + side * 1e-5 * u + h * e), b) -
                                   loss(jnp.asarray(x + side * 1e-5 * u - h * e), b)) / (2 * h) for e in np.eye(N_DIM)])
            np.testing.assert_allclose(grad(jnp.asarray(x), b), one_sided, atol=1e-5)
        # the two sides differ by the removed normal component: the kink is real
        g_in, g_out = grad(a_in, b), grad(a_in + 1e-4 * jnp.asarray(u), b)
        assert np.abs(g_in - g_out).max() > 1e-2


def test_qp_projection_gradient_matches_finite_differences():
    a0, G, c0, tau = _problem(1, 3)
    c0 = 0.2 + 0.5 * c0
    w = np.random.default_rng(7).normal(size=N_DIM)
    with jax.enable_x64(True):
        Gj, cj, tj = jnp.asarray(G), jnp.asarray(c0), jnp.asarray(tau)
        lo, hi = map(jnp.asarray, BOX)
        f = lambda a: jnp.sum(jnp.asarray(w) * jnp.sin(project_qp(a, Gj, cj + Gj @ (a - jnp.asarray(a0)), tj, lo, hi).action))
        g = np.asarray(jax.grad(f)(jnp.asarray(a0)))
        fd = _fd(lambda x: float(f(jnp.asarray(x))), a0, 1e-5)
    active = c0 + G @ (slsqp_projection(a0, G, c0, tau) - a0) > tau - 1e-6
    assert active.any()
    np.testing.assert_allclose(g, fd, atol=2e-4)


def _two_arms(dtype):
    """Two 7-node arms 8 cm apart, bent towards each other's side: their Lk is non-zero."""
    p = physics.RodParams(n_arms=2, n_nodes=7)
    mounts = jnp.asarray([[0.0, 0.0, 0.0], [0.08, 0.0, 0.0]], dtype)
    rod = physics.init_state(p, physics.hanging_bases(mounts))
    a = jnp.zeros((2, p.action_size), dtype)
    a = a.at[0, 0::4].set(0.6).at[0, 1::4].set(0.5).at[1, 0::4].set(-0.6).at[1, 1::4].set(-0.4)
    # extensions away from the initial rest length: the rate limit's |d length| has a kink at 0
    a = a.at[:, 3::4].set(0.3)
    ws = physics.Workspace(lo=-jnp.ones(3, dtype), hi=jnp.ones(3, dtype))
    ob = physics.Obstacles.empty(1, dtype)
    # let them swing into a crossed shape
    rod = jax.jit(lambda r: jax.lax.fori_loop(0, 6, lambda _, r: physics.step(p, r, a, ob, ws)[0], r))(rod)
    return p, rod, a, ob, ws


def test_risk_jacobian_matches_finite_differences_of_the_dynamics_float64():
    with jax.enable_x64(True):
        p0, rod, a, ob, ws = _two_arms(jnp.float64)
        p = lookahead_params(p0, True)            # contact on, as in the environment
        lin = jax.jit(lambda a: linearise(p, rod, a, ob, ws, 1, 1.0))
        r0, J, lk0 = lin(a)
        assert abs(float(lk0[0])) > 1e-3
        # the finite differences of the predicted |Lk| from the same compiled lookahead (its
        # forward value), so that only the program under test is compiled
        fd = _fd(lambda x: float(lin(jnp.asarray(x).reshape(a.shape))[0][0]), np.asarray(a).reshape(-1), 1e-6)
        np.testing.assert_allclose(np.asarray(J[0]), fd, rtol=1e-4, atol=1e-7 * np.abs(fd).max())
        assert float(r0[0]) == pytest.approx(abs(float(lk0[0])), rel=1e-12)


class _Env:
    """The parts of an ArmsEnv the layer reads."""

    def __init__(self, p):
        from tamarl_jax.topology import TopoConfig

        self.p, self.n_arms, self.action_size, self.topo_cfg = p, p.n_arms, p.action_size, TopoConfig()


class _Layout:
    def __init__(self, ob, ws):
        self.obstacles, self.workspace = ob, ws


class _State:
    def __init__(self, rod, layout):
        self.rod, self.layout = rod, layout


jax.tree_util.register_pytree_node(_Layout, lambda l: ((l.obstacles, l.workspace), None), lambda _, c: _Layout(*c))
jax.tree_util.register_pytree_node(_State, lambda s: ((s.rod, s.layout), None), lambda _, c: _State(*c))


@pytest.fixture(scope="module")
def two_arm_case():
    """(env, state, action, r0, predict): the two-arm case with the arms apart (the lookahead
    without contact is the same dynamics, and compiles faster), r0 = |Lk| predicted one control
    step ahead at the action (a1 = 1), and the jitted forward prediction of the pair's Lk."""
    p, rod, a, ob, ws = _two_arms(jnp.float32)
    pl = lookahead_params(p, False)
    predict = jax.jit(lambda act: pair_linking(predict_shapes(pl, rod, act, ob, ws, 1)))
    return _Env(p), _State(rod, _Layout(ob, ws)), a, abs(float(predict(a)[0])), predict


def test_active_layer_meets_the_linearised_bound_monitor_changes_nothing_and_vmaps(two_arm_case):
    from tamarl_jax.safety.project import Projection

    env, es, a, r0, predict = two_arm_case
    # inside the box one control step lowers the linearised risk by at most 0.0044, 5.7 % of
    # r0 = 0.077 (measured): a bound 3 % below r0 is feasible, but not at the proposal
    tau = 0.97 * r0
    pl = lookahead_params(env.p, False)
    ob, ws = es.layout.obstacles, es.layout.workspace
    # a QP whose interior-point iteration failed: counted, and the closed form stands in
    nan_qp = lambda a0, *_: Projection(action=jnp.full_like(a0, jnp.nan), multiplier=jnp.zeros(1, a0.dtype),
                                       violation=jnp.zeros((), a0.dtype))
    mk = lambda qp=project_qp, risk_model=None, **kw: make_layer(
        env, SafetyConfig(**{"mode": "active", "tau": tau, "lookahead_contact": False, **kw}), qp=qp,
        risk_model=risk_model)
    # the barrier condition's bound r(s) + gamma (tau - r(s)) with the pair's current risk r(s)
    r_now = float(jnp.abs(pair_linking(es.rod.x))[0])
    gamma = 0.5
    batch_a = a[None] * jnp.asarray([1.0, 0.0])[:, None, None]
    batch_s = jax.tree.map(lambda x: jnp.broadcast_to(x, (2,) + x.shape), es)

    def run(a, es, batch_a, batch_s):
        # the lookahead's linearisation at a as a linear risk model, for the layers that test
        # the projection logic (one program, one reverse pass each for the two real models)
        r_a, J, lk_a = linearise(pl, es.rod, a, ob, ws, 1, 1.0)

        def linear(a0, _):
            d = J @ (a0.reshape(-1) - a.reshape(-1))
            return r_a + d, J, lk_a + jnp.sign(lk_a) * d

        layers = {"pairs": mk(constraint="pairs"), "tp_linear": mk(risk_model=linear),
                  "monitor": mk(mode="monitor", risk_model=linear),
                  "loose": mk(constraint="pairs", tau=2.0 * r0 + 0.1, risk_model=linear),
                  "barrier": mk(barrier_rate=gamma, tau=r_now + (tau - r_now) / gamma, risk_model=linear),
                  "failing": mk(constraint="pairs", qp=nan_qp, risk_model=linear)}
        # the "tp" layer with its own model (linearise_max), vmapped over two environments
        return {k: f(a, es) for k, f in layers.items()}, jax.vmap(mk())(batch_a, batch_s)

    out, (a_vm, info_vm) = jax.jit(run)(a, es, batch_a, batch_s)
    out["tp"] = jax.tree.map(lambda x: x[0], (a_vm, info_vm))
    assert bool(out["failing"][1].fallback) and not bool(out["pairs"][1].fallback)
    # one pair: the closed form of the maximum's gradient (linearise_max) = that of linearise,
    # and the QP = the closed form
    np.testing.assert_allclose(np.asarray(out["tp_linear"][0]), np.asarray(out["tp"][0]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(out["failing"][0]), np.asarray(out["tp_linear"][0]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(out["pairs"][0]), np.asarray(out["tp"][0]), atol=2e-4)
    # the barrier's bound is tau here: the same projection as the plain "tp" layer
    np.testing.assert_allclose(np.asarray(out["barrier"][0]), np.asarray(out["tp_linear"][0]), atol=2e-5)
    for c in ("tp", "pairs", "barrier"):
        a_act, info = out[c]
        assert float(info.risk) == pytest.approx(r0, rel=1e-4), c
        assert float(info.risk_projected) <= tau + 1e-4 and float(info.violation) <= 1e-4, c
        assert np.all(np.abs(np.asarray(a_act)) <= 1.0)
        assert bool(np.all(info.moved)), c                                 # both arms take part
        # the executed step is safer than the proposal's
        assert float(jnp.max(jnp.abs(predict(a_act)))) < r0, c
    # monitor: a no-op that reports the active layer's intervention
    a_mon, info_m = out["monitor"]
    np.testing.assert_array_equal(np.asarray(a_mon), np.asarray(a))
    assert bool(np.all(info_m.moved))
    np.testing.assert_allclose(np.asarray(info_m.correction), np.asarray(out["tp_linear"][1].correction), rtol=1e-3)
    # a bound above the prediction: the action passes unchanged
    a_l, info_l = out["loose"]
    np.testing.assert_allclose(np.asarray(a_l), np.asarray(a), atol=1e-5)
    assert not bool(np.any(info_l.moved))
    # vmapped: the second environment's zero action is inside the bound, and passes unchanged
    np.testing.assert_array_equal(np.asarray(a_vm[1]), np.zeros_like(np.asarray(a)))
    assert bool(np.all(info_vm.moved[0])) and not bool(np.any(info_vm.moved[1]))


def test_backup_stage_retracts_both_arms_of_a_pair_at_its_bound_and_nothing_else(two_arm_case):
    """constraint "none": no lookahead, only the backup stage on the measured |Lk| of the state.
    Constructed cases: the crossed arms (|Lk| = r_now) under a backup bound below r_now (both
    arms retract), above it (nothing moves), in monitor mode (nothing moves, the backup is
    recorded), and vmapped with a second state whose arm 1 is moved 1 m away (|Lk| ~ 0)."""
    from tamarl_jax.physics.actuation import retract_action

    env, es, a, _, _ = two_arm_case
    r_now = float(jnp.abs(pair_linking(es.rod.x))[0])
    far = _State(es.rod.replace(x=es.rod.x.at[1].add(jnp.asarray([1.0, 0.0, 0.0]))), es.layout)
    assert r_now > 0.05 and float(jnp.abs(pair_linking(far.rod.x))[0]) < 1e-3
    batch_s = jax.tree.map(lambda x, y: jnp.stack([x, y]), es, far)
    mk = lambda tau, mode="active": make_layer(env, SafetyConfig(mode=mode, constraint="none", backup_tau=tau))
    hot, cold, mon = mk(0.5 * r_now), mk(2.0 * r_now), mk(0.5 * r_now, "monitor")

    def run(a):
        jac = lambda layer: jax.jacobian(lambda x: layer(x, es)[0])(a)
        return (hot(a, es), cold(a, es), mon(a, es), jac(hot), jac(cold),
                jax.vmap(hot)(jnp.stack([a, a]), batch_s))

    (a_h, i_h), (a_c, i_c), (a_m, i_m), j_h, j_c, (a_v, i_v) = jax.jit(run)(a)
    retract = np.tile(np.asarray(retract_action(env.p)), (2, 1))
    np.testing.assert_array_equal(np.asarray(a_h), retract)
    assert bool(np.all(i_h.backup)) and bool(np.all(i_h.moved))
    np.testing.assert_allclose(np.asarray(i_h.correction), np.linalg.norm(retract - np.asarray(a), axis=-1), rtol=1e-6)
    assert float(i_h.risk) == pytest.approx(r_now, rel=1e-6)          # a1 = 1: the measured |Lk|
    np.testing.assert_array_equal(np.asarray(a_c), np.asarray(a))
    assert not bool(np.any(i_c.backup)) and not bool(np.any(i_c.moved))
    np.testing.assert_array_equal(np.asarray(a_m), np.asarray(a))      # monitor: a no-op ...
    assert bool(np.all(i_m.backup)) and bool(np.all(i_m.moved))        # ... that records the backup
    # the backed-up arms' executed action does not depend on the proposal; the others' is the proposal
    np.testing.assert_array_equal(np.asarray(j_h), 0.0)
    np.testing.assert_array_equal(np.asarray(j_c).reshape(a.size, a.size), np.eye(a.size))
    np.testing.assert_array_equal(np.asarray(a_v[0]), retract)
    np.testing.assert_array_equal(np.asarray(a_v[1]), np.asarray(a))
    assert bool(np.all(i_v.backup[0])) and not bool(np.any(i_v.backup[1]))


def test_off_mode_passes_actions_through():
    p = physics.RodParams(n_arms=2, n_nodes=7)
    layer = make_layer(_Env(p), SafetyConfig())
    a = jnp.full((2, p.action_size), 0.3)
    out, info = layer(a, None)
    assert out is a and not bool(np.any(info.moved))


@pytest.mark.parametrize("field,value,match", [
    ("tau", -0.1, "safety.tau must be a number in (0, 10)"),
    ("mode", "on", "safety.mode must be one of ['off', 'monitor', 'active']"),
    ("constraint", "all", "safety.constraint must be one of ['tp', 'pairs', 'none']"),
    ("epsilon", 1.5, "safety.epsilon must be a number in [0, 1)"),
    ("horizon", 0, "safety.horizon must be an integer in [1, 8]"),
    ("barrier_rate", 0.0, "safety.barrier_rate must be a number in (0, 1]"),
    ("barrier_rate", 1.5, "safety.barrier_rate must be a number in (0, 1]"),
    ("backup_tau", -0.3, "safety.backup_tau must be null (off) or a number in (0, 10)"),
    ("backup_tau", True, "safety.backup_tau must be null (off) or a number in (0, 10)"),
    ({"constraint": "none", "backup_tau": None}, None,
     'safety.backup_tau must be set (a number in (0, 10)) with constraint "none"'),
])
def test_bad_safety_configs_are_refused(field, value, match):
    kw = field if isinstance(field, dict) else {field: value}
    with pytest.raises(ConfigError, match=match.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[").replace("]", r"\]")):
        SafetyConfig(**kw)


def test_train_config_refuses_unknown_and_bad_safety_fields():
    from tamarl_jax.train.config import TrainConfigError, from_dict, to_dict

    with pytest.raises(TrainConfigError, match="unknown field safety.gain"):
        from_dict({"safety": {"gain": 1}})
    with pytest.raises(TrainConfigError, match="safety.mode must be one of"):
        from_dict({"safety": {"mode": "bogus"}})
    m, r = from_dict({"safety": {"mode": "active", "tau": 0.3}})
    assert m.safety == SafetyConfig(mode="active", tau=0.3)
    assert from_dict({"safety": {"backup_tau": None}})[0].safety.backup_tau is None   # YAML null: off
    with pytest.raises(TrainConfigError, match="safety.backup_tau must be null"):
        from_dict({"safety": {"backup_tau": 12}})
    assert from_dict(to_dict(m, r)) == (m, r)
    assert dataclasses.replace(m.safety, mode="off").for_evaluation().mode == "monitor"
