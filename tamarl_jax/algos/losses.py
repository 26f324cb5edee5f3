"""Policy-gradient losses shared by the PPO family (arms and scheduler)."""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp


def weighted_mean(x: jax.Array, weight: Optional[jax.Array] = None) -> jax.Array:
    """mean(x), or sum(weight x) / sum(weight) (0 where every weight is 0)."""
    if weight is None:
        return jnp.mean(x)
    w = jnp.asarray(weight, x.dtype)
    return jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1e-8)


def clipped_surrogate(ratio: jax.Array, adv: jax.Array, clip_eps: float, factor=1.0,
                      weight: Optional[jax.Array] = None) -> jax.Array:
    """PPO's clipped objective to minimise, -mean(factor * min(r A, clip(r, 1 - eps, 1 + eps) A)),
    with the advantages A normalised over the minibatch; ``factor`` is HAPPO's M (1 for PPO).
    With ``weight`` (0/1 of the shape of ``ratio``) the means and the advantage moments run over
    the entries of weight 1 only (the scheduler's decision steps)."""
    mu = weighted_mean(adv, weight)
    sd = jnp.sqrt(weighted_mean(jnp.square(adv - mu), weight))
    adv = (adv - mu) / (sd + 1e-8)
    obj = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv)
    return -weighted_mean(factor * obj, weight)
