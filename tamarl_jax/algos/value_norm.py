"""Running normalisation of value targets (the MAPPO ``ValueNorm``: debiased exponential moments)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ValueNorm:
    """Exponential running mean and mean square of the value targets with bias correction.

    The critic predicts normalised values; ``denormalize`` maps them back to returns.
    """

    mean: jax.Array
    mean_sq: jax.Array
    debias: jax.Array
    beta: float = struct.field(pytree_node=False, default=0.999)
    eps: float = struct.field(pytree_node=False, default=1e-5)

    @staticmethod
    def init(beta: float = 0.999) -> "ValueNorm":
        z = jnp.zeros((), jnp.float32)
        return ValueNorm(mean=z, mean_sq=z, debias=z, beta=beta)

    def update(self, x: jax.Array, weight: jax.Array | None = None) -> "ValueNorm":
        """Moments after one batch of targets ``x`` (any shape); with ``weight`` (0/1, the shape
        of ``x``) only the entries of weight 1 count, and a batch without any changes nothing."""
        b = self.beta
        if weight is None:
            m1, m2 = jnp.mean(x), jnp.mean(jnp.square(x))
        else:
            w = jnp.asarray(weight, x.dtype)
            n = jnp.sum(w)
            m1 = jnp.sum(w * x) / jnp.maximum(n, 1.0)
            m2 = jnp.sum(w * jnp.square(x)) / jnp.maximum(n, 1.0)
            b = jnp.where(n > 0, b, 1.0)  # no entries: the moments stay
        return self.replace(mean=b * self.mean + (1 - b) * m1,
                            mean_sq=b * self.mean_sq + (1 - b) * m2,
                            debias=b * self.debias + (1 - b))

    def stats(self) -> tuple[jax.Array, jax.Array]:
        """(mean, std) of the targets seen so far; (0, 1) before the first update."""
        d = jnp.maximum(self.debias, self.eps)
        mean = self.mean / d
        var = jnp.maximum(self.mean_sq / d - jnp.square(mean), 1e-2)
        fresh = self.debias < self.eps
        return jnp.where(fresh, 0.0, mean), jnp.where(fresh, 1.0, jnp.sqrt(var))

    def normalize(self, x: jax.Array) -> jax.Array:
        m, s = self.stats()
        return (x - m) / s

    def denormalize(self, y: jax.Array) -> jax.Array:
        m, s = self.stats()
        return y * s + m
