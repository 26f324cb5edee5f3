"""The constraint of PPO-Lagrangian (``algos.cost``): the step costs on constructed status
sequences, the Lagrange multiplier's direction against its budget (dual ascent and PID, each
with its mirror image), the combined advantage, and the cost critic regressing a constructed
cost."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax.algos import cost as C
from tamarl_jax.checks import ConfigError

SAFE, WARNING, ENTANGLED = 0, 1, 2


def test_step_costs_count_events_and_unsafe_steps():
    """An entanglement event is a step into ENTANGLED from another status; 'warning' costs every
    step that ends above SAFE."""
    before = jnp.asarray([SAFE, WARNING, ENTANGLED, ENTANGLED, SAFE])
    after = jnp.asarray([ENTANGLED, ENTANGLED, ENTANGLED, WARNING, WARNING])
    np.testing.assert_array_equal(C.step_costs(before, after, "entangle"), [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(C.step_costs(before, after, "warning"), [1, 1, 1, 1, 1])


def test_held_costs_sum_the_live_control_steps():
    """A held transition's cost sums its live control steps; a frozen step after the episode's
    end adds nothing."""
    start = jnp.asarray([SAFE, SAFE])
    statuses = jnp.asarray([[ENTANGLED, SAFE], [SAFE, ENTANGLED], [ENTANGLED, ENTANGLED]])  # (repeat 3, E 2)
    live = jnp.asarray([[True, True], [True, True], [True, False]])
    np.testing.assert_array_equal(C.held_costs(start, statuses, live, "entangle"), [2, 1])


def test_episode_cost_scales_the_mean_per_control_step():
    """J_c = mean cost per control step x control steps of an episode: 2 events in 4 transitions
    of 2 control steps each is 0.25 per step, 25 per episode of 100 steps."""
    costs = jnp.asarray([[1.0], [0.0], [1.0], [0.0]])
    assert float(C.episode_cost(costs, 2, 100)) == pytest.approx(25.0)
    # a transition that was not stored (NaN) is left out of the mean
    with_gap = jnp.concatenate([costs, jnp.full((1,) + costs.shape[1:], jnp.nan)])
    assert float(C.episode_cost(with_gap, 2, 100)) == pytest.approx(25.0)


@pytest.mark.parametrize("multiplier", ["dual", "pid"])
@pytest.mark.parametrize("above", [True, False])
def test_multiplier_rises_above_budget_and_falls_below(multiplier, above):
    """From a positive lambda (3 updates at twice the budget), lambda keeps rising while the
    measured cost stays above its budget and falls to 0 while it stays at 0, for dual ascent and
    for the PID controller; the mirror-image cases are the two values of ``above``."""
    cfg = C.CostConfig(kind="entangle", budget=1.0, multiplier=multiplier, lr=0.1, kp=0.2, ki=0.1, kd=0.0)
    m = C.Multiplier.init(cfg)
    for _ in range(3):
        m = C.update_multiplier(cfg, m, jnp.float32(2.0))
    values = [float(m.value)]
    for _ in range(8):
        m = C.update_multiplier(cfg, m, jnp.float32(2.0 if above else 0.0))
        values.append(float(m.value))
    assert values[0] > 0
    steps = np.diff(values)
    if above:
        assert np.all(steps > 0), values
    else:
        assert np.all(steps <= 0) and steps[0] < 0 and values[-1] < 1e-6, values


def test_dual_step_is_lr_times_the_excess():
    """Dual ascent: lambda' = max(0, lambda + lr (J_c - d)), a hand computation."""
    cfg = C.CostConfig(kind="entangle", budget=0.5, multiplier="dual", lr=0.2, init=0.3)
    m = C.update_multiplier(cfg, C.Multiplier.init(cfg), jnp.float32(1.5))
    assert float(m.value) == pytest.approx(0.3 + 0.2 * 1.0)
    m = C.update_multiplier(cfg, m, jnp.float32(-10.0))
    assert float(m.value) == 0.0


def test_pid_terms_by_hand():
    """PID: lambda = max(0, kp e + ki I + kd max(0, e_s - e_s_prev)), I = max(0, I + e),
    e_s = d_smooth e_s_prev + (1 - d_smooth) e."""
    cfg = C.CostConfig(kind="entangle", budget=1.0, multiplier="pid", kp=0.5, ki=0.25, kd=2.0, d_smooth=0.5)
    m = C.update_multiplier(cfg, C.Multiplier.init(cfg), jnp.float32(3.0))  # e = 2, I = 2, e_s = 1
    assert float(m.value) == pytest.approx(0.5 * 2 + 0.25 * 2 + 2.0 * 1.0)
    m = C.update_multiplier(cfg, m, jnp.float32(2.0))  # e = 1, I = 3, e_s = 1: no rise
    assert float(m.value) == pytest.approx(0.5 * 1 + 0.25 * 3)


def test_budget_direction():
    """A larger budget gives a smaller multiplier for the same measured cost."""
    vals = []
    for budget in (0.5, 1.0, 1.5):
        cfg = C.CostConfig(kind="entangle", budget=budget, multiplier="dual", lr=0.1)
        m = C.Multiplier.init(cfg)
        for _ in range(3):
            m = C.update_multiplier(cfg, m, jnp.float32(2.0))
        vals.append(float(m.value))
    assert vals[0] > vals[1] > vals[2] > 0


def test_nan_cost_leaves_the_multiplier():
    cfg = C.CostConfig(kind="entangle", multiplier="pid")
    m = C.update_multiplier(cfg, C.Multiplier.init(cfg), jnp.float32(2.0))
    m2 = C.update_multiplier(cfg, m, jnp.float32(jnp.nan))
    for a, b in zip(jax.tree.leaves(m), jax.tree.leaves(m2)):
        assert float(a) == float(b)


def test_combined_advantage():
    """(A_r - lambda A_c) / (1 + lambda); lambda 0 leaves A_r."""
    a_r, a_c = jnp.asarray([1.0, -2.0]), jnp.asarray([3.0, 1.0])
    np.testing.assert_allclose(C.combined_advantage(a_r, a_c, 0.0), a_r)
    np.testing.assert_allclose(C.combined_advantage(a_r, a_c, 1.0), [(1 - 3) / 2, (-2 - 1) / 2])


@pytest.mark.parametrize("field,value", [("kind", "tangles"), ("budget", -1.0), ("multiplier", "pi"), ("lr", -0.1),
                                         ("kp", 1e4), ("d_smooth", 1.0), ("gamma", 0.0), ("critic_lr", 0.0),
                                         ("init", float("nan"))])
def test_cost_fields_are_validated(field, value):
    with pytest.raises(ConfigError, match=rf"cost\.{field} must be"):
        C.CostConfig(**{field: value})


def test_cost_critic_regresses_a_constructed_cost():
    """The cost critic's fit (``on_policy._fit_cost``) on a rollout whose cost return is a known
    function of the observation (here its first entry squared) drives the regression error
    far below the target's variance, and the multiplier moves by the measured J_c."""
    from tamarl_jax.algos import networks as nets
    from tamarl_jax.algos.on_policy import COST_CRITIC_KEY, CostState, MAPPOConfig, _fit_cost

    t, e, n, o, g = 8, 16, 2, 3, 4
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    obs = jax.random.normal(k1, (t, e, n, o))
    gs = jnp.broadcast_to(jax.random.normal(k2, (t, e, g))[:, :, None], (t, e, n, g))
    costs = jnp.full((t, e), 0.5)
    target = jnp.square(obs[..., 0])
    flat = lambda x: x.reshape((t * e * n,) + x.shape[3:])
    cfg = MAPPOConfig(epochs=20, minibatch_size=32, cost=C.CostConfig(kind="entangle", critic_lr=3e-3,
                                                                      multiplier="dual", budget=0.0, lr=0.1))
    critic = nets.Critic(hidden=(32, 32))
    import optax
    tx = optax.adam(cfg.cost.critic_lr)
    p = critic.init(jax.random.PRNGKey(1), gs[0, 0, :1], obs[0, 0, :1])
    params = {COST_CRITIC_KEY: p}
    state = CostState(opt_state=tx.init(p), multiplier=C.Multiplier.init(cfg.cost))
    fit = jax.jit(lambda prm, st, k: _fit_cost(cfg, critic, tx, prm, st, flat(obs), flat(gs), flat(target), costs, k,
                                               10))
    errs = []
    for i in range(6):
        params, state, info = fit(params, state, jax.random.PRNGKey(10 + i))
        errs.append(float(info["cost_value_loss"]))
    v = critic.apply(params[COST_CRITIC_KEY], gs, obs)
    mse = float(jnp.mean(jnp.square(v - target)))
    assert mse < 0.1 * float(jnp.var(target)), (mse, errs)
    # J_c = 0.5 per transition of 1 control step x 10 steps = 5; lambda = 6 x 0.1 x 5 after 6 updates
    assert float(info["cost_episode"]) == pytest.approx(5.0)
    assert float(state.multiplier.value) == pytest.approx(6 * 0.1 * 5.0, rel=1e-5)


# ---------------------------------------------------------------- the off-policy families' constraint

def test_off_policy_cost_critic_regresses_a_constructed_cost():
    """Q_c's TD step on terminal transitions (no bootstrap) regresses a known cost of the
    global state: the loss falls to a small share of its start, and the TD target of a
    non-terminal transition adds gamma times the target critic's value (by hand)."""
    import optax

    from tamarl_jax.algos import cost_q as CQ

    b, n, o, g, a = 256, 2, 3, 4, 2
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    gs, obs, act = jax.random.normal(k[0], (b, g)), jax.random.normal(k[1], (b, n, o)), jax.random.uniform(k[2], (b, n, a))
    cost = (gs[:, 0] > 0).astype(jnp.float32)
    critic, _ = CQ.networks((64, 64))
    p = critic.init(k[3], gs[:1], obs[:1], act[:1])
    tx = optax.adam(3e-3)
    loss = lambda cp, tp, nd: CQ.td_loss(critic, cp, tp, gs, obs, act, cost, nd, gs, obs, act, 0.9)
    terminal = jnp.zeros(b)

    @jax.jit
    def fit(p):
        def step(c, _):
            p, o = c
            g_ = jax.grad(loss)(p, p, terminal)
            u, o = tx.update(g_, o, p)
            return (optax.apply_updates(p, u), o), None
        return jax.lax.scan(step, (p, tx.init(p)), None, 300)[0][0]

    start = float(loss(p, p, terminal))
    fitted = fit(p)
    assert float(loss(fitted, fitted, terminal)) < 0.05 * start
    q = critic.apply(fitted, gs, obs, act)[..., 0]
    by_hand = jnp.mean(jnp.square(q - (cost[:, None] + 0.9 * q)))
    assert float(loss(fitted, fitted, jnp.ones(b))) == pytest.approx(float(by_hand), rel=1e-5)


def test_lagrangian_actor_objective_by_hand_and_its_direction():
    """(L + lambda P) / (1 + lambda) by hand; with a cost critic that charges positive actions,
    the penalty's gradient lowers the action, and lambda 0 leaves the family's loss alone."""
    from tamarl_jax.algos import cost_q as CQ

    assert float(CQ.lagrangian(jnp.float32(2.0), jnp.float32(5.0), jnp.float32(3.0))) == pytest.approx((2 + 15) / 4)
    assert float(CQ.lagrangian(jnp.float32(2.0), jnp.float32(5.0), jnp.float32(0.0))) == 2.0
    b, n, o, g, a = 8, 2, 3, 4, 1
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    gs, obs = jax.random.normal(k[0], (b, g)), jax.random.normal(k[1], (b, n, o))
    critic, own = CQ.networks((16,))
    p = critic.init(k[2], gs[:1], obs[:1], jnp.zeros((1, n, a)))
    # a cost critic whose value is the sum of the joint action (the last layer reads the action
    # inputs only; the per-agent input is [s, o_j, a_1 .. a_N])
    w_in = np.zeros_like(p["params"]["MLP_0"]["Dense_0"]["kernel"])
    w_in[g + o:, 0] = 1.0
    p = jax.tree.map(jnp.asarray, {"params": {"MLP_0": {"Dense_0": {"kernel": w_in, "bias": np.zeros(16, np.float32)},
                                                         "Dense_1": {"kernel": np.eye(16, 1, dtype=np.float32),
                                                                     "bias": np.zeros(1, np.float32)}}}})
    stored = jnp.full((b, n, a), 0.5)
    pen = lambda act: CQ.penalty(own, p, gs, obs, stored, act)
    assert float(pen(jnp.full((b, n, a), 0.5))) == pytest.approx(1.0, rel=1e-6)  # relu(0.5 + 0.5)
    grad = jax.grad(pen)(jnp.full((b, n, a), 0.2))
    assert np.all(np.asarray(grad) > 0)  # descending the penalty lowers every arm's action
    mirror = jax.grad(lambda act: CQ.lagrangian(jnp.sum(act), pen(act), jnp.float32(0.0)))(jnp.full((b, n, a), 0.2))
    np.testing.assert_allclose(np.asarray(mirror), 1.0)

