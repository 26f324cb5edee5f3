"""Fixtures shared by several test modules (built once per session: they compile an environment)."""

import jax
import pytest

from tamarl_jax.envs import make_env
from tamarl_jax.envs.scripted import reach_policy


@pytest.fixture(scope="session")
def simple_reach_states():
    """(env, [brax states], jitted step) of the simple scenario: a reset and 7 steps of the reach
    controller."""
    env = make_env("simple")
    pol = reach_policy(env)
    step = jax.jit(env.step)
    states = [env.reset(jax.random.PRNGKey(11))]
    for _ in range(7):
        states.append(step(states[-1], pol(states[-1].pipeline_state)))
    return env, states, step
