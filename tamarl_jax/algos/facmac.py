"""FACMAC (Peng et al. 2021, "Factored Multi-Agent Centralised Policy Gradients"):
deterministic tanh actors with Gaussian exploration noise, a factored critic (per-arm utilities
Q_i(o_i, a_i) mixed by a monotonic, state-conditioned network, ``critics.FactoredQ``), and the
centralised policy gradient through the mixer.

The arms' rewards are individual; FACMAC learns one team value, so its reward is their mean
r_tot = (1 / N) sum_j r_j. Critic: mean over the batch of (Q_tot(s, o, a) - y)^2 with
y = r_tot + d Q'_tot(s', o', mu'(o')) (target networks). Actor: -mean Q_tot(s, o, mu(o_1) ..
mu(o_N)), all arms' actions from the current policy at once (the centralised gradient), unlike
MADDPG's one-arm-at-a-time gradient with the other actions from the batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.algos import critics
from tamarl_jax.algos.actor_critic import Losses, policy_sample


def make(cfg, action_size: int) -> Losses:
    actor = critics.DeterministicActor(action_size, cfg.hidden)
    critic = critics.FactoredQ(cfg.critic_hidden, cfg.mixing_embed)

    def critic_loss(cp, params, target, b, key):
        a2, _ = policy_sample(actor, False, target["actor"], b.next_obs, None)
        q2, _ = critic.apply(target["critic"], b.next_global_state, b.next_obs, a2)
        y = jax.lax.stop_gradient(jnp.mean(b.reward, axis=-1) + b.discount * q2)
        qt, _ = critic.apply(cp, b.global_state, b.obs, b.action)
        return jnp.mean(jnp.square(qt - y)), {"q_mean": jnp.mean(qt)}

    def actor_loss(ap, params, b, key):
        a_new, _ = policy_sample(actor, False, ap, b.obs, None)
        qt, _ = critic.apply(params["critic"], b.global_state, b.obs, a_new)
        return -jnp.mean(qt), {"q_mean": jnp.mean(qt)}

    return Losses(actor=actor, critic=critic, stochastic=False, critic_init=critic.init, critic_loss=critic_loss,
                  actor_loss=actor_loss)
