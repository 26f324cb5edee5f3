"""The multi-arm maintenance environment: scenarios, task chains, topology-aware state, rewards."""

from tamarl_jax.envs import tasks
from tamarl_jax.envs.arms_env import ArmsEnv, EnvState, eval_layouts
from tamarl_jax.envs.registry import make_env
from tamarl_jax.envs.config import ConfigError, EnvConfig, load

__all__ = ["tasks", "ArmsEnv", "EnvState", "eval_layouts", "make_env", "ConfigError", "EnvConfig", "load"]
