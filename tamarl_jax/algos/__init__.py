"""Multi-agent policy-gradient algorithms for the arm agents (MAPPO and TA-MAPPO)."""

from tamarl_jax.algos.gae import gae
from tamarl_jax.algos.mappo import (
    Hooks,
    MAPPOConfig,
    TrainState,
    Trainer,
    Transition,
    make_env_for,
    make_train,
    ppo_update,
)
from tamarl_jax.algos.networks import Actor, Critic, squashed_log_prob
from tamarl_jax.algos.value_norm import ValueNorm

__all__ = ["gae", "Hooks", "MAPPOConfig", "TrainState", "Trainer", "Transition", "make_env_for", "make_train",
           "ppo_update", "Actor", "Critic", "squashed_log_prob", "ValueNorm"]
