"""Running mean and variance of observation vectors, for input normalisation (brax's
``running_statistics``, PureJaxRL's ``NormalizeVecObservation``).

Moments are merged batch by batch with Chan et al.'s parallel formula, so the result equals the
mean and (population) variance of all vectors seen, whatever the batch split. ``normalize``
divides by max(std, ``std_min``): a feature that has barely varied so far (a rare status flag,
an empty obstacle slot) is amplified at most 1 / std_min times, not without bound; nothing is
clipped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningMoments:
    """count () of vectors seen, their mean (D,) and population variance (D,), float32."""

    count: jax.Array
    mean: jax.Array
    var: jax.Array
    std_min: float = struct.field(pytree_node=False, default=0.05)

    @staticmethod
    def init(size: int, std_min: float = 0.05) -> "RunningMoments":
        """No vectors seen: ``normalize`` is the identity until the first ``update``."""
        return RunningMoments(count=jnp.zeros((), jnp.float32), mean=jnp.zeros((size,), jnp.float32),
                              var=jnp.ones((size,), jnp.float32), std_min=std_min)

    def update(self, x: jax.Array) -> "RunningMoments":
        """Moments after also seeing the vectors ``x`` (..., D) (all leading axes are samples)."""
        xb = jnp.reshape(x, (-1, self.mean.shape[0])).astype(jnp.float32)
        nb = jnp.float32(xb.shape[0])
        mb = jnp.mean(xb, axis=0)
        vb = jnp.mean(jnp.square(xb - mb), axis=0)
        n = self.count + nb
        delta = mb - self.mean
        mean = self.mean + delta * (nb / n)
        m2 = self.var * self.count + vb * nb + jnp.square(delta) * (self.count * nb / n)
        return self.replace(count=n, mean=mean, var=m2 / n)

    def normalize(self, x: jax.Array) -> jax.Array:
        """(x - mean) / max(std, std_min) along the last axis; x unchanged before any update."""
        y = (x - self.mean) / jnp.maximum(jnp.sqrt(self.var), self.std_min)
        return jnp.where(self.count > 0, y, x)
