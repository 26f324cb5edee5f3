"""MADDPG (Lowe et al. 2017): deterministic tanh actors, Gaussian exploration noise, and an
agent-specific centralised critic Q_j(s, o_j, a_1..a_N) per arm (one parameter set; o_j
carries the arm one-hot).

Critic: mean over the batch and the arms of (Q_j(s, o_j, a) - y_j)^2 with the TD target
y_j = r_j + d Q'_j(s', o'_j, mu'(o'_1) .. mu'(o'_N)) (target critic and target actor; d the
stored discount). Actor: -mean_j Q_j(s, o_j, a_1 .. mu(o_j) .. a_N), each arm's own action from
the current policy and the others' from the batch, as in the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.algos import critics
from tamarl_jax.algos.actor_critic import Losses, policy_sample, with_own_action


def td_target(reward, discount, next_q):
    """y = r + d Q' (B, N) from rewards (B, N), discounts (B,) and next-state values (B, N)."""
    return reward + discount[:, None] * next_q


def make(cfg, action_size: int) -> Losses:
    """MADDPG's networks and losses."""
    actor = critics.DeterministicActor(action_size, cfg.hidden)
    critic = critics.CentralQ(cfg.critic_hidden)
    critic_own = critics.CentralQ(cfg.critic_hidden, per_arm=True)  # the same parameters, one joint action per arm

    def q(p, s, obs, a):
        return critic.apply(p, s, obs, a)[..., 0]

    def critic_loss(cp, params, target, b, key):
        a2, _ = policy_sample(actor, False, target["actor"], b.next_obs, None)
        y = jax.lax.stop_gradient(td_target(b.reward, b.discount, q(target["critic"], b.next_global_state, b.next_obs, a2)))
        qv = q(cp, b.global_state, b.obs, b.action)
        return jnp.mean(jnp.square(qv - y)), {"q_mean": jnp.mean(qv)}

    def actor_loss(ap, params, b, key):
        a_new, _ = policy_sample(actor, False, ap, b.obs, None)
        joint = with_own_action(a_new, b.action)  # (B, N_j, N, A)
        qv = critic_own.apply(params["critic"], b.global_state, b.obs, joint)[..., 0]
        return -jnp.mean(qv), {"q_mean": jnp.mean(qv)}

    return Losses(actor=actor, critic=critic, stochastic=False, critic_init=critic.init, critic_loss=critic_loss,
                  actor_loss=actor_loss)
