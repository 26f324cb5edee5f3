"""QDDPG: MADDPG with a quantile-regression distributional critic (QR-DQN's critic, Dabney et
al. 2018, in DDPG): arm j's critic outputs K quantiles theta_1..K of its return at the
mid-point fractions tau_i = (2 i + 1) / (2 K); the TD target quantiles are
r_j + d theta'_k(s', o'_j, mu'(o')) of the target networks; the loss is the quantile Huber loss;
the actor ascends the critic's mean, (1 / K) sum_i theta_i, as MADDPG's does its Q.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.algos import critics
from tamarl_jax.algos.actor_critic import Losses, policy_sample, with_own_action


def quantile_huber_loss(pred: jax.Array, target: jax.Array, kappa: float) -> jax.Array:
    """Quantile Huber loss of predicted quantiles ``pred`` (..., K) at tau_i = (2 i + 1) / (2 K)
    against target samples ``target`` (..., K'): for u_ij = target_j - pred_i,
    rho_ij = |tau_i - 1{u_ij < 0}| H_kappa(u_ij) / kappa with the Huber function
    H_kappa(u) = u^2 / 2 if |u| <= kappa else kappa (|u| - kappa / 2); summed over i, averaged
    over j and the leading axes."""
    k = pred.shape[-1]
    tau = (2 * jnp.arange(k, dtype=pred.dtype) + 1) / (2 * k)
    u = target[..., None, :] - pred[..., :, None]  # (..., K, K')
    au = jnp.abs(u)
    huber = jnp.where(au <= kappa, 0.5 * jnp.square(u), kappa * (au - 0.5 * kappa))
    rho = jnp.abs(tau[:, None] - (u < 0).astype(pred.dtype)) * huber / kappa
    return jnp.mean(jnp.sum(jnp.mean(rho, axis=-1), axis=-1))


def make(cfg, action_size: int) -> Losses:
    actor = critics.DeterministicActor(action_size, cfg.hidden)
    critic = critics.CentralQ(cfg.critic_hidden, cfg.n_quantiles)
    critic_own = critics.CentralQ(cfg.critic_hidden, cfg.n_quantiles, per_arm=True)

    def critic_loss(cp, params, target, b, key):
        a2, _ = policy_sample(actor, False, target["actor"], b.next_obs, None)
        z2 = critic.apply(target["critic"], b.next_global_state, b.next_obs, a2)  # (B, N, K)
        y = jax.lax.stop_gradient(b.reward[..., None] + b.discount[:, None, None] * z2)
        z = critic.apply(cp, b.global_state, b.obs, b.action)
        return quantile_huber_loss(z, y, cfg.huber_kappa), {"q_mean": jnp.mean(z)}

    def actor_loss(ap, params, b, key):
        a_new, _ = policy_sample(actor, False, ap, b.obs, None)
        joint = with_own_action(a_new, b.action)
        z = critic_own.apply(params["critic"], b.global_state, b.obs, joint)  # (B, N, K)
        qv = jnp.mean(z, axis=-1)
        return -jnp.mean(qv), {"q_mean": jnp.mean(qv)}

    return Losses(actor=actor, critic=critic, stochastic=False, critic_init=critic.init, critic_loss=critic_loss,
                  actor_loss=actor_loss)
