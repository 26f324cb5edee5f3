"""Multi-agent algorithms for the arm agents: the PPO family (MAPPO, TA-MAPPO, HAPPO, HATRPO) and
the off-policy actor-critics (MADDPG, MASAC, QDDPG, MAAC, FACMAC and their TA variants);
``registry`` maps every algorithm name to its config class and ``make_train``."""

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
from tamarl_jax.algos.off_policy import OffPolicyConfig
from tamarl_jax.algos.value_norm import ValueNorm

__all__ = ["gae", "Hooks", "MAPPOConfig", "TrainState", "Trainer", "Transition", "make_env_for", "make_train",
           "ppo_update", "Actor", "Critic", "squashed_log_prob", "ValueNorm", "OffPolicyConfig"]
