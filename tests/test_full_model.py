"""The complete TA model in the loop: the executed action's likelihood is the one stored when
something between the policy and the environment moved the action (a constructed filter, with
its mirror image, the proposal), and the shipped full-model config (warm start, safety layer,
cost, learned scheduler) trains, starts from its cloned parameters and resumes exactly."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos import on_policy
from tamarl_jax.algos import pretrain as PT
from tamarl_jax.algos.core import normalise_inputs
from tamarl_jax.algos.mappo import PPO
from tamarl_jax.train import load_config, run_training
from tamarl_jax.train import checkpoint as ckpt

from tests.test_train_cli import assert_trees_equal

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")
FIXED = jnp.asarray([0.5, -0.25, 0.0, -0.9])  # arm 0's action after the constructed filter


def _fixed_arm0(act, _state):
    return act.at[..., 0, :].set(jnp.broadcast_to(jnp.resize(FIXED, act.shape[-1]), act[..., 0, :].shape))


@pytest.mark.parametrize("learn_from", ["executed", "proposal"])
def test_executed_action_likelihood(learn_from):
    """With learn_from 'executed' the stored pre-squash action of arm 0, whose action a filter
    replaces by a fixed one, is atanh of the executed action and its log-probability the
    behaviour policy's density there; arm 1 (untouched) keeps its sample. With 'proposal' (the
    mirror image) arm 0 keeps its own sample, not the executed action."""
    mcfg, _ = load_config(TINY, overrides=["safety.mode=active", "safety.constraint=none",
                                           f"mappo.learn_from={learn_from}", "mappo.num_envs=2", "mappo.dual_clip=3.0",
                                           "mappo.rollout_len=4", "mappo.minibatch_size=16"])
    tr = on_policy.make_train(mcfg, PPO, hooks=on_policy.Hooks(action_filter=_fixed_arm0))
    ts = tr.init(jax.random.PRNGKey(0))
    traj = jax.jit(tr.collect)(ts)[0]
    fixed = np.broadcast_to(np.resize(np.asarray(FIXED), tr.env.action_size), traj.u[:, :, 0].shape)
    mean, log_std = tr_policy(tr, ts.params, traj.obs)
    np.testing.assert_allclose(traj.log_prob, nets.squashed_log_prob(mean, log_std, traj.u), rtol=1e-5, atol=1e-4)
    if learn_from == "executed":
        np.testing.assert_allclose(np.tanh(traj.u[:, :, 0]), fixed, atol=1e-6)
        np.testing.assert_allclose(traj.a_exec[:, :, 0], fixed, atol=1e-6)
    else:
        assert np.min(np.abs(np.tanh(traj.u[:, :, 0]) - fixed)) > 1e-4
    assert np.min(np.abs(np.tanh(traj.u[:, :, 1]) - fixed)) > 1e-4


def tr_policy(tr, params, obs):
    actor = nets.Actor(tr.env.action_size, hidden=tr.config.hidden, init_log_std=tr.config.init_log_std)
    return actor.apply(params["actor"], normalise_inputs(params, obs)[0])


@pytest.fixture(scope="module")
def full_tiny():
    """The shipped full-model config (configs/train_simple_full.yaml) at the tiny config's sizes."""
    ov = ["env.n_arms=2", "env.n_targets=1", "env.target_cross=0.0", "env.obstacles.count=0",
          "env.schedule.time_window=6", "mappo.num_envs=4", "mappo.rollout_len=8", "mappo.minibatch_size=32",
          "mappo.hidden=[32, 32]", "mappo.num_updates=4", "pretrain.envs=4", "pretrain.decisions=24",
          "pretrain.minibatch_size=8", "pretrain.aux_batch=16", "pretrain.rounds=2", "pretrain.aux_coef=0.5", "run.seeds=2", "run.chunk_updates=2",
          "run.eval_every=0", "run.eval_episodes=2", "run.gif=false", "run.max_wall_s=0", "run.devices=1"]
    return load_config("simple_full", overrides=ov)


def test_full_model_switches(full_tiny):
    """Every component of the full model is on in the shipped config."""
    mcfg, _ = full_tiny
    assert mcfg.topology_state and mcfg.topology_reward and mcfg.dynamic_discount
    assert mcfg.risk_head_coef > 0 and mcfg.safety.mode == "active" and mcfg.scheduler.learned
    assert mcfg.learn_from == "executed" and mcfg.intervention_coef > 0
    assert mcfg.pretrain.enabled and mcfg.cost.enabled


def test_full_model_starts_from_the_clone_and_resumes_exactly(full_tiny, tmp_path):
    """The warm-started state's actor is the cloned one: its action error on the recording (both
    rounds, kept for the DAPG term) is the one the cloning reported after its last round, below
    the one before. Training 2 updates and resuming to 4 ends in the state, metrics and evaluation of 4
    updates straight."""
    mcfg, rcfg = full_tiny
    from tamarl_jax.train import build
    from tamarl_jax.train.programs import PROGRAMS
    from tamarl_jax.train.runner import seed_keys

    # The run's own compiled init (the runner's cache, one device): compiled once for the test
    # and the three runs below; seed 0's state.
    b = PROGRAMS.built(mcfg)
    keys = seed_keys(rcfg)
    tr = b.trainer
    ts = jax.tree.map(lambda x: x[0], b.init_on(b.shardings(keys, 1))(keys))
    demos = ts.demos  # the whole recording, kept for the DAPG term
    mean, _ = tr_policy(tr, ts.params, demos.obs)
    err = float(jnp.sum(demos.weight * jnp.mean(jnp.sum(jnp.square(jnp.tanh(mean) - demos.action), -1), -1))
                / jnp.sum(demos.weight))
    assert float(jnp.min(demos.weight)) == 1.0 and demos.weight.shape[0] == 2 * 4 * 24  # 2 rounds x 4 envs x 24
    assert err == pytest.approx(float(ts.pretrain_info["pretrain_bc_error"]), rel=1e-4)
    assert err < float(ts.pretrain_info["pretrain_bc_error_start"])

    quiet = lambda s: None
    straight = run_training(mcfg, rcfg, str(tmp_path / "a"), log=quiet)
    half = dataclasses.replace(mcfg, num_updates=2)
    run_training(half, rcfg, str(tmp_path / "b"), log=quiet)
    resumed = run_training(mcfg, rcfg, str(tmp_path / "b"), resume=True, log=quiet)
    assert straight["updates"] == resumed["updates"] == 4
    assert straight["final_eval"] == resumed["final_eval"]
    assert straight["warm_start"] == resumed["warm_start"]
    with open(tmp_path / "a" / "metrics.csv") as fa, open(tmp_path / "b" / "metrics.csv") as fb:
        assert fa.read() == fb.read()
    shape = jax.eval_shape(build(mcfg).init, keys)
    sa = ckpt.restore(str(tmp_path / "a" / "checkpoints"), shape)[0]
    sb = ckpt.restore(str(tmp_path / "b" / "checkpoints"), shape)[0]
    assert_trees_equal(sa, sb)


def test_residual_policy_acts_on_the_reach_controller():
    """With residual 'reach' the environment is sent clip(reach(s) + scale * a, -1, 1) at every
    control step, in the training rollout and in the evaluation alike: a zero policy output
    sends reach's own action, and a constant one shifts it by scale * a (clipped to the box)."""
    from tamarl_jax.envs.scripted import reach_policy
    from tamarl_jax.train.evaluate import _episode_fn

    mcfg, _ = load_config(TINY, overrides=["mappo.residual=reach", "mappo.residual_scale=0.5", "mappo.num_envs=2",
                                           "mappo.rollout_len=4", "mappo.minibatch_size=16"])
    tr = on_policy.make_train(mcfg, PPO)
    s = tr.env.reset(jax.random.PRNGKey(3))
    base = reach_policy(tr.env)(s.pipeline_state)
    zero = jnp.zeros_like(base)
    np.testing.assert_allclose(tr.action_filter(zero, s), base, atol=1e-6)
    shift = jnp.full_like(base, 0.4)
    np.testing.assert_allclose(tr.action_filter(shift, s), np.clip(np.asarray(base) + 0.2, -1, 1), atol=1e-6)
    # residual_scale's direction and size: a quarter of the scale, a quarter of the shift
    quarter = on_policy._residual(dataclasses.replace(mcfg, residual_scale=0.125), tr.env)[0]
    np.testing.assert_allclose(quarter(shift, s), np.clip(np.asarray(base) + 0.05, -1, 1), atol=1e-6)
    # the evaluation sends the same: one episode of a policy that always outputs 0 is reach's episode
    from tamarl_jax.envs import eval_layouts

    layouts = eval_layouts(tr.env, 1, 0)
    keys = jax.random.split(jax.random.PRNGKey(1), 1)
    one = lambda l, k, f: _episode_fn(tr.env, f, layouts, keys, hold=1, action_filter=tr.action_filter)(None, l, k)
    res = jax.jit(lambda: one(jax.tree.map(lambda x: x[0], layouts), keys[0], lambda _, st: jnp.zeros_like(base)))()
    ref = jax.jit(lambda: _episode_fn(tr.env, lambda _, st: reach_policy(tr.env)(st.pipeline_state), layouts, keys,
                                      hold=1)(None, jax.tree.map(lambda x: x[0], layouts), keys[0]))()
    assert float(res[0]["completion_rate"]) == float(ref[0]["completion_rate"])
    np.testing.assert_allclose(res[1].rod.x, ref[1].rod.x, atol=1e-5)


@pytest.mark.parametrize("fields,name", [({"residual": "scripted"}, "residual"), ({"residual_scale": 0.0}, "residual_scale"),
                                         ({"residual": "reach", "pretrain": PT.PretrainConfig(demonstrator="reach")},
                                          "residual")])
def test_residual_fields_are_validated(fields, name):
    from tamarl_jax.algos.on_policy import MAPPOConfig
    from tamarl_jax.checks import ConfigError

    with pytest.raises(ConfigError, match=rf"mappo\.{name} must be"):
        MAPPOConfig(**fields).validate()
