"""Multi-agent algorithms for the arm agents: the PPO family (MAPPO, TA-MAPPO, HAPPO, HATRPO) and
the off-policy actor-critics (MADDPG, MASAC, QDDPG, MAAC, FACMAC and their TA variants).

``core`` holds what they share (the common config, the ``Trainer``, input normalisation, the
discounts), ``losses`` the PPO family's losses, ``on_policy`` and ``off_policy`` the two
programs, one module per algorithm its own part, and ``registry`` the table of all of them.
"""

from tamarl_jax.algos.core import CommonConfig, Trainer, make_env_for
from tamarl_jax.algos.gae import gae
from tamarl_jax.algos.networks import Actor, Critic, squashed_log_prob
from tamarl_jax.algos.off_policy import OffPolicyConfig
from tamarl_jax.algos.on_policy import Hooks, MAPPOConfig, TrainState, Transition
from tamarl_jax.algos.registry import config_for, make_train
from tamarl_jax.algos.value_norm import ValueNorm

__all__ = ["gae", "CommonConfig", "Hooks", "MAPPOConfig", "TrainState", "Trainer", "Transition", "make_env_for",
           "make_train", "config_for", "Actor", "Critic", "squashed_log_prob", "ValueNorm", "OffPolicyConfig"]
