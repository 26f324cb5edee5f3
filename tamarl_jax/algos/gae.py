"""Generalised advantage estimation with a per-step discount (fixed or the dynamic eq. 28)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def gae(rewards: jax.Array, values: jax.Array, dones: jax.Array, gammas: jax.Array, last_value: jax.Array,
        lam: float) -> tuple[jax.Array, jax.Array]:
    """(advantages, returns), both shaped like ``rewards`` (T, ...).

    values[t] = V(s_t); last_value = V(s_T); dones[t] = 1 when the episode ended after step t
    (no bootstrap from s_{t+1}); gammas[t] the discount of step t. Recursion:
    delta_t = r_t + gamma_t (1 - d_t) V(s_{t+1}) - V(s_t),
    A_t = delta_t + gamma_t lambda (1 - d_t) A_{t+1}; returns = A + V.
    """
    not_done = 1.0 - dones.astype(rewards.dtype)
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    deltas = rewards + gammas * not_done * next_values - values
    decay = gammas * lam * not_done

    def back(acc, x):
        delta, k = x
        acc = delta + k * acc
        return acc, acc

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (deltas, decay), reverse=True)
    return adv, adv + values
