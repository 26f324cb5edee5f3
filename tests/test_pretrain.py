"""The demonstration warm start (``algos.pretrain``) and the intervention regulariser, on
constructed data with known answers: the demonstrator's returns by hand, behaviour cloning
lowering the action error on a fixed batch (more epochs, lower error), the critic regressing
constructed returns, the DAPG term's weight and value, the regulariser's value by hand, and every
new config field's validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos import pretrain as PT
from tamarl_jax.algos.losses import intervention_regulariser
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.checks import ConfigError
from tamarl_jax.safety import SafetyConfig


def test_returns_by_hand():
    """G_t = r_t + gamma_t (1 - done_t) G_t+1 from G_T = 0; valid up to the last episode end."""
    reward = jnp.asarray([[1.0], [2.0], [4.0], [8.0]])[:, :, None]  # (T 4, E 1, N 1)
    done = jnp.asarray([[0.0], [1.0], [0.0], [0.0]])
    gamma = jnp.full((4, 1), 0.5)
    ret, valid = PT.returns(reward, done, gamma)
    np.testing.assert_allclose(ret[:, 0, 0], [1 + 0.5 * 2, 2, 4 + 0.5 * 8, 8])
    np.testing.assert_array_equal(valid[:, 0], [1, 1, 0, 0])


def _demos(b=512, n=2, o=6, a=3, seed=0):
    """Demonstrations whose action is a smooth known function of the observation."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs = jax.random.normal(k1, (b, n, o))
    w = jax.random.normal(k2, (o, a)) * 0.5
    gs = jax.random.normal(k3, (b, 4))
    ret = jnp.broadcast_to(jnp.sin(gs[:, :1]) * 2.0, (b, n))
    return PT.Demos(obs=obs, global_state=gs, action=jnp.tanh(obs @ w), ret=ret, valid=jnp.ones((b,)),
                    weight=jnp.ones((b,)))


def _actor(o=6, a=3):
    actor = nets.Actor(a, hidden=(64, 64), init_log_std=-1.0)
    return actor, actor.init(jax.random.PRNGKey(1), jnp.zeros((1, o)))


def test_cloning_lowers_the_action_error():
    """Cloning on a fixed batch lowers the squared action error to the demonstrator (the reported
    errors are those of the parameters before and after); 20 epochs lower it further than 2
    (the knob's direction); the log std keeps its initial value."""
    demos = _demos()
    actor, p = _actor()
    after = {}
    for epochs in (2, 20):
        cfg = PT.PretrainConfig(demonstrator="reach", envs=8, decisions=64, epochs=epochs, minibatch_size=64, lr=3e-3)
        params, info = PT.clone(actor.apply, None, {"actor": p}, ValueNorm.init(), demos, cfg, 1.0,
                                jax.random.PRNGKey(2))
        before = float(info["pretrain_bc_error_start"])
        after[epochs] = float(info["pretrain_bc_error"])
        assert before == pytest.approx(float(PT.bc_error(actor.apply, p, demos.obs, demos.action)), rel=1e-5)
        assert after[epochs] == pytest.approx(float(PT.bc_error(actor.apply, params["actor"], demos.obs, demos.action)),
                                              rel=1e-4)
        np.testing.assert_array_equal(params["actor"]["params"]["log_std"], p["params"]["log_std"])
    assert after[2] < 0.5 * before and after[20] < 0.1 * after[2], (before, after)


def test_cloning_fits_the_critic_to_the_returns():
    """With a critic, its normalised values regress the demonstrator's returns (a known function
    of the global state) over the valid transitions."""
    demos = _demos()
    actor, p = _actor()
    critic = nets.Critic(hidden=(64, 64))
    pc = critic.init(jax.random.PRNGKey(3), demos.global_state[:1], demos.obs[:1, 0])
    vn = ValueNorm.init().update(demos.ret)
    values = lambda prm, gs, obs: critic.apply(prm["critic"], jnp.broadcast_to(gs[:, None], obs.shape[:2] + gs.shape[1:]),
                                               obs)
    cfg = PT.PretrainConfig(demonstrator="reach", envs=8, decisions=64, epochs=30, minibatch_size=64, lr=3e-3)
    _, info = jax.jit(lambda a, c: PT.clone(actor.apply, values, {"actor": a, "critic": c}, vn, demos, cfg, 1.0,
                                            jax.random.PRNGKey(4)))(p, pc)
    assert float(info["pretrain_value_loss"]) < 0.05 * float(info["pretrain_value_loss_start"]) + 0.01


def test_dapg_term_by_hand():
    """The DAPG term is aux_coef * aux_decay ** update times the cloning error on the drawn part
    of the recording (the RL minibatch is not read)."""
    from tamarl_jax.algos.on_policy import _dapg

    demos = _demos(b=64)
    actor, p = _actor()
    cfg = PT.PretrainConfig(demonstrator="reach", envs=8, decisions=8, minibatch_size=8, aux_coef=2.0, aux_decay=0.5,
                            aux_batch=64)
    loss, weight = _dapg(cfg, actor.apply, {"actor": p}, demos, jnp.int32(3), jax.random.PRNGKey(0), None)
    assert float(weight) == pytest.approx(2.0 * 0.5 ** 3)
    expect = 2.0 * 0.5 ** 3 * float(PT.bc_error(actor.apply, p, demos.obs, demos.action))
    assert float(loss({"actor": p}, None)) == pytest.approx(expect, rel=1e-5)


def test_intervention_regulariser_by_hand():
    """mean_b m_b ||tanh(mu_b) - a_exec_b||^2: with tanh(mu) = (0, 0.5), (0.5, 0) and executed
    (1, 0.5), (0.5, 0), moved shares 0.5 and 1: (0.5 * 1 + 1 * 0) / 2 = 0.25."""
    mean = jnp.arctanh(jnp.asarray([[0.0, 0.5], [0.5, 0.0]]))
    a_exec = jnp.asarray([[1.0, 0.5], [0.5, 0.0]])
    moved = jnp.asarray([0.5, 1.0])
    assert float(intervention_regulariser(mean, a_exec, moved)) == pytest.approx(0.25, rel=1e-6)
    assert float(intervention_regulariser(mean, a_exec, jnp.zeros(2))) == 0.0


@pytest.mark.parametrize("field,value", [("demonstrator", "expert"), ("backup_tau", 0.0), ("envs", 0),
                                         ("decisions", 1.5), ("rounds", 0), ("rounds", 11), ("epochs", 0), ("minibatch_size", 7), ("lr", 0.0),
                                         ("critic", 1), ("aux_coef", -1.0), ("aux_decay", 0.0),
                                         ("aux_batch", 10**6)])
def test_pretrain_fields_are_validated(field, value):
    with pytest.raises(ConfigError, match=rf"pretrain\.{field} must be"):
        PT.PretrainConfig(**{field: value})


@pytest.mark.parametrize("fields,name", [({"learn_from": "both"}, "learn_from"),
                                         ({"learn_from": "executed"}, "learn_from"),
                                         ({"intervention_coef": 0.1}, "intervention_coef"),
                                         ({"intervention_coef": -1.0}, "intervention_coef"),
                                         ({"dual_clip": 1.05}, "dual_clip"),
                                         ({"learn_from": "executed", "safety": SafetyConfig(mode="active")},
                                          "dual_clip")])
def test_safety_learning_fields_are_validated(fields, name):
    """learn_from and intervention_coef take their ranges, and need an active layer."""
    from tamarl_jax.algos.on_policy import MAPPOConfig

    with pytest.raises(ConfigError, match=rf"mappo\.{name} must be"):
        MAPPOConfig(**fields).validate()


def test_sections_belong_to_the_on_policy_family():
    """pretrain: and cost: load into the on-policy config; pretrain: is refused for an
    off-policy algorithm (not silently ignored), whose config takes cost: (SAC-Lagrangian); an
    unknown field names its section."""
    from tamarl_jax.train.config import from_dict

    mcfg, _ = from_dict({"algo": "ta_mappo", "pretrain": {"demonstrator": "reach"}, "cost": {"kind": "warning"}})
    assert mcfg.pretrain.demonstrator == "reach" and mcfg.cost.kind == "warning"
    assert from_dict({"algo": "ta_masac", "cost": {"kind": "entangle", "budget": 0.1}})[0].cost.budget == 0.1
    with pytest.raises(ConfigError, match="pretrain: is not a setting of algo 'maddpg'"):
        from_dict({"algo": "maddpg", "pretrain": {"demonstrator": "reach"}})
    with pytest.raises(ConfigError, match="cost.*budgt.*did you mean.*budget"):
        from_dict({"algo": "ta_mappo", "cost": {"budgt": 1.0}})


def test_dual_clip_by_hand_and_the_cap_changes_no_gradient():
    """Dual-clip PPO: with A < 0 the objective is max(min(r A, clip(r) A), c A); past c it is
    flat in r, so the ratio computed as min(r, c) gives the same loss and gradient as the
    uncapped one (a constructed log-probability far past log c)."""
    from tamarl_jax.algos.losses import clipped_surrogate, policy_terms

    adv = jnp.asarray([-1.0, 1.0, -1.0, 1.0])  # normalised to itself (mean 0, std 1)
    ratio = jnp.asarray([5.0, 5.0, 2.0, 0.5])
    c, eps = 3.0, 0.1
    want = -np.mean([max(min(5 * -1, 1.1 * -1), 3 * -1), min(5.0, 1.1), min(2 * -1, 1.1 * -1), min(0.5, 0.9)])
    assert float(clipped_surrogate(ratio, adv, eps, dual_clip=c)) == pytest.approx(want, rel=1e-6)
    actor, p = _actor(o=2, a=1)
    obs = jnp.ones((4, 2))
    u = jnp.full((4, 1), 2.0)
    mean, log_std = actor.apply(p, obs)
    lp = nets.squashed_log_prob(mean, log_std, u)
    old = lp - jnp.asarray([30.0, 30.0, 0.5, -0.5])  # two ratios of e^30: far past c, one each side
    loss = lambda prm, cap: policy_terms(actor, prm, obs, u, old, adv, eps, dual_clip=cap)[0]
    g_cap = jax.grad(lambda prm: loss(prm, c))(p)
    info = policy_terms(actor, p, obs, u, old, adv, eps, dual_clip=c)[2]
    assert float(info["ratio_capped"]) == 0.5

    def uncapped(prm):  # the same objective with the ratio taken as it is
        m, ls = actor.apply(prm, obs)
        r = jnp.exp(nets.squashed_log_prob(m, ls, u) - old)
        return clipped_surrogate(r, adv, eps, dual_clip=c)

    g_ref = jax.grad(uncapped)(p)
    for a, b in zip(jax.tree.leaves(g_cap), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_cloning_targets_stay_inside_the_action_box():
    """Targets on the box's edge are cloned at |a| = 0.99 and counted."""
    a, share = PT.bounded_targets(jnp.asarray([1.0, -1.0, 0.5, -0.995]))
    np.testing.assert_allclose(a, [0.99, -0.99, 0.5, -0.99])
    assert float(share) == 0.75


def test_dagger_rounds_lower_the_error_on_the_clones_own_states():
    """rounds' direction (DAgger): a constructed recorder whose demonstrator visits one region of
    observations and whose clone visits another, labelled by the same known demonstrator. One
    round clones the first region only, so the clone's error on its own region stays large; a
    second round records that region, and the error there falls to a fraction. The buffer holds
    rounds * (rows of one round) weighted rows either way."""
    import dataclasses

    from tamarl_jax.algos.on_policy import MAPPOConfig, _warm_start

    base = _demos(b=256)
    shifted = base.replace(obs=base.obs + 3.0)  # the clone's region: far from the demonstrator's
    w = jax.random.normal(jax.random.PRNGKey(7), (6, 3)) * 0.5
    label = lambda obs: PT.bounded_targets(jnp.tanh(jnp.sin(obs) @ w))[0]
    region = lambda by_clone: shifted.obs if by_clone else base.obs

    def record(key, params, by_clone):
        obs = jnp.where(by_clone, shifted.obs, base.obs)
        return base.replace(obs=obs, action=label(obs)), {"episodes": 4, "completion": 0.5, "nonfinite_rewards": 0,
                                                           "reset_pool_reused": 0, "targets_at_bound": 0}

    actor, p = _actor()
    err = {}
    for rounds in (1, 2):
        pc = PT.PretrainConfig(demonstrator="reach", envs=4, decisions=64, rounds=rounds, epochs=40,
                               minibatch_size=64, lr=3e-3, critic=False)
        cfg = dataclasses.replace(MAPPOConfig(obs_norm=False), pretrain=pc)
        params, _, buf, _ = jax.jit(lambda prm: _warm_start(cfg, record, actor.apply, None, {"actor": prm},
                                                            ValueNorm.init(), jax.random.PRNGKey(8)))(p)
        assert buf.weight.shape[0] == rounds * 256 and float(jnp.sum(buf.weight)) == rounds * 256
        err[rounds] = float(PT.bc_error(actor.apply, params["actor"], region(True), label(region(True))))
    assert err[2] < 0.3 * err[1], err


def test_intervention_coef_pulls_the_mean_to_the_executed_action():
    """intervention_coef's direction: the advantages reward the action opposite to the executed
    one and penalise the executed one, so the surrogate pulls the mean away from a_exec and the regulariser pulls it back.
    After one update the regulariser's value falls as the coefficient grows (0, 1, 10); with 0
    it rises above its start."""
    import dataclasses

    import optax

    from tamarl_jax.algos.mappo import ppo_loss, ppo_update
    from tamarl_jax.algos.on_policy import Batch, MAPPOConfig

    b = 128
    cfg0 = MAPPOConfig(hidden=(16,), epochs=4, minibatch_size=32, lr=3e-3, ent_coef=0.0,
                       safety=SafetyConfig(mode="active", constraint="none"))
    actor, critic = nets.Actor(2, hidden=cfg0.hidden), nets.Critic(hidden=cfg0.hidden)
    key = jax.random.PRNGKey(11)
    obs = jax.random.normal(key, (b, 3))
    gs = jax.random.normal(jax.random.fold_in(key, 1), (b, 4))
    params = {"actor": actor.init(key, obs[:1]), "critic": critic.init(key, gs[:1], obs[:1])}
    mean, log_std = actor.apply(params["actor"], obs)
    # stored actions -0.5 (advantage +1) and +0.5 (advantage -1), the executed action +0.5
    sign = jnp.where(jnp.arange(b) % 2 == 0, 1.0, -1.0)
    u = jnp.broadcast_to(jnp.arctanh(-0.5 * sign)[:, None], (b, 2))
    batch = Batch(obs=obs, global_state=gs, u=u, log_prob=nets.squashed_log_prob(mean, log_std, u),
                  value_raw=critic.apply(params["critic"], gs, obs), advantage=sign, target=jnp.zeros(b),
                  status=jnp.zeros(b, jnp.int32), next_status=jnp.zeros(b, jnp.int32),
                  a_exec=jnp.full((b, 2), 0.5), moved=jnp.ones(b))
    reg = lambda prm: float(intervention_regulariser(actor.apply(prm["actor"], obs)[0], batch.a_exec, batch.moved))
    start, after = reg(params), {}
    for coef in (0.0, 1.0, 10.0):
        cfg = dataclasses.replace(cfg0, intervention_coef=coef)
        tx = optax.adam(cfg.lr)
        new, _, info = ppo_update(cfg, actor, critic, tx, params, tx.init(params), ValueNorm.init(), batch,
                                  jax.random.PRNGKey(12))
        after[coef] = reg(new)
        if coef > 0:
            assert float(ppo_loss(params, cfg, actor, critic, ValueNorm.init(), batch)[1]["intervention_loss"]) \
                == pytest.approx(start, rel=1e-5)
    assert after[0.0] > start and after[1.0] < after[0.0] and after[10.0] < after[1.0], (start, after)
