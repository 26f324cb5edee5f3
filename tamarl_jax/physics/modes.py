"""Natural frequencies of the discrete rod: generalised eigenvalues of the elastic energy's Hessian
and the mass matrix of one straight, clamped arm, used to size the explicit scheme's substep and to
report the stiffest modes."""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np

from tamarl_jax.physics import blocktri, hessian, rod
from tamarl_jax.physics.actuation import rest_geometry, section_of_elements
from tamarl_jax.physics.state import hanging_bases, straight_arms


def mass_blocks(p, mat, dtype=jnp.float32):
    """Block-diagonal mass matrix (E, 6) of the unknowns (x_{k+1}, theta_k): node masses [kg] and
    element rotary inertia [kg m^2]."""
    m = jnp.broadcast_to(mat.mass[1:, None], (p.n_elems, 3))
    J = jnp.broadcast_to(mat.J, (p.n_elems, 3))
    return jnp.concatenate([m, J], -1).astype(dtype)


def frequencies(p, length: float | None = None) -> np.ndarray:
    """Angular frequencies [rad/s] (ascending) of the straight, clamped, gravity-free arm of ``p``
    with every section at rest length ``length`` (default ``p.length_min``, the stiffest)."""
    q = dataclasses.replace(p, n_arms=1)
    L = p.length_min if length is None else length
    counts = np.bincount(section_of_elements(q), minlength=q.n_sections)
    rest = np.zeros((1, q.n_sections, 4))
    rest[..., 3] = L * counts / q.n_elems
    rest = jnp.asarray(rest, jnp.float32)
    base = hanging_bases(jnp.zeros((1, 3), jnp.float32))
    x, Q = straight_arms(q, base, rest)
    l_hat, lv_hat, kappa_hat = rest_geometry(q, rest)
    mat = rod.material(q)
    D, Lb = hessian.hessian_blocks(x, Q, jnp.swapaxes(base.rotation, -1, -2), l_hat, lv_hat, kappa_hat, mat)
    H = np.asarray(blocktri.dense(D[0], Lb[0]), np.float64)
    H = 0.5 * (H + H.T)
    m = np.asarray(mass_blocks(q, mat), np.float64).reshape(-1)
    s = 1.0 / np.sqrt(m)
    w2 = np.linalg.eigvalsh(s[:, None] * H * s[None, :])
    return np.sqrt(np.maximum(w2, 0.0))


@functools.lru_cache(maxsize=64)
def highest_frequency(p) -> float:
    """Largest natural frequency [rad/s] of the discrete arm of ``p`` (at the shortest rest length)."""
    return float(frequencies(p)[-1])
