"""The environment-learner contract (``envs.api``): the arms environment and the point-mass task
both satisfy it, ``make_env`` builds both by name, and the accessors read the fields the
environments write."""

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.envs import api, make_env
from tamarl_jax.envs.point_mass import PointMassEnv
from tamarl_jax.envs.wrappers import AutoResetWrapper

ATTRS = ("n_arms", "action_size", "observation_size", "global_state_size", "control_steps", "max_episode_steps")


def _check(env, step: bool = True):
    assert isinstance(env, api.MultiAgentEnv)
    for a in ATTRS:
        v = getattr(env, a)
        assert isinstance(v, int) and not isinstance(v, bool) and v >= 1, (a, v)
    s = AutoResetWrapper(env).reset(jax.random.PRNGKey(0))
    n, o, g = env.n_arms, env.observation_size, env.global_state_size
    assert s.obs.shape == (n, o) and api.global_state(s).shape == (g,)
    assert api.arm_rewards(s).shape == (n,) and api.truncated(s).shape == ()
    assert api.status(s).shape == () and api.topological_pressure(s).shape == ()
    assert api.episode_done(s).shape == () and isinstance(api.episode_metrics(s), dict)
    if not step:
        return
    s2 = AutoResetWrapper(env).step(s, jnp.zeros((n, env.action_size)))
    assert np.all(np.isfinite(np.asarray(api.arm_rewards(s2))))


def test_the_point_mass_task_satisfies_the_contract_and_is_built_by_name():
    env = make_env("point_mass", horizon=7)
    assert isinstance(env, PointMassEnv) and env.max_episode_steps == 7 and env.control_steps == 1
    _check(env)


def test_the_arms_environment_satisfies_the_contract():
    """(Its step is tested in tests/test_env.py; here the attributes and the reset state.)"""
    env = make_env("simple", n_arms=2, n_targets=1, obstacles={"count": 0}, schedule={"time_window": 30})
    _check(env, step=False)
    assert env.control_steps == env.cfg.schedule.control_steps
    assert env.max_episode_steps == env.cfg.schedule.time_window * env.control_steps
