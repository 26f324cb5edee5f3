"""Fixtures shared by several test modules (built once per session: they compile an environment)."""

import os

# the suite is a CPU suite (several workers at once): on a machine with a GPU, keep JAX off it
# unless the caller chose a platform
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Most of the suite's time is XLA compilation of small programs that then run for a few steps:
# LLVM's optimisation level 0 compiles them about 30 % faster (measured on 2 cores), and XLA's
# older loop emitters instead of its fusion emitters (xla_cpu_use_fusion_emitters=false) another
# 30-45 % (the tiny training config's 2-update chunk 22.8 -> 13.9 s, its evaluation 16.4 -> 8.3 s). The
# learning tests, whose measured figures depend on their programs' rounding, name their
# programs' options themselves. A caller's XLA_FLAGS are used as given.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")

# One XLA compilation cache per pytest run, shared by its workers: several test files compile the
# same programs (the simple scenario's reset and step), and the second compile becomes a cache
# read. The directory is made by the controlling process (workers inherit the variable), starts
# empty, so a run measures cold compiles once, and is removed when the run ends. A caller's
# JAX_COMPILATION_CACHE_DIR is used as given and kept.
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    import tempfile

    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="tamarl-jax-xla-cache-")

# The same for the environments' reach tables (envs/reach.py): one disk cache per pytest run,
# shared by its workers and subprocesses, empty at the start, so the suite never reads a table
# left by another checkout and settles each arm model once rather than once per process.
_OWN_TABLES = None
if "TAMARL_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    import tempfile

    _OWN_TABLES = os.environ["TAMARL_CACHE_DIR"] = tempfile.mkdtemp(prefix="tamarl-jax-tables-")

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


# The suite's test files, longest first (their summed test times on 2 cores, about 250 s down to 30 s): the
# workers take whole files in collection order (``--dist loadfile`` with
# ``--no-loadscope-reorder`` in pyproject.toml), so the long files start first and the short ones
# fill the end, and the workers finish together. Files not named keep their order after these.
# test_train_cli.py comes before test_sharding.py: the latter's one-device programs are the
# former's (the same short tiny config), read from the compilation cache when they were built.
LONGEST_FIRST = ("test_full_model.py", "test_train_cli.py", "test_env.py", "test_safety.py", "test_sharding.py", "test_off_policy.py",
                 "test_physics_dynamics.py", "test_learning.py", "test_mappo.py", "test_scheduler.py", "test_registry.py",
                 "test_physics_statics.py", "test_physics_api.py", "test_braid.py", "test_notebooks.py", "test_happo.py",
                 "test_training_wiring.py", "test_physics_solvers.py", "test_reach_cache.py",
                 "test_packaging.py", "test_env_api.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_unconfigure(config):
    import shutil

    for own in (_OWN_CACHE, _OWN_TABLES):
        if own is not None:
            shutil.rmtree(own, ignore_errors=True)
