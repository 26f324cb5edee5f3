"""Exact Hessian of the rods' elastic energy in block-tridiagonal form.

Unknowns of a rod with E elements (node 0 clamped) are grouped in E blocks of 6,
b_k = (x_{k+1} [m], theta_k [rad]), theta_k the material-frame rotation of element k
(Q_k -> exp(-[theta_k]x) Q_k). The energy is a sum of element terms (stretch/shear of element k:
x_k, x_{k+1}, theta_k) and Voronoi terms (bend/twist between elements k-1 and k: theta_{k-1},
theta_k), so the Hessian couples neighbouring blocks only. The local Hessians (9 x 9 and 6 x 6) are
assembled into diagonal blocks D (..., E, 6, 6) and sub-diagonal blocks L (..., E, 6, 6)
(L_k = H[b_k, b_{k-1}], L_0 = 0).

:func:`hessian_blocks` uses closed forms: the stretch/shear term exactly (sigma = R(theta) y - e3,
y = Q t / l_hat, with R(theta) = I - [theta]x + [theta]x^2 / 2 to second order); the bend/twist
term through w = a - R b + (a x R b) / 2, the second-order Baker-Campbell-Hausdorff form of the
relative rotation under perturbations a of the element and b of its predecessor, and the 3 x 3
Hessian of the energy in w by autodiff. :func:`hessian_blocks_autodiff` differentiates the energy
functions of :mod:`tamarl_jax.physics.rod` directly (forward over reverse) and is the slow reference
the closed forms are tested against.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.physics import rod


def _local_stretch(z, Q, l_hat, S):
    x0, x1, th = z[0:3], z[3:6], z[6:9]
    return rod.stretch_energy(x0, x1, rod.matmul3(rod.rotation_exp(th), Q), l_hat, S)


def _local_bend(z, Q_prev, Q, lv_hat, kappa_hat, B):
    Rp = rod.matmul3(rod.rotation_exp(z[0:3]), Q_prev)
    Rc = rod.matmul3(rod.rotation_exp(z[3:6]), Q)
    return rod.bend_energy(Rp, Rc, lv_hat, kappa_hat, B)


def hessian_blocks_autodiff(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat: rod.Material):
    """Diagonal and sub-diagonal 6 x 6 blocks (..., E, 6, 6) of the elastic energy's Hessian
    [N/m, N, N m] with respect to (x_{k+1}, theta_k) at the configuration (x (..., M, 3), Q
    (..., E, 3, 3)), clamp frame Q_base (..., 3, 3)."""
    batch = x.shape[:-2]
    zs = jnp.concatenate([x[..., :-1, :], x[..., 1:, :], jnp.zeros(Q.shape[:-1], x.dtype)], -1)
    S = jnp.broadcast_to(mat.S, Q.shape[:-1])
    f = jax.hessian(_local_stretch)
    for _ in range(len(batch) + 1):
        f = jax.vmap(f)
    Hs = f(zs, Q, l_hat, S)  # (..., E, 9, 9): (x_k, x_{k+1}, theta_k)
    Qp = jnp.concatenate([Q_base[..., None, :, :], Q[..., :-1, :, :]], axis=-3)
    zb = jnp.zeros(Q.shape[:-2] + (6,), x.dtype)
    B = jnp.broadcast_to(mat.B, Q.shape[:-1])
    g = jax.hessian(_local_bend)
    for _ in range(len(batch) + 1):
        g = jax.vmap(g)
    Hb = g(zb, Qp, Q, lv_hat, kappa_hat, B)  # (..., E, 6, 6): (theta_{k-1}, theta_k)
    return _assemble(Hs, Hb)


_skew = rod.skew


def _mm(A, B):
    return rod.matmul3(A, B)


def _T(A):
    return jnp.swapaxes(A, -1, -2)


def stretch_parts(x0, x1, Q, l_hat, S, geometric: bool = True):
    """Sub-blocks of the exact local Hessian of :func:`rod.stretch_energy` with t = x1 - x0:
    H_tt (..., 3, 3) [N/m], H_t,theta (..., 3, 3) [N], H_theta,theta (..., 3, 3) [N m]."""
    t = x1 - x0
    y = jnp.sum(Q * t[..., None, :], -1) / l_hat[..., None]
    sigma = y - jnp.array([0.0, 0.0, 1.0], x0.dtype)
    g = S * sigma
    Htt = _mm(_T(Q), S[..., :, None] * Q) / l_hat[..., None, None]
    Yx = _skew(y)
    if not geometric:
        return Htt, _mm(_T(Q), S[..., :, None] * Yx), l_hat[..., None, None] * _mm(_T(Yx), S[..., :, None] * Yx)
    Htq = _mm(_T(Q), S[..., :, None] * Yx - _skew(g))
    eye = jnp.eye(3, dtype=x0.dtype)
    gy = g[..., :, None] * y[..., None, :]
    Hqq = l_hat[..., None, None] * (_mm(_T(Yx), S[..., :, None] * Yx) + 0.5 * (gy + _T(gy))
                                    - jnp.sum(g * y, -1)[..., None, None] * eye)
    return Htt, Htq, Hqq


def stretch_hessian(x0, x1, Q, l_hat, S):
    """Exact local Hessian (..., 9, 9) of :func:`rod.stretch_energy` in (x0, x1, theta)."""
    Htt, Htq, Hqq = stretch_parts(x0, x1, Q, l_hat, S)
    row0 = jnp.concatenate([Htt, -Htt, -Htq], -1)
    row1 = jnp.concatenate([-Htt, Htt, Htq], -1)
    row2 = jnp.concatenate([-_T(Htq), _T(Htq), Hqq], -1)
    return jnp.concatenate([row0, row1, row2], -2)


def bend_parts(Q_prev, Q, lv_hat, kappa_hat, B, geometric: bool = True):
    """Sub-blocks of the exact local Hessian of :func:`rod.bend_energy` in (b, a) = (theta_prev,
    theta): H_bb, H_ab (rows a, columns b), H_aa (..., 3, 3) [N m].

    With R = Q Q_prev^T = exp(-[phi]x), phi = kappa lv_hat, the relative rotation under the
    perturbations is exp(-[w]x) R with w = a - R b + (a x R b) / 2 (second-order BCH), and
    phi(w) = phi + A(phi) w + O(w^2), A(phi) = I + [phi]x / 2 + c(|phi|) [phi]x^2 (the inverse left
    Jacobian of the log map in this sign convention). The energy's Hessian in w is
    A^T K A + sym(G A + [A^T m]x / 2) with K = diag(B) / lv_hat, m = K (phi - kappa_hat lv_hat) the
    couple and G = d(m^T A)/d phi; the chain rule through w(a, b) gives the blocks."""
    bt = rod.bend_terms(Q_prev, Q, lv_hat, kappa_hat, B)
    R, phi, m, A, c, dc_over = bt.R, bt.phi, bt.m, bt.A, bt.c, bt.dc_over
    K = B / lv_hat[..., None]
    th2 = jnp.sum(phi * phi, -1)
    eye = jnp.eye(3, dtype=phi.dtype)
    if not geometric:
        Hg = _mm(_T(A), K[..., :, None] * A)
        return _mm(_T(R), _mm(Hg, R)), -_mm(Hg, R), Hg
    mphi = jnp.sum(m * phi, -1)
    # G[k, l] = d (m^T A)_k / d phi_l; its first term (1/2) eps_alk m_a is [m]x / 2
    G = (0.5 * _skew(m)
         + dc_over[..., None, None] * (mphi[..., None] * phi - th2[..., None] * m)[..., :, None] * phi[..., None, :]
         + c[..., None, None] * (phi[..., :, None] * m[..., None, :] + mphi[..., None, None] * eye
                                 - 2.0 * m[..., :, None] * phi[..., None, :]))
    n = bt.n
    second = _T(_mm(G, A)) + 0.5 * _skew(n)
    Hg = _mm(_T(A), K[..., :, None] * A) + 0.5 * (second + _T(second))
    Gw = n  # gradient of the energy in w
    Haa = Hg
    Hab = -_mm(Hg, R) - 0.5 * _mm(_skew(Gw), R)
    Hbb = _mm(_T(R), _mm(Hg, R))
    return Hbb, Hab, Haa


def bend_hessian(Q_prev, Q, lv_hat, kappa_hat, B):
    """Exact local Hessian (..., 6, 6) of :func:`rod.bend_energy` in (theta_prev, theta)."""
    Hbb, Hab, Haa = bend_parts(Q_prev, Q, lv_hat, kappa_hat, B)
    return jnp.concatenate([jnp.concatenate([Hbb, _T(Hab)], -1), jnp.concatenate([Hab, Haa], -1)], -2)


def hessian_blocks(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat: rod.Material, geometric: bool = True):
    """Diagonal and sub-diagonal 6 x 6 blocks (..., E, 6, 6) of the elastic energy's Hessian
    [N/m, N, N m] with respect to (x_{k+1}, theta_k) at (x (..., M, 3), Q (..., E, 3, 3)), clamp
    frame Q_base (..., 3, 3); closed forms (see the module docstring)."""
    S = jnp.broadcast_to(mat.S, Q.shape[:-1])
    Htt, Htq, Hqq = stretch_parts(x[..., :-1, :], x[..., 1:, :], Q, l_hat, S, geometric)
    Qp = jnp.concatenate([Q_base[..., None, :, :], Q[..., :-1, :, :]], axis=-3)
    B = jnp.broadcast_to(mat.B, Q.shape[:-1])
    Hbb, Hab, Haa = bend_parts(Qp, Q, lv_hat, kappa_hat, B, geometric)
    xx = Htt + _shift_next(Htt)
    tt = Hqq + Haa + _shift_next(Hbb)
    D = jnp.concatenate([jnp.concatenate([xx, Htq], -1), jnp.concatenate([_T(Htq), tt], -1)], -2)
    Lk = jnp.concatenate([
        jnp.concatenate([-Htt, jnp.zeros_like(Htt)], -1),
        jnp.concatenate([-_T(Htq), Hab], -1),
    ], -2)
    return D, Lk.at[..., 0, :, :].set(0.0)


def _shift_next(a):
    """a[k + 1] at position k along the element axis (-3), zero at the end."""
    return jnp.concatenate([a[..., 1:, :, :], jnp.zeros_like(a[..., :1, :, :])], axis=-3)


def _assemble(Hs, Hb):
    """Blocks (D, L) from local stretch Hessians Hs (..., E, 9, 9) in (x_k, x_{k+1}, theta_k) and
    bend Hessians Hb (..., E, 6, 6) in (theta_{k-1}, theta_k)."""

    shift_next = _shift_next
    xx = Hs[..., 3:6, 3:6] + shift_next(Hs[..., 0:3, 0:3])
    xt = Hs[..., 3:6, 6:9]
    tt = Hs[..., 6:9, 6:9] + Hb[..., 3:6, 3:6] + shift_next(Hb[..., 0:3, 0:3])
    D = jnp.concatenate([jnp.concatenate([xx, xt], -1), jnp.concatenate([_T(xt), tt], -1)], -2)
    z3 = jnp.zeros_like(xx)
    Lk = jnp.concatenate([
        jnp.concatenate([Hs[..., 3:6, 0:3], z3], -1),
        jnp.concatenate([Hs[..., 6:9, 0:3], Hb[..., 3:6, 0:3]], -1),
    ], -2)
    return D, Lk.at[..., 0, :, :].set(0.0)


def block_matvec(D, L, u):
    """Product of the symmetric block-tridiagonal matrix (D, L) with u (..., E, 6)."""
    out = rod.matvec(D, u)
    lower = rod.matvec(L[..., 1:, :, :], u[..., :-1, :])  # L_k u_{k-1}, k >= 1
    upper = rod.rmatvec(L[..., 1:, :, :], u[..., 1:, :])  # L_{k+1}^T u_{k+1}, k <= E-2
    z = jnp.zeros_like(u[..., :1, :])
    return out + jnp.concatenate([z, lower], -2) + jnp.concatenate([upper, z], -2)


def to_blocks(v, omega):
    """Unknowns (..., E, 6) = (v_{k+1}, omega_k) from node velocities (..., M, 3) and element angular
    velocities (..., E, 3)."""
    return jnp.concatenate([v[..., 1:, :], omega], -1)


def from_blocks(u, v0):
    """Node velocities (..., M, 3) (node 0 = ``v0`` (..., 1, 3)) and angular velocities (..., E, 3)."""
    return jnp.concatenate([v0, u[..., :3]], -2), u[..., 3:]
