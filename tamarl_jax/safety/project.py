"""Projections of a proposed action onto a safe set: box limits and linearised risk constraints.

Notation (Dalal et al. 2018, "Safe Exploration in Continuous Action Spaces"): a0 the proposed
joint action (n,), lo <= a <= hi its box, c_i(a) ~ c_i(a0) + g_i . (a - a0) the linearisation of
constraint i around a0, tau_i its bound. The safe action is the Euclidean projection

    a* = argmin ||a - a0||^2  s.t.  lo <= a <= hi,  c_i(a0) + g_i . (a - a0) <= tau_i.

With one constraint (``project_halfspace``) a* = clip(a0 - lambda* g, lo, hi), lambda* >= 0 the
root of the piecewise-linear, non-increasing function phi(lambda) = g . (clip(a0 - lambda g) - a0)
- (tau - c(a0)); without the box this is Dalal's closed form lambda* = max(0, (c(a0) - tau) /
(g . g)). With several (``project_qp``) the QP is solved by qpax's primal-dual interior point
method, with an elastic slack (penalised in the cost) so that an infeasible linearisation returns
the least-violating action instead of failing; the slack is reported.

Both are differentiable in a0 (and in g, c, tau): the half-space projection computes lambda* by
bisection under ``stop_gradient`` to find the active set, then re-evaluates lambda* in closed form
on it, so gradients are those of the piecewise-smooth exact projection (one-sided at kinks); the
QP is differentiated by qpax through its KKT conditions.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Projection:
    """Result of a projection: ``action`` (n,) the safe action, ``multiplier`` (m,) lambda* of
    each linear constraint (0 where inactive), ``violation`` () how far the returned action still
    violates the linearised constraints (max_i of c_i + g_i . (a - a0) - tau_i, clipped at 0; > 0
    only when the constraints and the box have no common point)."""

    action: jax.Array
    multiplier: jax.Array
    violation: jax.Array


def _check(a0, g, lo, hi):
    chex.assert_rank(a0, 1)
    chex.assert_equal_shape([a0, lo, hi])
    chex.assert_axis_dimension(g, -1, a0.shape[0])


def project_halfspace(a0: jax.Array, g: jax.Array, c0: jax.Array, tau: jax.Array, lo: jax.Array, hi: jax.Array,
                      iters: int = 40) -> Projection:
    """Exact projection of a0 (n,) onto {lo <= a <= hi, c0 + g . (a - a0) <= tau}, g (n,), c0 and
    tau scalars; a0 is assumed inside the box. Where the half-space misses the box the returned
    action is the box point that minimises g . a (the constraint's best effort) and ``violation``
    is its remaining excess."""
    _check(a0, g, lo, hi)
    slack = tau - c0                         # allowed change of g . a

    def phi(lam):
        return jnp.dot(g, jnp.clip(a0 - lam * g, lo, hi) - a0) - slack

    gg = jnp.dot(g, g)
    active = (slack < 0) & (gg > 0)
    # bisection bracket: lambda_max moves every coordinate with g_i != 0 to its bound
    span = jnp.max(jnp.where(g != 0, (hi - lo) / jnp.maximum(jnp.abs(g), 1e-30), 0.0))
    lam_hi = jax.lax.stop_gradient(jnp.where(active, span, 0.0))

    def bisect(_, bounds):
        lo_l, hi_l = bounds
        mid = 0.5 * (lo_l + hi_l)
        neg = phi(mid) <= 0                   # phi is non-increasing: the root is at or below mid
        return jnp.where(neg, lo_l, mid), jnp.where(neg, mid, hi_l)

    _, lam_b = jax.lax.fori_loop(0, iters, bisect, (jnp.zeros_like(lam_hi), lam_hi))
    lam_b = jax.lax.stop_gradient(lam_b)
    # the active set at the root: coordinates strictly inside the box move with lambda
    free = jax.lax.stop_gradient((a0 - lam_b * g > lo) & (a0 - lam_b * g < hi))
    a_fixed = jnp.where(free, 0.0, jnp.clip(a0 - lam_b * g, lo, hi))
    g_free = jnp.where(free, g, 0.0)
    # g . a(lambda) - g . a0 = slack on the active set, solved for lambda in closed form
    num = jnp.dot(g_free, a0) + jnp.dot(jnp.where(free, 0.0, g), a_fixed) - jnp.dot(g, a0) - slack
    den = jnp.dot(g_free, g_free)
    ok = active & (den > 0) & (phi(lam_hi) <= 1e-6 * (1.0 + jnp.abs(slack)))
    lam = jnp.where(ok, num / jnp.where(den > 0, den, 1.0), jnp.where(active, lam_hi, 0.0))
    a = jnp.where(active, jnp.where(free, a0 - lam * g, a_fixed), a0)
    a = jnp.clip(a, lo, hi)
    viol = jnp.maximum(c0 + jnp.dot(g, a - a0) - tau, 0.0)
    return Projection(action=a, multiplier=jnp.reshape(lam, (1,)), violation=jnp.where(active, viol, 0.0))


def project_qp(a0: jax.Array, G: jax.Array, c0: jax.Array, tau: jax.Array, lo: jax.Array, hi: jax.Array,
               slack_penalty: float = 1e3, tol: float = 1e-6, kappa: float = 1e-7) -> Projection:
    """Projection of a0 (n,) onto {lo <= a <= hi, c0_i + G_i . (a - a0) <= tau_i} for m
    constraints, G (m, n), c0 and tau (m,), by qpax's interior-point method on the elastic QP
    (slack s_i >= 0 added to each unit-normalised linear constraint, i.e. in action units, at cost
    ``slack_penalty`` * sum s): feasible
    problems give the exact projection, infeasible ones the action of least penalised excess.
    Gradients are qpax's implicit derivatives of the KKT system relaxed to complementarity
    ``kappa`` (exact as kappa -> 0 away from kinks)."""

    _check(a0, G, lo, hi)
    chex.assert_rank(G, 2)
    n = a0.shape[0]
    dtype = a0.dtype
    eye = jnp.eye(n, dtype=dtype)
    # box rows are hard; the linear rows go to the elastic part with their slack, each row scaled
    # to a unit normal (the same half-space) so that the slack is in action units whatever the
    # size of the gradient
    Q = eye
    q = -a0
    scale = 1.0 / jnp.maximum(jnp.linalg.norm(G, axis=-1), 1e-12)
    G_lin = G * scale[:, None]
    h_lin = (tau - c0 + G @ a0) * scale
    G_box = jnp.concatenate([eye, -eye])
    h_box = jnp.concatenate([hi, -lo])
    x = _elastic_qp(Q, q, G_lin, h_lin, G_box, h_box, slack_penalty, tol, kappa)
    x = jnp.clip(x, lo, hi)
    viol = jnp.maximum(jnp.max(c0 + G @ (x - a0) - tau), 0.0)
    # multipliers from the stationarity condition on the linear rows (least squares)
    r = a0 - x
    lam = jnp.maximum(jnp.linalg.lstsq(G.T, r)[0], 0.0)
    return Projection(action=x, multiplier=jax.lax.stop_gradient(lam), violation=viol)


def _elastic_qp(Q, q, G_lin, h_lin, G_box, h_box, penalty, tol, kappa):
    """min 0.5 x'Qx + q'x + penalty * 1's over (x, s), G_lin x - s <= h_lin, s >= 0,
    G_box x <= h_box, with qpax's differentiable primal solve."""
    import qpax

    n, m = Q.shape[0], G_lin.shape[0]
    dtype = Q.dtype
    Qe = jnp.zeros((n + m, n + m), dtype).at[:n, :n].set(Q).at[n:, n:].set(1e-6 * jnp.eye(m, dtype=dtype))
    qe = jnp.concatenate([q, jnp.full((m,), penalty, dtype)])
    Ge = jnp.concatenate([
        jnp.concatenate([G_lin, -jnp.eye(m, dtype=dtype)], 1),
        jnp.concatenate([jnp.zeros((m, n), dtype), -jnp.eye(m, dtype=dtype)], 1),
        jnp.concatenate([G_box, jnp.zeros((G_box.shape[0], m), dtype)], 1),
    ])
    he = jnp.concatenate([h_lin, jnp.zeros((m,), dtype), h_box])
    A = jnp.zeros((0, n + m), dtype)
    b = jnp.zeros((0,), dtype)
    sol = qpax.solve_qp_primal(Qe, qe, A, b, Ge, he, solver_tol=tol, target_kappa=kappa, max_iter=50)
    return sol[:n]
