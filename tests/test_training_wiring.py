"""The training loop's wiring, on a scripted stub environment whose statuses, rewards and episode
ends the test chooses: the per-step discount (eq. 28 for TA-MAPPO, the fixed gamma for MAPPO),
truncation bootstrapping on truncated steps only, GAE cut at terminal steps, and the clipped
PPO objective against hand-computed values."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from flax import struct

from tamarl_jax import topology as topo
from tamarl_jax.algos import mappo as M
from tamarl_jax.algos import networks as nets

EP_LEN = 5
STATUS = np.array([0, 1, 2, 1, 0, 2])  # status of the state at step t of an episode


@struct.dataclass
class _Topo:
    status: jax.Array


@struct.dataclass
class _PS:
    t: jax.Array
    key: jax.Array
    topo: _Topo


class StubEnv:
    """Two arms, 1-D actions; an episode lasts EP_LEN steps; the state at step t has status
    STATUS[t]; the reward of the step into t is (t, 10 t) for the two arms; the last step is a
    truncation (``truncate``) or a terminal state."""

    n_arms, action_size, observation_size, global_state_size = 2, 1, 3, 4
    topo_cfg = topo.TopoConfig()

    def __init__(self, truncate: bool, nan_at: int = -1):
        self.truncate = truncate
        self.nan_at = nan_at  # arm 0's reward is NaN on the step into t = nan_at

    def _state(self, t, key, reward, done, truncated):
        tf = jnp.asarray(t, jnp.float32)
        metrics = {k: jnp.zeros(()) for k in M.EPISODE_KEYS + ("episode_entangle_events",)}
        info = {"global_state": jnp.stack([tf, tf * tf, 1.0, -tf]), "arm_rewards": reward,
                "truncated": truncated}
        return State(pipeline_state=_PS(t=t, key=key, topo=_Topo(status=jnp.asarray(STATUS)[t])),
                     obs=jnp.stack([jnp.stack([tf, 0.0, 1.0]), jnp.stack([tf, 1.0, 0.0])]), reward=jnp.zeros(()),
                     done=done, metrics=metrics, info=info)

    def reset(self, key):
        return self._state(jnp.zeros((), jnp.int32), key, jnp.zeros(2), jnp.zeros(()), jnp.zeros(()))

    def step(self, state, action):
        t = state.pipeline_state.t + 1
        done = (t >= EP_LEN).astype(jnp.float32)
        reward = jnp.stack([jnp.where(t == self.nan_at, jnp.nan, t), 10 * t]).astype(jnp.float32)
        return self._state(t, state.pipeline_state.key, reward, done, done * self.truncate)


def _rollout(algo, truncate, time_limit="terminal"):
    cfg = M.MAPPOConfig.for_algo(algo, num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3,
                                 time_limit=time_limit)
    tr = M.make_train(cfg, env=StubEnv(truncate))
    ts = tr.init(jax.random.PRNGKey(0))
    traj, _, es, _, _ = jax.jit(tr.collect)(ts)
    return cfg, tr, ts, traj, es


@pytest.mark.parametrize("algo", ["ta_mappo", "mappo"])
def test_per_step_discount_is_eq28_for_ta_mappo_and_fixed_for_mappo(algo):
    cfg, _, _, traj, _ = _rollout(algo, truncate=False)
    t_in_episode = np.arange(12) % EP_LEN  # every env restarts from step 0 after EP_LEN steps
    status = np.asarray(traj.status)
    np.testing.assert_array_equal(status, np.repeat(STATUS[t_in_episode][:, None], 2, 1))
    expect = np.array([0.99, 0.95, 0.90])[status] if algo == "ta_mappo" else np.full(status.shape, 0.99)
    np.testing.assert_allclose(np.asarray(traj.gamma), expect, rtol=1e-6)  # control_steps 1: per step
    np.testing.assert_array_equal(np.asarray(traj.done)[:, 0], (t_in_episode == EP_LEN - 1).astype(np.float32))
    reward = np.asarray(traj.reward)  # (T, E, N): the reward of the step from t into t + 1
    np.testing.assert_allclose(reward[:, 0, 0], t_in_episode + 1.0)
    np.testing.assert_allclose(reward[:, 1, 1], 10 * (t_in_episode + 1.0))


def test_bootstrap_only_on_truncated_steps_and_only_in_bootstrap_mode():
    _, _, _, terminal, _ = _rollout("ta_mappo", truncate=False, time_limit="bootstrap")
    np.testing.assert_array_equal(np.asarray(terminal.bootstrap), 0.0)
    _, _, _, truncated, _ = _rollout("ta_mappo", truncate=True, time_limit="bootstrap")
    boot = np.asarray(truncated.bootstrap)
    end = (np.arange(12) % EP_LEN) == EP_LEN - 1
    assert np.all(np.abs(boot[end]) > 1e-6) and np.all(boot[~end] == 0.0)
    _, _, _, ignored, _ = _rollout("ta_mappo", truncate=True, time_limit="terminal")
    np.testing.assert_array_equal(np.asarray(ignored.bootstrap), 0.0)


def test_gae_is_cut_at_terminal_steps():
    """Rewards after an episode's last step do not change the advantages up to it, and the
    advantage of the last step is its one-step error r - V(s) (no bootstrap from the next
    episode)."""
    _, tr, ts, traj, es = _rollout("ta_mappo", truncate=False)
    adv, _ = tr.advantages(ts.params, ts.value_norm, traj, es)
    later = traj.replace(reward=traj.reward.at[EP_LEN:].add(1000.0))
    adv2, _ = tr.advantages(ts.params, ts.value_norm, later, es)
    np.testing.assert_allclose(np.asarray(adv)[:EP_LEN], np.asarray(adv2)[:EP_LEN], rtol=1e-6, atol=1e-5)
    assert not np.allclose(np.asarray(adv)[EP_LEN:], np.asarray(adv2)[EP_LEN:])
    last = EP_LEN - 1
    np.testing.assert_allclose(np.asarray(adv)[last], np.asarray(traj.reward - traj.value)[last], rtol=1e-5, atol=1e-5)


def test_clipped_policy_loss_matches_hand_computed_values():
    """Ratios 0.5, 1.05 and 1.5 with advantages +2 and -2 (clip 0.1): the advantages are
    normalised per minibatch to +-1 (mean 0, std 2), and the objective is the mean of
    min(r A, clip(r) A) = 0.5, 1.05, 1.1 (A = +1) and -0.9, -1.05, -1.5 (A = -1)."""
    cfg = M.MAPPOConfig.for_algo("mappo", hidden=(8,), clip_eps=0.1, vf_coef=0.0, ent_coef=0.0)
    actor, critic = nets.Actor(1, hidden=(8,), init_log_std=-0.5), nets.Critic(hidden=(8,))
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 3))
    gs = jnp.zeros((6, 4))
    params = {"actor": actor.init(jax.random.PRNGKey(2), obs), "critic": critic.init(jax.random.PRNGKey(3), gs, obs)}
    u = jax.random.normal(jax.random.PRNGKey(4), (6, 1))
    mean, log_std = actor.apply(params["actor"], obs)
    logp_new = nets.squashed_log_prob(mean, log_std, u)
    ratio = jnp.array([0.5, 1.05, 1.5, 0.5, 1.05, 1.5])
    adv = jnp.array([2.0, 2.0, 2.0, -2.0, -2.0, -2.0])
    batch = M.Batch(obs=obs, global_state=gs, u=u, log_prob=logp_new - jnp.log(ratio), value_raw=jnp.zeros(6),
                    advantage=adv, target=jnp.zeros(6), status=jnp.zeros(6, jnp.int32),
                    next_status=jnp.zeros(6, jnp.int32))
    from tamarl_jax.algos.value_norm import ValueNorm

    _, info = M.ppo_loss(params, cfg, actor, critic, ValueNorm.init(0.999), batch)
    expect = -np.mean([0.5, 1.05, 1.1, -0.9, -1.05, -1.5])
    np.testing.assert_allclose(float(info["pg_loss"]), expect, rtol=1e-5)
    np.testing.assert_allclose(float(info["clip_frac"]), 4 / 6)
    r = np.asarray(ratio, np.float64)
    np.testing.assert_allclose(float(info["approx_kl"]), np.mean((r - 1) - np.log(r)), rtol=1e-4)
    # the total: pg + vf_coef * value loss - ent_coef * entropy (of the executed action)
    weighted = dataclasses.replace(cfg, vf_coef=0.7, ent_coef=0.05)
    total, winfo = M.ppo_loss(params, weighted, actor, critic, ValueNorm.init(0.999), batch)
    np.testing.assert_allclose(float(winfo["entropy"]), float(jnp.mean(nets.squashed_entropy(mean, log_std, u))), rtol=1e-6)
    np.testing.assert_allclose(float(total), float(winfo["pg_loss"] + 0.7 * winfo["value_loss"] - 0.05 * winfo["entropy"]),
                               rtol=1e-6)
    assert float(winfo["value_loss"]) > 0 and float(winfo["entropy"]) != 0


def test_input_moments_are_those_of_every_input_seen_used_by_the_policy_and_not_trained():
    """obs_norm: the moments start as those of the first observations, after one update they
    are those of the first observations and the rollout's (numpy over the stub's known inputs),
    the rollout's log-probabilities are the policy's on the normalised inputs, and the optimiser
    does not touch the moments."""
    cfg, tr, ts, traj, es = _rollout("mappo", truncate=False)
    first = np.asarray(ts.env_state.obs).reshape(-1, 3)
    st0 = ts.params["obs_norm"]["obs"]
    np.testing.assert_allclose(np.asarray(st0.mean), first.mean(0), atol=1e-6)
    np.testing.assert_allclose(np.asarray(st0.var), first.var(0), atol=1e-6)
    mean, log_std = nets.Actor(1, hidden=(8,), init_log_std=cfg.init_log_std).apply(
        ts.params["actor"], st0.normalize(traj.obs))
    np.testing.assert_allclose(np.asarray(traj.log_prob), np.asarray(nets.squashed_log_prob(mean, log_std, traj.u)),
                               rtol=1e-5, atol=1e-5)
    ts1, _ = jax.jit(lambda s: tr.train_chunk(s, 1))(ts)
    seen = np.concatenate([first, np.asarray(traj.obs).reshape(-1, 3)])
    st1 = ts1.params["obs_norm"]
    np.testing.assert_allclose(float(st1["obs"].count), len(seen))
    np.testing.assert_allclose(np.asarray(st1["obs"].mean), seen.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st1["obs"].var), seen.var(0), rtol=1e-5, atol=1e-6)
    gs_seen = np.concatenate([np.asarray(ts.env_state.info["global_state"]),
                              np.asarray(traj.global_state).reshape(-1, 4)])
    np.testing.assert_allclose(np.asarray(st1["global_state"].mean), gs_seen.mean(0), rtol=1e-5, atol=1e-6)
    assert "obs_norm" not in str(jax.tree_util.tree_structure(ts1.opt_state))
    assert not np.allclose(np.asarray(ts1.params["actor"]["params"]["Dense_0"]["kernel"]),
                           np.asarray(ts.params["actor"]["params"]["Dense_0"]["kernel"]))


def test_nonfinite_rewards_are_zeroed_and_counted_per_env_step():
    """Arm 0's reward is NaN on every step into t = 3 (rollout steps 2 and 7 of each of 2 envs):
    the stored reward is 0 there, the other arm's is kept, and the update reports 4 steps."""
    cfg = M.MAPPOConfig.for_algo("mappo", num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3)
    tr = M.make_train(cfg, env=StubEnv(truncate=False, nan_at=3))
    ts = tr.init(jax.random.PRNGKey(0))
    traj = jax.jit(tr.collect)(ts)[0]
    reward = np.asarray(traj.reward)
    np.testing.assert_array_equal(reward[[2, 7], :, 0], 0.0)
    np.testing.assert_array_equal(reward[[2, 7], :, 1], 30.0)
    assert np.all(np.isfinite(reward))
    _, m = jax.jit(lambda s: tr.train_chunk(s, 1))(ts)
    assert int(np.asarray(m["nonfinite_steps"])[0]) == 4


def test_stochastic_act_is_the_squashed_sample_of_the_policy():
    """act(..., deterministic=False) returns tanh(u) of the policy's sample with the given key
    (not its log-probability or u), and the deterministic act tanh(mean)."""
    cfg, tr, ts, traj, _ = _rollout("mappo", truncate=False)
    obs = traj.obs[0]
    key = jax.random.PRNGKey(7)
    actor = nets.Actor(1, hidden=(8,), init_log_std=cfg.init_log_std)
    mean, log_std = actor.apply(ts.params["actor"], ts.params["obs_norm"]["obs"].normalize(obs))
    u, a, _ = nets.sample_squashed(key, mean, log_std)
    np.testing.assert_allclose(np.asarray(tr.act(ts.params, obs, key, deterministic=False)), np.asarray(a), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(a), np.tanh(np.asarray(u)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tr.act(ts.params, obs)), np.tanh(np.asarray(mean)), rtol=1e-6)


def test_risk_head_learns_on_the_next_states_status_weighted_by_lambda_topo():
    """Transition.next_status is the status of s_t+1 (the final pre-reset state at an episode's
    end: STATUS[EP_LEN]); the risk head's loss is the cross-entropy of its logits against it,
    added to the PPO loss with weight risk_head_coef."""
    cfg = M.MAPPOConfig.for_algo("ta_mappo", num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3,
                                 risk_head_coef=0.02)
    tr = M.make_train(cfg, env=StubEnv(truncate=False))
    ts = tr.init(jax.random.PRNGKey(0))
    traj, _, _, _, _ = jax.jit(tr.collect)(ts)
    t_in_episode = np.arange(12) % EP_LEN
    np.testing.assert_array_equal(np.asarray(traj.next_status), np.repeat(STATUS[t_in_episode + 1][:, None], 2, 1))
    critic = nets.Critic(hidden=(8,), risk_classes=3)
    actor = nets.Actor(1, hidden=(8,))
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 3))
    gs = jax.random.normal(jax.random.PRNGKey(5), (6, 4))
    params = {"actor": actor.init(jax.random.PRNGKey(2), obs), "critic": critic.init(jax.random.PRNGKey(3), gs, obs)}
    status = jnp.array([0, 1, 2, 2, 1, 0])
    batch = M.Batch(obs=obs, global_state=gs, u=jnp.zeros((6, 1)), log_prob=jnp.zeros(6), value_raw=jnp.zeros(6),
                    advantage=jnp.linspace(-1, 1, 6), target=jnp.zeros(6), status=jnp.zeros(6, jnp.int32),
                    next_status=status)
    from tamarl_jax.algos.value_norm import ValueNorm

    total, info = M.ppo_loss(params, cfg, actor, critic, ValueNorm.init(0.999), batch)
    _, logits = critic.apply(params["critic"], gs, obs)
    z = np.asarray(logits, np.float64)
    logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
    ce = -np.mean(logp[np.arange(6), np.asarray(status)])
    np.testing.assert_allclose(float(info["risk_head_loss"]), ce, rtol=1e-5)
    without = dataclasses.replace(cfg, risk_head_coef=1e-12)
    total0, _ = M.ppo_loss(params, without, actor, critic, ValueNorm.init(0.999), batch)
    np.testing.assert_allclose(float(total - total0), 0.02 * ce, rtol=1e-4)
