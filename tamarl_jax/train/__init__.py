"""Training runs: YAML configs, the chunked training loop, orbax checkpoints, evaluation, plots."""

from tamarl_jax.train.config import RunConfig, TrainConfigError, load_config
from tamarl_jax.train.runner import build, run_training

__all__ = ["RunConfig", "TrainConfigError", "load_config", "build", "run_training"]
