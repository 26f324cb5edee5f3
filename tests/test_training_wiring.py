"""The training loop's wiring, on a scripted stub environment whose statuses, rewards and episode
ends the test chooses: the per-step discount (eq. 28 for TA-MAPPO, the fixed gamma for MAPPO),
truncation bootstrapping on truncated steps only, GAE cut at terminal steps, the clipped
PPO objective against hand-computed values, and actions held over ``action_repeat`` control
steps in training and in evaluation."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from flax import struct

from tamarl_jax import topology as topo
from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.mappo import ppo_loss
from tamarl_jax.algos.on_policy import Batch, MAPPOConfig
from tamarl_jax.algos.registry import config_for, make_train
from tamarl_jax.algos.rollout import EPISODE_KEYS
from tamarl_jax.checks import ConfigError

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
    control_steps, max_episode_steps = 1, EP_LEN

    def __init__(self, truncate: bool, nan_at: int = -1):
        self.truncate = truncate
        self.nan_at = nan_at  # arm 0's reward is NaN on the step into t = nan_at

    def _state(self, t, key, reward, done, truncated):
        tf = jnp.asarray(t, jnp.float32)
        metrics = {k: jnp.zeros(()) for k in EPISODE_KEYS + ("episode_entangle_events",)}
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


@functools.lru_cache(maxsize=None)  # several tests read the same rollout; its arrays are immutable
def _rollout(algo, truncate, time_limit="terminal"):
    cfg = config_for(algo, num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3,
                                 time_limit=time_limit)
    tr = make_train(cfg, env=StubEnv(truncate))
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
    cfg = config_for("mappo", hidden=(8,), clip_eps=0.1, vf_coef=0.0, ent_coef=0.0)
    actor, critic = nets.Actor(1, hidden=(8,), init_log_std=-0.5), nets.Critic(hidden=(8,))
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 3))
    gs = jnp.zeros((6, 4))
    params = {"actor": actor.init(jax.random.PRNGKey(2), obs), "critic": critic.init(jax.random.PRNGKey(3), gs, obs)}
    u = jax.random.normal(jax.random.PRNGKey(4), (6, 1))
    mean, log_std = actor.apply(params["actor"], obs)
    logp_new = nets.squashed_log_prob(mean, log_std, u)
    ratio = jnp.array([0.5, 1.05, 1.5, 0.5, 1.05, 1.5])
    adv = jnp.array([2.0, 2.0, 2.0, -2.0, -2.0, -2.0])
    batch = Batch(obs=obs, global_state=gs, u=u, log_prob=logp_new - jnp.log(ratio), value_raw=jnp.zeros(6),
                    advantage=adv, target=jnp.zeros(6), status=jnp.zeros(6, jnp.int32),
                    next_status=jnp.zeros(6, jnp.int32))
    from tamarl_jax.algos.value_norm import ValueNorm

    _, info = ppo_loss(params, cfg, actor, critic, ValueNorm.init(0.999), batch)
    expect = -np.mean([0.5, 1.05, 1.1, -0.9, -1.05, -1.5])
    np.testing.assert_allclose(float(info["pg_loss"]), expect, rtol=1e-5)
    np.testing.assert_allclose(float(info["clip_frac"]), 4 / 6)
    r = np.asarray(ratio, np.float64)
    np.testing.assert_allclose(float(info["approx_kl"]), np.mean((r - 1) - np.log(r)), rtol=1e-4)
    # the total: pg + vf_coef * value loss - ent_coef * entropy (of the executed action)
    weighted = dataclasses.replace(cfg, vf_coef=0.7, ent_coef=0.05)
    total, winfo = ppo_loss(params, weighted, actor, critic, ValueNorm.init(0.999), batch)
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
    cfg = config_for("mappo", num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3)
    tr = make_train(cfg, env=StubEnv(truncate=False, nan_at=3))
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
    cfg = config_for("ta_mappo", num_envs=2, rollout_len=12, minibatch_size=16, hidden=(8,), reset_pool=3,
                                 risk_head_coef=0.02)
    tr = make_train(cfg, env=StubEnv(truncate=False))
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
    batch = Batch(obs=obs, global_state=gs, u=jnp.zeros((6, 1)), log_prob=jnp.zeros(6), value_raw=jnp.zeros(6),
                    advantage=jnp.linspace(-1, 1, 6), target=jnp.zeros(6), status=jnp.zeros(6, jnp.int32),
                    next_status=status)
    from tamarl_jax.algos.value_norm import ValueNorm

    total, info = ppo_loss(params, cfg, actor, critic, ValueNorm.init(0.999), batch)
    _, logits = critic.apply(params["critic"], gs, obs)
    z = np.asarray(logits, np.float64)
    logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
    ce = -np.mean(logp[np.arange(6), np.asarray(status)])
    np.testing.assert_allclose(float(info["risk_head_loss"]), ce, rtol=1e-5)
    without = dataclasses.replace(cfg, risk_head_coef=1e-12)
    total0, _ = ppo_loss(params, without, actor, critic, ValueNorm.init(0.999), batch)
    np.testing.assert_allclose(float(total - total0), 0.02 * ce, rtol=1e-4)


class _ActionStub(StubEnv):
    """StubEnv whose arm 0 is rewarded its executed action (arm 1 keeps 10 t), so a transition's
    reward shows which actions ran in it."""

    def step(self, state, action):
        s = super().step(state, action)
        reward = s.info["arm_rewards"].at[0].set(action[0, 0])
        return s.replace(info={**s.info, "arm_rewards": reward})


def test_action_repeat_holds_the_action_and_sums_the_discounted_rewards_of_its_control_steps():
    """action_repeat 2 on the stub (episodes of 5 steps, so each third transition ends after its
    first control step): transitions start at t = 0, 2, 4 of every episode; arm 0's reward is
    a + g(t) a and arm 1's 10 (t + 1) + g(t) 10 (t + 2) for a held action a = tanh(u), with
    eq. 28's g of the step's state; the transition's discount is g(t) g(t + 1); the last one
    stops at the episode's end (reward of its one live step, its discount alone, done), the
    held-over step discarded; env_steps counts control steps."""
    cfg = config_for("ta_mappo", num_envs=2, rollout_len=6, minibatch_size=12, hidden=(8,), reset_pool=3,
                                 action_repeat=2)
    assert cfg.env_steps_per_update == 24
    tr = make_train(cfg, env=_ActionStub(truncate=False))
    ts = tr.init(jax.random.PRNGKey(0))
    traj = jax.jit(tr.collect)(ts)[0]
    g = np.array([0.99, 0.95, 0.90])[STATUS]  # eq. 28's discount of the state at step t
    t0 = np.tile([0, 2, 4], 2)  # each transition's first control step
    last = t0 == 4
    a = np.tanh(np.asarray(traj.u)[:, :, 0, 0])  # (T, E) arm 0's held action
    gamma, reward = np.asarray(traj.gamma), np.asarray(traj.reward)
    np.testing.assert_allclose(gamma, np.where(last, g[t0], g[t0] * g[np.minimum(t0 + 1, 5)])[:, None].repeat(2, 1),
                               rtol=1e-6)
    np.testing.assert_allclose(reward[..., 0], np.where(last[:, None], a, a + g[t0][:, None] * a), rtol=1e-5, atol=1e-6)
    arm1 = np.where(last, 10 * (t0 + 1.0), 10 * (t0 + 1.0) + g[t0] * 10 * (t0 + 2.0))
    np.testing.assert_allclose(reward[..., 1], arm1[:, None].repeat(2, 1), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(traj.done), last[:, None].repeat(2, 1).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(traj.status), STATUS[t0][:, None].repeat(2, 1))
    _, m = jax.jit(lambda s: tr.train_chunk(s, 1))(ts)
    assert int(np.asarray(m["env_steps"])[0]) == 24


def test_action_repeat_is_validated_and_refused_with_the_learned_scheduler():
    with pytest.raises(ConfigError, match=r"mappo.action_repeat must be an integer in \[1, 64\]"):
        MAPPOConfig(action_repeat=0).validate()
    from tamarl_jax.algos.scheduler import SchedulerConfig

    with pytest.raises(ConfigError, match="mappo.action_repeat must be 1 with the learned scheduler"):
        MAPPOConfig(action_repeat=4, scheduler=SchedulerConfig(mode="learned")).validate()


class _EvalStub:
    """One arm, 1-D actions, for the evaluation loop: the episode ends at t = 7 (of a 10-step
    scan), every step's local reward term r_local is the executed action, the other terms 0."""

    n_arms, action_size, max_episode_steps = 1, 1, 10
    cfg = type("Cfg", (), {"reward": type("W", (), dict(local=1.0, process_bonus=0.0, precision=0.0, safety=0.0,
                                                          collab=0.0, topo_local=0.0))()})()

    def _state(self, t, r):
        from tamarl_jax.train.evaluate import EVAL_KEYS

        metrics = {k: jnp.zeros(()) for k in EVAL_KEYS}
        metrics.update({f"r_{k}": jnp.zeros(()) for k in ("process_bonus", "precision", "safety", "collab",
                                                          "topo_local")}, r_local=r)
        return State(pipeline_state=_PS(t=t, key=jax.random.PRNGKey(0), topo=_Topo(status=jnp.zeros((), jnp.int32))),
                     obs=jnp.zeros((1, 1)), reward=jnp.zeros(()), done=(t >= 7).astype(jnp.float32), metrics=metrics,
                     info={"arm_rewards": jnp.zeros((1,))})

    def reset_to(self, layout, key):
        return self._state(jnp.zeros((), jnp.int32), jnp.zeros(()))

    def step(self, state, action):
        return self._state(state.pipeline_state.t + 1, action[0, 0])


@pytest.mark.parametrize("hold, expect", [(1, sum(range(7))), (3, 0 + 0 + 0 + 3 + 3 + 3 + 6)])
def test_evaluation_holds_the_action_of_a_policy_trained_with_action_repeat(hold, expect):
    """The evaluation loop asks the policy at t = 0, k, 2k, ... with ``hold`` k and holds its
    answer in between (through the training rollout's stepping path): a policy answering its state's t earns
    0 + 1 + ... + 6 over the 7-step episode without holding, and 0 + 0 + 0 + 3 + 3 + 3 + 6 with
    hold 3 (its steps after the episode's end are not counted)."""
    from tamarl_jax.train.evaluate import _episode_fn

    act = lambda params, s: jnp.full((1, 1), s.pipeline_state.t, jnp.float32)
    final, _ = jax.jit(lambda: _episode_fn(_EvalStub(), act, None, None, hold=hold)(None, None, None))()
    assert float(final["reward_local"]) == expect


def test_evaluation_holds_the_proposal_and_passes_it_through_the_safety_layer_at_every_step(monkeypatch):
    """With a safety layer (a stub that adds 1 to every action), hold 3 holds the policy's
    proposal and the layer acts on it at every step: executed 1, 1, 1, 4, 4, 4, 7 (22 in all),
    not the layer's output fed back into it (1, 2, 3, ...)."""
    from tamarl_jax.algos import rollout
    from tamarl_jax.safety import SafetyConfig, SafetyInfo
    from tamarl_jax.train.evaluate import _episode_fn

    monkeypatch.setattr(rollout, "make_layer", lambda env, cfg: lambda a, ps: (a + 1.0, SafetyInfo.zeros(1)))
    act = lambda params, s: jnp.full((1, 1), s.pipeline_state.t, jnp.float32)
    episode = _episode_fn(_EvalStub(), act, None, None, safety=SafetyConfig(mode="active"), hold=3)
    final, _ = jax.jit(lambda: episode(None, None, None))()
    assert float(final["reward_local"]) == 22.0


class _LayoutStub(_EvalStub):
    """_EvalStub whose layout is a number that the observation carries, and whose pipeline state
    carries the reset key and the executed action's sign (as its status), so the episodes of a
    batch and their trajectories differ."""

    def reset_to(self, layout, key):
        s = self._state(jnp.zeros((), jnp.int32), jnp.zeros(()))
        return s.replace(obs=jnp.full((1, 1), layout), pipeline_state=s.pipeline_state.replace(key=key))

    def step(self, state, action):
        s = super().step(state, action)
        ps = s.pipeline_state.replace(key=state.pipeline_state.key,
                                      topo=_Topo(status=jnp.sign(action[0, 0]).astype(jnp.int32)))
        return s.replace(obs=state.obs, pipeline_state=ps)


def test_batched_evaluation_equals_its_episodes_one_by_one(monkeypatch):
    """make_evaluator steps the S x 2 n episodes (both policies) together in one scan and slices
    the video's episode out of the batch: its metrics equal each episode run on its own by
    ``_episode_fn``, and its trajectory that of seed 0's deterministic policy on layout 0. The
    stub policy acts params x layout (deterministic) or a normal draw of the step's key, held 2
    steps."""
    from types import SimpleNamespace

    from tamarl_jax.safety import SafetyConfig
    from tamarl_jax.train import evaluate as ev

    n = 3
    layouts = jnp.array([1.0, -2.0, 0.5])
    monkeypatch.setattr(ev, "eval_layouts", lambda env, n_episodes, seed: layouts[:n_episodes])
    act = lambda params, obs, key, deterministic: jnp.where(deterministic, params * obs,
                                                            jax.random.normal(key, obs.shape))
    trainer = SimpleNamespace(env=_LayoutStub(), config=SimpleNamespace(safety=SafetyConfig(eval_monitor=False)),
                              act=act, schedule=None, hold=2, action_filter=None)
    params_b = jnp.array([1.0, -3.0])
    det, sto, traj = ev.make_evaluator(trainer, n, 7)(params_b)
    episode = ev._episode_fn(trainer.env, ev._policy(trainer), None, None, hold=2)
    keys = jax.random.split(jax.random.PRNGKey(8), n)
    for s in range(2):
        for i in range(n):
            for batch, stochastic in ((det, False), (sto, True)):
                ref, ref_traj = jax.jit(episode)((params_b[s], jnp.array(stochastic)), layouts[i], keys[i])
                for k, v in ref.items():
                    np.testing.assert_allclose(np.asarray(batch[k])[s, i], np.asarray(v), rtol=1e-6, err_msg=k)
                if (s, i, stochastic) == (0, 0, False):
                    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
                                 traj, ref_traj)
    # seed 1's deterministic policy on layout 1 acts -3 x -2 = 6, held: 7 live steps, 42
    assert float(np.asarray(det["reward_local"])[1, 1]) == 42.0


def test_safety_metrics_of_held_actions_leave_out_the_steps_after_an_episode_ends():
    """Two control steps of two envs, one arm each; env 1's episode ended after the first step
    and its second step's info is NaN: the means are over the three live steps only."""
    from tamarl_jax.safety import SafetyInfo, safety_metrics

    moved = jnp.array([[[True], [False]], [[True], [True]]])  # (steps, envs, arms)
    correction = jnp.array([[[0.3], [0.0]], [[0.6], [jnp.nan]]])
    z = jnp.zeros((2, 2))
    info = SafetyInfo(moved=moved, correction=correction, risk=z, risk_projected=z, violation=z.at[1, 1].set(jnp.nan),
                      fallback=jnp.zeros((2, 2), bool), backup=moved)
    live = jnp.array([[True, True], [True, False]])
    m = safety_metrics(info, live)
    np.testing.assert_allclose(float(m["safety_intervention_rate"]), 2 / 3, rtol=1e-6)
    np.testing.assert_allclose(float(m["safety_correction"]), 0.3, rtol=1e-6)
    np.testing.assert_allclose(float(m["safety_violation_steps"]), 0.0)
    np.testing.assert_allclose(float(safety_metrics(info)["safety_intervention_rate"]), 0.75)
