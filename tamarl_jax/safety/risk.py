"""The risk model of the safety layer: the predicted linking of the arms after the next control
step(s) as a function of the joint action, and its Jacobian, by differentiating through the rod
dynamics and the Gauss integrals.

s'(a) is ``horizon`` control steps of ``physics.step`` from the current rod state with the joint
action a (N, A) held (contact as in the environment, or off with ``lookahead_contact`` False).
For each arm pair p = (j, k), j < k, the constraint value is r_p(a) = a1 |Lk_jk(s'(a))|: the
linking term of TP (eq. 21) for that pair. TP's other terms, a2 tanh(|Br| / c1) and
a3 I_entangled, do not depend on a continuously: |Br| changes only when the tips swap order
(integer letters) and the indicator is a step function of the same |Lk|, so their gradient is 0
almost everywhere and the differentiable part of TP(s'(a)) is a1 max_p |Lk_p(s'(a))|.

``linearise`` returns r(a0) (P,) and its Jacobian J (P, N * A) by reverse-mode differentiation
(``jax.jacrev``, P backward passes vmapped): r(a) ~ r(a0) + J (a - a0).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics as P
from tamarl_jax import topology as topo


def pair_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(j, k) index arrays of the n (n - 1) / 2 arm pairs, j < k."""
    j, k = np.triu_indices(n, 1)
    return j, k


def lookahead_params(p: P.RodParams, contact: bool) -> P.RodParams:
    """The physics parameters of the lookahead: the environment's, with contact switched off
    when ``contact`` is False, else with every substep's contact solve run for the warm-started
    substeps' ``contact_iterations_warm`` Jacobi iterations (the environment runs more in the
    first substep of a control step; one static count makes the loop reverse-differentiable)."""
    if not contact or not p.contact:
        return dataclasses.replace(p, contact=False)
    return dataclasses.replace(p, contact_iterations=p.contact_iterations_warm)


def predict_shapes(p: P.RodParams, rod: P.RodState, action: jax.Array, obstacles, workspace, horizon: int) -> jax.Array:
    """Centrelines (N, M, 3) [m] after ``horizon`` control steps of the dynamics with ``action``
    (N, A) held, from ``rod``."""
    def one(r, _):
        return P.step(p, r, action, obstacles, workspace)[0], None

    rod, _ = jax.lax.scan(one, rod, None, horizon)
    return rod.x


def pair_linking(x: jax.Array) -> jax.Array:
    """Signed open-chain Lk (P,) of the arm pairs j < k of centrelines x (N, M, 3)."""
    j, k = pair_index(x.shape[0])
    return topo.linking_matrix(x)[j, k]


def linearise(p: P.RodParams, rod: P.RodState, a0: jax.Array, obstacles, workspace, horizon: int, a1: float):
    """(r0 (P,), J (P, N * A), lk0 (P,)): the predicted pair risks a1 |Lk_p(s'(a0))|, their
    Jacobian with respect to the flattened joint action at a0, and the signed predicted Lk."""
    shape = a0.shape

    def lk_of(a_flat):
        return pair_linking(predict_shapes(p, rod, a_flat.reshape(shape), obstacles, workspace, horizon))

    flat = a0.reshape(-1)
    lk0, vjp = jax.vjp(lk_of, flat)
    basis = jnp.eye(lk0.shape[0], dtype=lk0.dtype)
    (jac,) = jax.vmap(vjp)(basis)
    sign = jnp.where(lk0 >= 0, 1.0, -1.0).astype(lk0.dtype)
    return a1 * jnp.abs(lk0), a1 * sign[:, None] * jac, lk0


def linearise_max(p: P.RodParams, rod: P.RodState, a0: jax.Array, obstacles, workspace, horizon: int, a1: float):
    """(r0 (1,), g (1, N * A), lk0 (P,)): the largest predicted pair risk a1 max_p |Lk_p(s'(a0))|
    (the action-dependent part of TP) and its gradient, one backward pass (the gradient of the
    maximum is that of the pair attaining it)."""
    shape = a0.shape

    def lk_of(a_flat):
        return pair_linking(predict_shapes(p, rod, a_flat.reshape(shape), obstacles, workspace, horizon))

    flat = a0.reshape(-1)
    lk0, vjp = jax.vjp(lk_of, flat)
    i = jnp.argmax(jnp.abs(lk0))
    sign = jnp.where(lk0[i] >= 0, 1.0, -1.0).astype(lk0.dtype)
    (g,) = vjp(jnp.zeros_like(lk0).at[i].set(sign))
    return a1 * jnp.abs(lk0[i])[None], a1 * g[None], lk0
