"""Actor and critic networks and the tanh-squashed Gaussian policy.

The actor is shared by all arms (the arm one-hot is part of the local observation). It outputs
the mean of a diagonal Gaussian over a pre-squash action u; the executed action is tanh(u) in
(-1, 1)^A. Log-probabilities are evaluated at the stored u, so no atanh of a saturated action is
ever taken: log pi(a) = log N(u; mu, sigma) - sum_i log(1 - tanh(u_i)^2).
"""

from __future__ import annotations

from typing import Sequence

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.algos.layers import dense


class Actor(nn.Module):
    """obs (..., O) -> (mean (..., A), log_std (A,)); state-independent log standard deviation."""

    action_size: int
    hidden: Sequence[int] = (128, 128)
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = obs
        for h in self.hidden:
            x = nn.tanh(dense(h, np.sqrt(2))(x))
        mean = dense(self.action_size, 0.01)(x)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        return mean, log_std


class Critic(nn.Module):
    """Centralised, agent-specific critic: (global state (..., G), the agent's own local
    observation (..., O), which carries its one-hot) -> normalised V (...). With
    ``risk_classes`` > 0 it also returns logits (..., risk_classes) of a topology-risk head on the
    same torso (the auxiliary task of TA-MAPPO: the topology status of the next state)."""

    hidden: Sequence[int] = (128, 128)
    risk_classes: int = 0

    @nn.compact
    def __call__(self, global_state: jax.Array, agent_obs: jax.Array):
        x = jnp.concatenate([global_state, agent_obs], axis=-1)
        for h in self.hidden:
            x = nn.tanh(dense(h, np.sqrt(2))(x))
        v = dense(1, 1.0)(x)[..., 0]
        if self.risk_classes:
            return v, dense(self.risk_classes, 0.01)(x)
        return v


def base_dist(mean: jax.Array, log_std: jax.Array) -> distrax.Normal:
    return distrax.Normal(mean, jnp.exp(jnp.broadcast_to(log_std, mean.shape)))


def squashed_log_prob(mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
    """log density of a = tanh(u) under the squashed Gaussian, summed over the last axis."""
    lp = base_dist(mean, log_std).log_prob(u)
    return jnp.sum(lp - distrax.Tanh().forward_log_det_jacobian(u), axis=-1)


def sample_squashed(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(u, a = tanh(u), log pi(a)) for one draw per leading index."""
    u = base_dist(mean, log_std).sample(seed=key)
    return u, jnp.tanh(u), squashed_log_prob(mean, log_std, u)


def base_entropy(mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Entropy of the pre-squash Gaussian summed over the action axis (the entropy bonus)."""
    return jnp.sum(base_dist(mean, log_std).entropy(), axis=-1)


def squashed_entropy(mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
    """Entropy (nats) of the executed action a = tanh(u), one-sample estimate at the stored u,
    summed over the action axis: H[a] = H[u] + E[sum_i log(1 - tanh(u_i)^2)].

    The Gaussian part is exact. The log-det part is evaluated at u re-expressed as
    mean + std * eps with eps = (u - mean) / std held fixed (the noise that drew u), so its
    gradient is the reparameterised one. Averaged over on-policy samples this estimates the
    squashed policy's entropy, which, unlike the pre-squash entropy, falls when a wider Gaussian
    only saturates tanh.
    """
    std = jnp.exp(jnp.broadcast_to(log_std, mean.shape))
    eps = jax.lax.stop_gradient((u - mean) / std)
    u_rep = mean + std * eps
    return base_entropy(mean, log_std) + jnp.sum(distrax.Tanh().forward_log_det_jacobian(u_rep), axis=-1)
