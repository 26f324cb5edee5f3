"""Fixtures shared by several test modules (built once per session: they compile an environment)."""

import os

# the suite is a CPU suite (several workers at once): on a machine with a GPU, keep JAX off it
# unless the caller chose a platform
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

from tamarl_jax.envs import make_env  # noqa: E402
from tamarl_jax.envs.scripted import reach_policy  # noqa: E402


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
