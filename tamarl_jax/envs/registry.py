"""Every environment by name: the three arm scenarios (or a scenario YAML) and the point-mass
task, all built by ``make_env(name, **overrides)``."""

from __future__ import annotations

from tamarl_jax.envs.arms_env import make_arms_env
from tamarl_jax.envs.point_mass import PointMassEnv

# environments that are not arm scenarios: name -> class built from the overrides as its fields
ENVS = {"point_mass": PointMassEnv}


def make_env(name: str = "simple", **overrides):
    """The environment ``name``: ``point_mass`` (``PointMassEnv(**overrides)``) or an arm
    scenario ("simple", "medium", "complex" or a YAML path) with config overrides, e.g.
    ``make_env("simple", schedule={"time_window": 40})``."""
    if name in ENVS:
        return ENVS[name](**overrides)
    return make_arms_env(name, **overrides)
