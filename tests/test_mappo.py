"""MAPPO / TA-MAPPO: GAE, squashed-Gaussian log-probs, value normalisation, config validation,
learning on a synthetic bandit, and a tiny seed-vmapped training run on the real env."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from tamarl_jax.algos import MAPPOConfig, ValueNorm, gae, squashed_log_prob
from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.mappo import ppo_loss, ppo_update
from tamarl_jax.algos.on_policy import Batch
from tamarl_jax.algos.on_policy import optimizer as _optimizer
from tamarl_jax.algos.registry import config_for
from tamarl_jax.checks import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")


def gae_reference(r, v, d, g, last, lam):
    t_len = r.shape[0]
    adv = np.zeros_like(r)
    acc = np.zeros_like(last)
    for t in reversed(range(t_len)):
        nv = last if t == t_len - 1 else v[t + 1]
        nd = 1.0 - d[t]
        delta = r[t] + g[t] * nv * nd - v[t]
        acc = delta + g[t] * lam * nd * acc
        adv[t] = acc
    return adv, adv + v


def test_gae_matches_numpy_loop_with_dones_and_per_step_gammas():
    rng = np.random.default_rng(0)
    t, e, n = 7, 3, 2
    r = rng.normal(size=(t, e, n)).astype(np.float32)
    v = rng.normal(size=(t, e, n)).astype(np.float32)
    d = (rng.random((t, e, n)) < 0.3).astype(np.float32)
    g = rng.choice([0.99, 0.95, 0.90], size=(t, e, n)).astype(np.float32)
    last = rng.normal(size=(e, n)).astype(np.float32)
    adv, ret = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(d), jnp.asarray(g), jnp.asarray(last), 0.95)
    ref_adv, ref_ret = gae_reference(r, v, d, g, last, 0.95)
    np.testing.assert_allclose(np.asarray(adv), ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ref_ret, rtol=1e-5, atol=1e-5)


def test_gae_hand_computed_two_steps():
    r = jnp.array([1.0, 2.0])
    v = jnp.array([0.5, 0.25])
    adv, _ = gae(r, v, jnp.array([0.0, 1.0]), jnp.array([0.9, 0.5]), jnp.array(10.0), 0.5)
    a1 = 2.0 - 0.25
    a0 = (1.0 + 0.9 * 0.25 - 0.5) + 0.9 * 0.5 * a1
    np.testing.assert_allclose(np.asarray(adv), [a0, a1], rtol=1e-6)
    adv, _ = gae(r, v, jnp.zeros(2), jnp.array([0.9, 0.5]), jnp.array(10.0), 0.0)
    np.testing.assert_allclose(np.asarray(adv), [1.0 + 0.9 * 0.25 - 0.5, 2.0 + 0.5 * 10.0 - 0.25], rtol=1e-6)


def test_squashed_log_prob_matches_numerical_density():
    mean = np.array([0.3, -0.8, 1.2], np.float64)
    log_std = np.array([-0.5, 0.2, -1.0], np.float64)
    u = np.array([0.1, -1.5, 1.0], np.float64)
    a = np.tanh(u)
    h = 1e-5
    s = np.exp(log_std)
    cdf = lambda x: norm.cdf((np.arctanh(x) - mean) / s)
    density = (cdf(a + h) - cdf(a - h)) / (2 * h)
    ref = np.sum(np.log(density))
    got = squashed_log_prob(jnp.asarray(mean, jnp.float32), jnp.asarray(log_std, jnp.float32), jnp.asarray(u, jnp.float32))
    np.testing.assert_allclose(float(got), ref, rtol=1e-4, atol=1e-4)


def test_squashed_log_prob_is_finite_at_saturation():
    """At |u| = 12, tanh(u) rounds to +-1 in float32; the log-prob from u stays exact:
    log(1 - tanh(u)^2) = 2 (log 2 - |u| - log1p(exp(-2|u|)))."""
    u = np.array([12.0, -12.0])
    lp = squashed_log_prob(jnp.zeros(2), jnp.zeros(2), jnp.asarray(u, jnp.float32))
    ref = np.sum(norm.logpdf(u) - 2 * (np.log(2.0) - np.abs(u) - np.log1p(np.exp(-2 * np.abs(u)))))
    np.testing.assert_allclose(float(lp), ref, rtol=1e-5)


def test_value_norm_is_the_debiased_exponential_moment_and_round_trips():
    """After batches x_1..x_k the mean is sum_i b^(k-i) (1-b) mean(x_i) / (1 - b^k), the same for
    the mean square; a missing debias (or beta applied the wrong way) fails at 1e-6."""
    beta = 0.9
    vn = ValueNorm.init(beta=beta)
    assert float(vn.normalize(jnp.array(5.0))) == 5.0  # (0, 1) before the first update
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0 + i, 2.0, size=50) for i in range(3)]
    for i, x in enumerate(batches, start=1):
        vn = vn.update(jnp.asarray(x, jnp.float32))
        w = np.array([beta ** (i - j) * (1 - beta) for j in range(1, i + 1)]) / (1 - beta ** i)
        mean = sum(wj * xb.mean() for wj, xb in zip(w, batches))
        mean_sq = sum(wj * np.mean(xb ** 2) for wj, xb in zip(w, batches))
        m, s = vn.stats()
        np.testing.assert_allclose(float(m), mean, rtol=1e-5)
        np.testing.assert_allclose(float(s), np.sqrt(mean_sq - mean ** 2), rtol=1e-5)
    y = jnp.array([-1.0, 0.0, 7.5])
    np.testing.assert_allclose(np.asarray(vn.normalize(y)), (np.asarray(y) - float(m)) / float(s), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(vn.denormalize(vn.normalize(y))), np.asarray(y), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("field,value", [("clip_eps", 1.5), ("lr", -1.0), ("num_envs", 0), ("gamma", 0.0),
                                         ("hidden", ()), ("dynamic_discount", "yes"), ("time_limit", "never")])
def test_config_rejects_bad_fields_naming_them(field, value):
    with pytest.raises(ConfigError, match=f"mappo.{field}"):
        dataclasses.replace(MAPPOConfig(), **{field: value}).validate()


def test_config_defaults_are_ta_mappo():
    from tamarl_jax.algos.registry import get

    assert MAPPOConfig().algo == "ta_mappo"
    assert {k: getattr(MAPPOConfig(), k) for k in get("ta_mappo").switches} == get("ta_mappo").switches


def test_config_presets_and_batch_divisibility():
    assert MAPPOConfig().lr == 1e-4 and MAPPOConfig().gamma == 0.99 and MAPPOConfig().gae_lambda == 0.95
    assert MAPPOConfig().clip_eps == 0.10 and MAPPOConfig().minibatch_size == 128
    plain = config_for("mappo")
    assert not (plain.topology_state or plain.topology_reward or plain.dynamic_discount)
    ta = config_for("ta_mappo")
    assert ta.topology_state and ta.topology_reward and ta.dynamic_discount
    with pytest.raises(ConfigError, match="algo"):
        config_for("qmix")
    cfg = MAPPOConfig(num_envs=3, rollout_len=5, minibatch_size=128)
    with pytest.raises(ConfigError, match="mappo.minibatch_size must divide .* = 60"):
        cfg.check_batch(4)
    assert MAPPOConfig(num_envs=8, rollout_len=32).check_batch(4) == 8


def test_ppo_update_moves_policy_toward_rewarded_action():
    """One-step episodes with reward -|tanh(u) - a*|^2: repeated PPO updates must bring the
    deterministic action tanh(mu) close to a* and raise the mean reward."""
    a_star = jnp.array([0.6, -0.4, 0.2], jnp.float32)
    cfg = MAPPOConfig(lr=3e-3, epochs=4, minibatch_size=64, hidden=(16,), init_log_std=-1.0, clip_eps=0.2,
                      value_clip=0.0)
    actor, critic = nets.Actor(3, hidden=cfg.hidden, init_log_std=cfg.init_log_std), nets.Critic(hidden=cfg.hidden)
    tx = _optimizer(cfg)
    b = 256
    obs = jnp.ones((b, 2), jnp.float32)
    gs = jnp.ones((b, 2), jnp.float32)
    k_a, k_c = jax.random.split(jax.random.PRNGKey(0))
    params = {"actor": actor.init(k_a, obs[:1]), "critic": critic.init(k_c, gs[:1], obs[:1])}

    def one(carry, key):
        params, opt, vn = carry
        k1, k2 = jax.random.split(key)
        mean, log_std = actor.apply(params["actor"], obs)
        u, a, logp = nets.sample_squashed(k1, mean, log_std)
        r = -jnp.sum(jnp.square(a - a_star), -1)
        raw = critic.apply(params["critic"], gs, obs)
        v = vn.denormalize(raw)
        adv, ret = gae(r[None], v[None], jnp.ones((1, b)), jnp.full((1, b), 0.99), jnp.zeros(b), 0.95)
        vn = vn.update(ret)
        batch = Batch(obs=obs, global_state=gs, u=u, log_prob=logp, value_raw=raw, advantage=adv[0],
                      target=ret[0], status=jnp.zeros(b, jnp.int32),
                      next_status=jnp.zeros(b, jnp.int32))
        params, opt, info = ppo_update(cfg, actor, critic, tx, params, opt, vn, batch, k2)
        return (params, opt, vn), (jnp.mean(r), info["pg_loss"])

    run = jax.jit(lambda p, k: jax.lax.scan(one, (p, tx.init(p), ValueNorm.init()), jax.random.split(k, 60)))
    (params_out, _, _), (rewards, pg) = run(params, jax.random.PRNGKey(1))
    act = lambda p: jnp.tanh(actor.apply(p["actor"], obs[:1])[0][0])
    d0 = float(jnp.linalg.norm(act(params) - a_star))
    d1 = float(jnp.linalg.norm(act(params_out) - a_star))
    assert np.all(np.isfinite(np.asarray(pg)))
    assert d1 < 0.35 * d0, (d0, d1)
    assert float(jnp.mean(rewards[-10:])) > float(jnp.mean(rewards[:10])) + 0.1


def test_value_clip_is_centred_on_the_rollout_prediction():
    """Before any step the critic's output equals the stored rollout output, so the clipped value
    loss must equal the unclipped one even after the value normaliser has moved by many clip
    widths (centring the clip on the re-normalised denormalised value would not)."""
    cfg = MAPPOConfig(hidden=(8,), value_clip=0.2)
    actor, critic = nets.Actor(2, hidden=cfg.hidden), nets.Critic(hidden=cfg.hidden)
    b = 64
    key = jax.random.PRNGKey(3)
    obs = jax.random.normal(key, (b, 3))
    gs = jax.random.normal(jax.random.fold_in(key, 1), (b, 4))
    params = {"actor": actor.init(key, obs[:1]), "critic": critic.init(key, gs[:1], obs[:1])}
    raw = critic.apply(params["critic"], gs, obs)
    mean, log_std = actor.apply(params["actor"], obs)
    u = mean
    logp = nets.squashed_log_prob(mean, log_std, u)
    vn = ValueNorm.init().update(jnp.full((b,), 5.0) + jax.random.normal(key, (b,)))
    target = vn.denormalize(jax.random.normal(jax.random.fold_in(key, 2), (b,)))
    batch = Batch(obs=obs, global_state=gs, u=u, log_prob=logp, value_raw=raw,
                  advantage=jnp.linspace(-1, 1, b), target=target, status=jnp.zeros(b, jnp.int32),
                      next_status=jnp.zeros(b, jnp.int32))
    _, clipped = ppo_loss(params, cfg, actor, critic, vn, batch)
    _, plain = ppo_loss(params, dataclasses.replace(cfg, value_clip=0.0), actor, critic, vn, batch)
    np.testing.assert_allclose(float(clipped["value_loss"]), float(plain["value_loss"]), rtol=1e-6)
    g = lambda c: jax.grad(lambda p: ppo_loss(p, c, actor, critic, vn, batch)[0])(params)["critic"]
    for a, b_ in zip(jax.tree.leaves(g(cfg)), jax.tree.leaves(g(dataclasses.replace(cfg, value_clip=0.0)))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b_), rtol=1e-5, atol=1e-7)


@pytest.fixture(scope="module")
def tiny():
    from tamarl_jax.train import build, load_config
    from tamarl_jax.train.runner import seed_keys

    mcfg, rcfg = load_config(TINY)
    # 3-schedule-step (12 control step) episodes, so that envs finish within the 16-step rollouts;
    # the same config as test_train_cli's, so the suite's shared XLA cache compiles it once
    env = {**mcfg.env_overrides, "schedule": {"time_window": 3}}
    mcfg = dataclasses.replace(mcfg, env_overrides=env)
    return build(mcfg), seed_keys(rcfg)


def test_tiny_training_run_seeds_under_vmap(tiny):
    built, keys = tiny
    # placed and compiled as the training driver does (one device), so that the program is
    # test_train_cli's
    sh = built.shardings(keys, 1)
    chunk = built.chunk(2, sh)
    s_a, m_a = chunk(built.init_on(sh)(keys))
    s_b, m_b = chunk(built.init_on(sh)(keys[::-1]))
    for k in ("loss", "pg_loss", "value_loss", "entropy", "approx_kl", "grad_norm"):
        assert np.all(np.isfinite(np.asarray(m_a[k]))), k
    np.testing.assert_array_equal(np.asarray(m_a["env_steps"][0]), [64, 128])
    np.testing.assert_array_equal(np.asarray(m_a["update"]), [[1, 2], [1, 2]])
    np.testing.assert_array_equal(np.asarray(s_a.update), [2, 2])
    la = jax.tree.leaves(s_a.params)
    lb = jax.tree.leaves(s_b.params)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x[0]), np.asarray(y[1]))
        np.testing.assert_array_equal(np.asarray(x[1]), np.asarray(y[0]))
    assert any(not np.array_equal(np.asarray(x[0]), np.asarray(x[1])) for x in la)
    assert not np.array_equal(np.asarray(m_a["loss"][0]), np.asarray(m_a["loss"][1]))
    assert built.trainer.config.dynamic_discount and built.trainer.env.cfg.topology.aware
    np.testing.assert_array_equal(np.asarray(m_a["episodes"]), [[4, 4], [4, 4]])


def test_discount_is_per_schedule_step():
    """gamma and eq. 28 are per schedule step: over control_steps control steps the product of the
    per-step discounts is the schedule-step value; the switch restores the per-step values."""
    from tamarl_jax.algos.core import step_discount
    from tamarl_jax.topology import TopoConfig

    status = jnp.array([0, 1, 2])
    ta = config_for("ta_mappo")
    g = np.asarray(step_discount(ta, status, TopoConfig(), 4))
    np.testing.assert_allclose(g ** 4, [0.99, 0.95, 0.90], rtol=1e-6)
    plain = config_for("mappo", discount_per_schedule_step=False)
    np.testing.assert_allclose(np.asarray(step_discount(plain, status, TopoConfig(), 4)), 0.99, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(step_discount(config_for("mappo"), status, TopoConfig(), 5)) ** 5,
                               0.99, rtol=1e-6)


def test_time_limit_is_terminal_with_time_left_or_bootstrapped_without():
    """Either the window end is terminal and the critic sees the time left, or it is bootstrapped
    with gamma V(s_T) and the time left is hidden; never both."""
    from tamarl_jax.algos.core import make_env_for, truncation_bootstrap

    gamma, trunc = jnp.array([0.9, 0.9]), jnp.array([1.0, 0.0])
    v = jnp.array([[2.0, 4.0], [2.0, 4.0]])
    term = config_for("mappo")
    boot = config_for("mappo", time_limit="bootstrap")
    np.testing.assert_array_equal(np.asarray(truncation_bootstrap(term, gamma, trunc, v)), 0.0)
    np.testing.assert_allclose(np.asarray(truncation_bootstrap(boot, gamma, trunc, v)), [[1.8, 3.6], [0.0, 0.0]], rtol=1e-6)
    env_t, env_b = make_env_for(term), make_env_for(boot)
    assert env_t.cfg.obs_time_left and not env_b.cfg.obs_time_left
    s_t, s_b = env_t.reset(jax.random.PRNGKey(0)), env_b.reset(jax.random.PRNGKey(0))
    diff = np.nonzero(np.asarray(s_t.info["global_state"]) != np.asarray(s_b.info["global_state"]))[0]
    assert diff.size == 1 and float(s_t.info["global_state"][diff[0]]) == 1.0  # the full window left
