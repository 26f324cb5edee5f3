"""HAPPO and HATRPO (``algos.happo``): the M-factor against ratios computed here on a three-agent
case, the conjugate-gradient direction against a dense solve of the damped Fisher matrix, the
line search's accepted steps against the KL bound and the surrogate, HAPPO with one agent against
PPO on the same batch, and each algorithm learning a small continuous task (beats the untrained
policy by a clear margin)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.envs.base import State
from hypothesis import given, settings, strategies as st
from jax.flatten_util import ravel_pytree

from tamarl_jax import topology as topo
from tamarl_jax.algos import happo as H
from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.losses import clipped_surrogate, minibatch_epochs
from tamarl_jax.algos.mappo import ppo_update
from tamarl_jax.algos.on_policy import Batch
from tamarl_jax.algos.registry import config_for, make_train
from tamarl_jax.algos.rollout import EPISODE_KEYS
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.checks import ConfigError
from tests.test_training_wiring import _PS, _Topo

OBS, ACT = 3, 2


def _problem(seed, n_agents, b=32, hidden=(6,)):
    """A tiny per-agent actor, its stacked parameters, and B transitions per agent sampled from it."""
    rng = np.random.default_rng(seed)
    actor = nets.Actor(ACT, hidden=hidden, init_log_std=-0.5)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_agents)
    params = jax.vmap(actor.init, in_axes=(0, None))(keys, jnp.zeros((1, OBS)))
    obs = jnp.asarray(rng.normal(size=(b, n_agents, OBS)), jnp.float32)
    mean, log_std = H.policy(actor)(params, obs)
    u = mean + jnp.exp(log_std) * jnp.asarray(rng.normal(size=mean.shape), jnp.float32)
    logp = nets.squashed_log_prob(mean, log_std, u)
    adv = jnp.asarray(rng.normal(size=(b, n_agents)), jnp.float32)
    return actor, params, obs, u, logp, adv


def _cfg(algo, **kw):
    return config_for(algo, **{"minibatch_size": 8, "epochs": 2, "lr": 3e-3, **kw})


def test_m_factor_is_the_product_of_the_earlier_agents_ratios():
    n = 3
    actor, params, obs, u, logp, adv = _problem(0, n)
    cfg = _cfg("happo", minibatch_size=8 * n)
    tx = optax.adam(cfg.lr)
    opt = jax.vmap(tx.init)(params)
    order = jnp.asarray([2, 0, 1])
    keys = jax.random.split(jax.random.PRNGKey(5), n)
    new, _, info = jax.jit(lambda p, o: H.sequential_actor_update(cfg, actor, tx, p, o, obs, u, logp, adv, order, keys))(
        params, opt)

    def ratio(i):  # agent i's new / old probability of its stored actions, computed here
        mean, log_std = actor.apply(H.agent_params(new, i), obs[:, i])
        return np.exp(np.asarray(nets.squashed_log_prob(mean, log_std, u[:, i]), np.float64)
                      - np.asarray(logp[:, i], np.float64))

    r2, r0 = ratio(2), ratio(0)
    assert np.abs(r2 - 1).max() > 1e-3 and np.abs(r0 - 1).max() > 1e-3  # the updates moved the policies
    np.testing.assert_allclose(np.asarray(info["factor_mean"]), [1.0, r2.mean(), (r2 * r0).mean()], rtol=2e-6)
    # agent 0 (second in the order) trained on exactly M = r2: the same update run alone with
    # that factor gives the same parameters
    def loss(p, mb):
        o, uu, lp, a, f = mb
        mean, log_std = actor.apply(p, o)
        ratio_ = jnp.exp(nets.squashed_log_prob(mean, log_std, uu) - lp)
        return clipped_surrogate(ratio_, a, cfg.clip_eps, f), {}

    p0, _, _ = minibatch_epochs(loss, tx, H.agent_params(params, 0), H.agent_params(opt, 0),
                                  (obs[:, 0], u[:, 0], logp[:, 0], adv[:, 0], jnp.asarray(r2, jnp.float32)), keys[1],
                                  cfg.epochs, 8)
    for x, y in zip(jax.tree.leaves(p0), jax.tree.leaves(H.agent_params(new, 0))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-7)


def test_conjugate_gradient_matches_a_dense_solve_of_the_damped_fisher_matrix():
    with jax.enable_x64(True):
        actor, params, obs, u, logp, adv = _problem(1, 1, hidden=(3,))
        p = jax.tree.map(lambda x: x[0].astype(jnp.float64), params)
        o = obs[:, 0].astype(jnp.float64)
        flat0, unravel = ravel_pytree(p)
        mean0, ls0 = actor.apply(p, o)
        kl = lambda f: jnp.mean(H.gaussian_kl(mean0, ls0, *actor.apply(unravel(f), o)))
        damping = 0.1
        fisher = np.asarray(jax.jit(jax.hessian(kl))(flat0)) + damping * np.eye(flat0.size)
        g = jnp.asarray(np.random.default_rng(2).normal(size=flat0.size))
        fvp = lambda v: jax.jvp(jax.grad(kl), (flat0,), (v,))[1] + damping * v
        x = jax.jit(lambda g: H.conjugate_gradient(fvp, g, flat0.size, tol=1e-30))(g)  # one program, not op by op
        np.testing.assert_allclose(np.asarray(x), np.linalg.solve(fisher, np.asarray(g)), rtol=1e-6, atol=1e-9)
        # the KL's Hessian at theta_old is the Fisher matrix of the Gaussian policy: positive semi-definite
        assert np.linalg.eigvalsh(fisher - damping * np.eye(flat0.size)).min() > -1e-10


@settings(max_examples=12, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.sampled_from([1e-4, 1e-2, 1.0]))
def test_line_search_accepts_only_steps_within_the_kl_bound_that_raise_the_surrogate(seed, delta):
    actor, params, obs, u, logp, adv = _problem(seed, 1)
    cfg = _cfg("hatrpo", kl_threshold=delta)
    p = H.agent_params(params, 0)
    o, uu, lp, a = obs[:, 0], u[:, 0], logp[:, 0], adv[:, 0]
    factor = jnp.asarray(np.random.default_rng(seed).uniform(0.5, 1.5, a.shape), jnp.float32)
    new, info = _trpo(cfg, actor)(p, o, uu, lp, a, factor)

    def surrogate(q):  # computed here, in float64
        mean, log_std = actor.apply(q, o)
        an = np.asarray(a, np.float64)
        an = (an - an.mean()) / (an.std() + 1e-8)
        r = np.exp(np.asarray(nets.squashed_log_prob(mean, log_std, uu), np.float64) - np.asarray(lp, np.float64))
        return float(np.mean(np.asarray(factor, np.float64) * r * an))

    m0, s0 = (np.asarray(v, np.float64) for v in actor.apply(p, o))
    m1, s1 = (np.asarray(v, np.float64) for v in actor.apply(new, o))
    kl = float(np.mean(np.sum(s1 - s0 + (np.exp(2 * s0) + (m0 - m1) ** 2) / (2 * np.exp(2 * s1)) - 0.5, axis=-1)))
    if bool(info["accepted"]):
        assert kl <= delta * (1 + 1e-3) + 1e-7, (kl, delta)
        assert surrogate(new) > surrogate(p) - 1e-7
        assert float(info["kl"]) == pytest.approx(kl, rel=1e-2, abs=1e-7)
    else:
        for x, y in zip(jax.tree.leaves(new), jax.tree.leaves(p)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


_TRPO = {}


def _trpo(cfg, actor):
    """trpo_step jitted once per (kl_threshold, actor)."""
    k = (cfg.kl_threshold, actor)
    if k not in _TRPO:
        _TRPO[k] = jax.jit(lambda *args: H.trpo_step(cfg, actor, *args))
    return _TRPO[k]


def test_line_search_accepts_a_step_on_a_plain_problem():
    actor, params, obs, u, logp, adv = _problem(3, 1)
    _, info = _trpo(_cfg("hatrpo"), actor)(H.agent_params(params, 0), obs[:, 0], u[:, 0], logp[:, 0], adv[:, 0],
                                            jnp.ones(adv.shape[:1]))
    assert bool(info["accepted"]) and 0 < float(info["kl"]) <= 0.01 and float(info["surrogate_gain"]) > 0


def test_happo_with_one_agent_is_ppo_on_the_same_batch():
    actor, params, obs, u, logp, adv = _problem(4, 1)
    cfg = _cfg("happo", vf_coef=0.0, minibatch_size=8)
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.lr, eps=1e-5))
    key = jax.random.PRNGKey(9)
    p_h, _, _ = H.sequential_actor_update(cfg, actor, tx, params, jax.vmap(tx.init)(params), obs, u, logp, adv,
                                          jnp.zeros(1, jnp.int32), key[None])
    critic = nets.Critic(hidden=(4,))
    gs = jnp.zeros((obs.shape[0], 2))
    p_ppo = {"actor": H.agent_params(params, 0), "critic": critic.init(jax.random.PRNGKey(1), gs, obs[:, 0])}
    batch = Batch(obs=obs[:, 0], global_state=gs, u=u[:, 0], log_prob=logp[:, 0], value_raw=jnp.zeros(obs.shape[0]),
                    advantage=adv[:, 0], target=jnp.zeros(obs.shape[0]), status=jnp.zeros(obs.shape[0], jnp.int32),
                    next_status=jnp.zeros(obs.shape[0], jnp.int32))
    vn = ValueNorm.init(0.99)
    p_ppo, _, _ = ppo_update(dataclasses.replace(cfg, algo="mappo"), actor, critic, tx, p_ppo, tx.init(p_ppo), vn,
                               batch, key)
    for x, y in zip(jax.tree.leaves(p_ppo["actor"]), jax.tree.leaves(H.agent_params(p_h, 0))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)


class TargetEnv:
    """Two arms, 1-D actions in (-1, 1); each episode (4 steps) draws a target c_j in [-0.8, 0.8]
    per arm, observed by that arm (with its one-hot); arm j's reward is -(a_j - c_j)^2 - a
    continuous task on which the untrained policy (actions near tanh(0) = 0) scores
    -E[c^2] = -0.213."""

    n_arms, action_size, observation_size, global_state_size = 2, 1, 3, 2
    topo_cfg = topo.TopoConfig()
    ep_len = max_episode_steps = 4
    control_steps = 1

    def _state(self, t, key, reward, done):
        c = jax.random.uniform(key, (2,), minval=-0.8, maxval=0.8)
        metrics = {k: jnp.zeros(()) for k in EPISODE_KEYS + ("episode_entangle_events",)}
        info = {"global_state": c, "arm_rewards": reward, "truncated": jnp.zeros(())}
        obs = jnp.stack([jnp.stack([c[0], 1.0, 0.0]), jnp.stack([c[1], 0.0, 1.0])])
        return State(pipeline_state=_PS(t=t, key=key, topo=_Topo(status=jnp.zeros((), jnp.int32))), obs=obs,
                     reward=jnp.zeros(()), done=done, metrics=metrics, info=info)

    def reset(self, key):
        return self._state(jnp.zeros((), jnp.int32), key, jnp.zeros(2), jnp.zeros(()))

    def step(self, state, action):
        c = state.obs[:, 0]
        reward = -jnp.square(action[:, 0] - c)
        t = state.pipeline_state.t + 1
        key = jax.random.fold_in(state.pipeline_state.key, t)
        return self._state(t, key, reward, (t >= self.ep_len).astype(jnp.float32))


@pytest.mark.parametrize("algo", ["happo", "hatrpo"])
def test_each_learns_a_small_continuous_task_and_resumes_exactly(tmp_path, algo):
    from tamarl_jax.train import checkpoint as ckpt

    cfg = config_for(algo, num_envs=16, rollout_len=8, minibatch_size=64, hidden=(16,), lr=3e-3,
                                 obs_norm=False, reset_pool=4)
    tr = make_train(cfg, env=TargetEnv())
    chunk = jax.jit(lambda t: tr.train_chunk(t, 10))
    ts0 = tr.init(jax.random.PRNGKey(0))
    obs = jnp.stack([jnp.stack([c, jnp.ones_like(c) * (j == 0), jnp.ones_like(c) * (j == 1)], -1)
                     for j, c in enumerate(jnp.linspace(-0.8, 0.8, 17)[:, None].repeat(2, 1).T)], 1)
    score = lambda p: float(jnp.mean(-jnp.square(tr.act(p, obs)[..., 0] - obs[..., 0])))
    before = score(ts0.params)
    ts1, m = chunk(ts0)
    after = score(ts1.params)
    assert np.all(np.isfinite(np.asarray(m["loss"])))
    # untrained: about -mean(c^2) = -0.24 on this grid of targets (-0.2416 measured); after 10
    # updates (1,280 env steps) -0.0031 (HAPPO) and -0.0076 (HATRPO), 1.3 % and 3.1 % of it
    assert before < -0.22, before
    assert after > 0.1 * before, (before, after)
    # a checkpoint of the state after 10 updates, restored and trained on, equals the
    # uninterrupted run bit for bit (per-arm parameters, the per-arm and critic optimiser states)
    straight = chunk(ts1)[0]
    ckpt.save(ckpt.manager(str(tmp_path / "ck")), 10, ts1, {"update": 10})
    restored, _, step = ckpt.restore(str(tmp_path / "ck"), jax.eval_shape(tr.init, jax.random.PRNGKey(0)))
    assert step == 10
    for x, y in zip(jax.tree.leaves(straight), jax.tree.leaves(chunk(restored)[0])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("field,value,match", [
    ("kl_threshold", 0.0, r"mappo.kl_threshold must be in \(0, 1\]"),
    ("cg_iters", 0, r"mappo.cg_iters must be an integer in \[1, 100\]"),
    ("ls_backtrack", 1.0, r"mappo.ls_backtrack must be in \(0, 1\)"),
    ("ls_accept_ratio", -0.1, r"mappo.ls_accept_ratio must be in \[0, 1\)"),
])
def test_bad_trust_region_fields_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        config_for("hatrpo", **{field: value})


def test_happo_minibatch_must_split_evenly_over_the_arms():
    with pytest.raises(ConfigError, match="multiple of n_arms = 2 for happo"):
        H.HAPPO.check(config_for("happo", num_envs=3, rollout_len=2, minibatch_size=3), 2)
    H.HAPPO.check(config_for("happo", num_envs=3, rollout_len=2, minibatch_size=4), 2)  # a multiple: accepted
    with pytest.raises(ConfigError, match="algo must be one of"):
        config_for("hasac")
