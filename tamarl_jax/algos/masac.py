"""MASAC: multi-agent soft actor-critic (Haarnoja et al. 2018 with MADDPG's centralised
critics): tanh-Gaussian actors (log-probability with the tanh log-det correction,
``networks.squashed_log_prob``), twin agent-specific centralised critics Q^1_j, Q^2_j, and a
learned temperature alpha (its loss, in ``off_policy``: -log(alpha) (log pi + target entropy)).

Critic: sum over the twins k of the mean over batch and arms of (Q^k_j(s, o_j, a) - y_j)^2 with
y_j = r_j + d (min_k Q'^k_j(s', o'_j, a') - alpha log pi(a'_j | o'_j)), a' sampled from the
current policy at o' (the target critics; SAC has no target actor). Actor: mean_j of
alpha log pi(a~_j | o_j) - min_k Q^k_j(s, o_j, a_1 .. a~_j .. a_N), a~_j a reparameterised sample
and the other arms' actions from the batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.algos import critics
from tamarl_jax.algos.actor_critic import Losses, policy_sample, with_own_action


def soft_target(reward, discount, next_q_twins, next_log_prob, alpha):
    """y = r + d (min_k Q'^k - alpha log pi) (B, N) from rewards (B, N), discounts (B,), twin
    next values (2, B, N), next log-probabilities (B, N) and the temperature."""
    return reward + discount[:, None] * (jnp.min(next_q_twins, axis=0) - alpha * next_log_prob)


def make(cfg, action_size: int, critic_cls=None, **critic_kwargs) -> Losses:
    """MASAC's networks and losses; ``critic_cls`` / ``critic_kwargs`` swap in another critic
    of the same call signature (MAAC's attention critic)."""
    actor = critics.GaussianActor(action_size, cfg.hidden)
    if critic_cls is None:
        critic_cls, critic_kwargs = critics.CentralQ, {"hidden": cfg.critic_hidden}
    critic = critics.ensemble(critic_cls, 2, **critic_kwargs)
    critic_own = critics.ensemble(critic_cls, 2, per_arm=True, **critic_kwargs)  # same parameters

    def q(p, s, obs, a):
        return critic.apply(p, s, obs, a)[..., 0]  # (2, ..., N)

    def critic_loss(cp, params, target, b, key):
        alpha = jnp.exp(params["log_alpha"])
        a2, logp2 = policy_sample(actor, True, params["actor"], b.next_obs, key)
        y = soft_target(b.reward, b.discount, q(target["critic"], b.next_global_state, b.next_obs, a2), logp2, alpha)
        y = jax.lax.stop_gradient(y)
        qv = q(cp, b.global_state, b.obs, b.action)
        return jnp.sum(jnp.mean(jnp.square(qv - y[None]), axis=(1, 2))), {"q_mean": jnp.mean(qv)}

    def actor_loss(ap, params, b, key):
        alpha = jax.lax.stop_gradient(jnp.exp(params["log_alpha"]))
        a_new, logp = policy_sample(actor, True, ap, b.obs, key)
        joint = with_own_action(a_new, b.action)
        qv = jnp.min(critic_own.apply(params["critic"], b.global_state, b.obs, joint)[..., 0], axis=0)  # (B, N)
        return jnp.mean(alpha * logp - qv), {"q_mean": jnp.mean(qv), "log_prob": jnp.mean(logp)}

    return Losses(actor=actor, critic=critic, stochastic=True, critic_init=critic.init, critic_loss=critic_loss,
                  actor_loss=actor_loss)
