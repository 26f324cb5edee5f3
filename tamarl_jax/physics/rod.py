"""Discrete Cosserat rod mechanics (the discretisation of Gazzola et al. 2018 / PyElastica):
strains, internal forces and torques, and energies. Arrays carry any leading batch axes; nodes are
axis -2 of (..., M, 3), elements axis -3 of directors (..., E, 3, 3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.physics.settings import RodSettings

_ALPHA_C = 27.0 / 28.0  # Timoshenko shear correction used by PyElastica's straight_rod


@struct.dataclass
class Material:
    """Per-element constants: node ``mass`` (M,) [kg], element rotary inertia ``J`` (3,) [kg m^2]
    (rho I h, rho I h, rho 2I h times ``rot_inertia_scale``; constant, since an element keeps its mass
    when it stretches), shear/stretch stiffness ``S`` (3,) [N], bend/twist stiffness ``B`` (3,)
    [N m^2]."""

    mass: jnp.ndarray
    J: jnp.ndarray
    S: jnp.ndarray
    B: jnp.ndarray


def material(p: RodSettings, dtype=jnp.float32) -> Material:
    """Material constants of one arm at the nominal rest length (mass is conserved under extension)."""
    h = p.length / p.n_elems
    m_elem = p.density * p.area * h
    mass = jnp.full((p.n_nodes,), m_elem, dtype).at[0].set(0.5 * m_elem).at[-1].set(0.5 * m_elem)
    I = p.second_moment
    J = p.rot_inertia_scale * p.density * h * jnp.array([I, I, 2 * I], dtype)
    S = jnp.array([_ALPHA_C * p.G * p.area, _ALPHA_C * p.G * p.area, p.youngs_modulus * p.area], dtype)
    B = jnp.array([p.youngs_modulus * I, p.youngs_modulus * I, p.G * 2 * I], dtype)
    return Material(mass=mass, J=J, S=S, B=B)


def _norm(a, axis=-1, keepdims=False):
    return jnp.sqrt(jnp.sum(a * a, axis=axis, keepdims=keepdims) + 1e-30)


def diff_pad(a):
    """Two-point difference with zero ghosts: (..., n, 3) -> (..., n+1, 3), out[k] = a[k] - a[k-1]."""
    z = jnp.zeros_like(a[..., :1, :])
    return jnp.concatenate([a, z], axis=-2) - jnp.concatenate([z, a], axis=-2)


def _next_minus(a):
    """(..., E, 3) Voronoi values -> (..., E, 3) element values a[k+1] - a[k], a[E] = 0."""
    z = jnp.zeros_like(a[..., :1, :])
    return jnp.concatenate([a[..., 1:, :], z], axis=-2) - a


def _next_mean(a):
    """(..., E, 3) Voronoi values -> (..., E, 3) element values (a[k+1] + a[k]) / 2, a[E] = 0."""
    z = jnp.zeros_like(a[..., :1, :])
    return 0.5 * (jnp.concatenate([a[..., 1:, :], z], axis=-2) + a)


def _use_reduce() -> bool:
    """Small 3 x 3 products as multiply-reduce (fuses into the elementwise kernels on accelerators)
    or as einsum (XLA:CPU's small-GEMM path is faster on CPU). Same arithmetic either way."""
    return SMALL_PRODUCTS == "reduce" or (SMALL_PRODUCTS == "auto" and jax.default_backend() != "cpu")


SMALL_PRODUCTS = "auto"  # "auto" | "reduce" | "einsum"


def matvec(Q, a):
    """Q a for (..., 3, 3) x (..., 3)."""
    if _use_reduce():
        return jnp.sum(Q * a[..., None, :], axis=-1)
    return jnp.einsum("...ij,...j->...i", Q, a)


def rmatvec(Q, a):
    """Q^T a for (..., 3, 3) x (..., 3)."""
    if _use_reduce():
        return jnp.sum(Q * a[..., :, None], axis=-2)
    return jnp.einsum("...ji,...j->...i", Q, a)


def matmul3(A, B):
    """A B for stacks of 3 x 3 matrices."""
    if _use_reduce():
        return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)
    return jnp.einsum("...ij,...jk->...ik", A, B)


def _frame_products(Q):
    """R_k = Q_{k+1} Q_k^T for consecutive frames (..., E, 3, 3) -> (..., E-1, 3, 3)."""
    if _use_reduce():
        return jnp.sum(Q[..., 1:, :, None, :] * Q[..., :-1, None, :, :], axis=-1)
    return jnp.einsum("...kij,...klj->...kil", Q[..., 1:, :, :], Q[..., :-1, :, :])


def log_of_products(R):
    """Rotation vectors u (..., 3) with R = exp(-[u]x) for rotation matrices R (..., 3, 3), angle
    by atan2 (accurate in float32); below an angle of ~1e-3 rad the ratio angle / sin(angle) is its
    series 1 + s^2 / 6, so first and second derivatives stay finite at u = 0."""
    s = 0.5 * jnp.stack(
        [R[..., 1, 2] - R[..., 2, 1], R[..., 2, 0] - R[..., 0, 2], R[..., 0, 1] - R[..., 1, 0]], axis=-1
    )
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    s2 = jnp.sum(s * s, -1)
    small = s2 < 1e-6
    sn = jnp.sqrt(jnp.where(small, 1.0, s2))
    ratio = jnp.where(small, 1.0 + s2 / 6.0, jnp.arctan2(sn, c) / sn)
    return s * ratio[..., None]


def rotation_log(Q):
    """Rotation vector (..., E-1, 3) taking director frame k to k+1 in PyElastica's convention
    (Q_{k+1} = exp(-[u]x) Q_k)."""
    return log_of_products(_frame_products(Q))


def rotation_exp(u):
    """Rotation matrices exp(-[u]x) (..., 3, 3) for rotation vectors u (..., 3) (Rodrigues; series
    below 1e-4 rad^2 so derivatives of any order are finite at u = 0)."""
    th2 = jnp.sum(u * u, axis=-1)
    small = th2 < 1e-4
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - jnp.cos(th)) / jnp.where(small, 1.0, th2))
    z = jnp.zeros_like(u[..., 0])
    K = jnp.stack(
        [
            jnp.stack([z, -u[..., 2], u[..., 1]], -1),
            jnp.stack([u[..., 2], z, -u[..., 0]], -1),
            jnp.stack([-u[..., 1], u[..., 0], z], -1),
        ],
        -2,
    )
    eye = jnp.eye(3, dtype=u.dtype)
    K2 = u[..., :, None] * u[..., None, :] - th2[..., None, None] * eye
    return eye - a[..., None, None] * K + b[..., None, None] * K2


def orthonormalize(Q):
    """Gram-Schmidt re-orthonormalisation of director rows (d3 kept, d1 made orthogonal)."""
    d3 = Q[..., 2, :] / _norm(Q[..., 2, :], keepdims=True)
    d1 = Q[..., 0, :] - jnp.sum(Q[..., 0, :] * d3, -1, keepdims=True) * d3
    d1 = d1 / _norm(d1, keepdims=True)
    d2 = jnp.cross(d3, d1)
    return jnp.stack([d1, d2, d3], axis=-2)


@struct.dataclass
class Strains:
    """Tangent edge vectors t (..., E, 3) [m], lengths l (..., E), dilatation e = l / l_hat,
    Voronoi dilatation eps (..., E), shear/stretch strain sigma (..., E, 3) (material frame),
    curvature/twist kappa (..., E, 3) [1/m] (material frame); Voronoi point 0 is the base point
    between the clamp frame and element 0."""

    t: jnp.ndarray
    l: jnp.ndarray
    e: jnp.ndarray
    eps: jnp.ndarray
    sigma: jnp.ndarray
    kappa: jnp.ndarray
    Qt: jnp.ndarray


def strains(x, Q, Q_base, l_hat, lv_hat) -> Strains:
    """Strains of the rod configuration (x, Q) clamped to the frame Q_base (..., 3, 3) (rows d1, d2,
    d3) at node 0, relative to rest lengths l_hat (..., E) and lv_hat (..., E)."""
    t = x[..., 1:, :] - x[..., :-1, :]
    l = _norm(t)
    tu = t / l[..., None]
    e = l / l_hat
    lv = jnp.concatenate([0.5 * l[..., :1], 0.5 * (l[..., 1:] + l[..., :-1])], -1)
    eps = lv / lv_hat
    Qt = matvec(Q, tu)
    sigma = e[..., None] * Qt - jnp.array([0.0, 0.0, 1.0], x.dtype)
    Qe = jnp.concatenate([Q_base[..., None, :, :], Q], axis=-3)
    kappa = rotation_log(Qe) / lv_hat[..., None]
    return Strains(t=t, l=l, e=e, eps=eps, sigma=sigma, kappa=kappa, Qt=Qt)


def stretch_energy(x0, x1, Q, l_hat, S):
    """Shear/stretch energy [J] of elements with end nodes x0, x1 (..., 3), directors Q (..., 3, 3)
    and rest length l_hat (...): 1/2 l_hat sigma^T diag(S) sigma with sigma = Q (x1 - x0) / l_hat - e3
    (material frame)."""
    sigma = matvec(Q, x1 - x0) / l_hat[..., None] - jnp.array([0.0, 0.0, 1.0], x0.dtype)
    return 0.5 * l_hat * jnp.sum(S * sigma * sigma, -1)


def bend_energy(Q_prev, Q, lv_hat, kappa_hat, B):
    """Bend/twist energy [J] of Voronoi points between frames Q_prev and Q (..., 3, 3): 1/2 lv_hat
    (kappa - kappa_hat)^T diag(B) (kappa - kappa_hat), kappa = log(Q Q_prev^T) / lv_hat [1/m]."""
    R = matmul3(Q, jnp.swapaxes(Q_prev, -1, -2))
    dk = log_of_products(R) / lv_hat[..., None] - kappa_hat
    return 0.5 * lv_hat * jnp.sum(B * dk * dk, -1)


def elastic_energy(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat: "Material"):
    """Elastic energy [J] of each rod (...,): stretch/shear of the E elements plus bend/twist of the
    E Voronoi points (point 0 between the clamp frame Q_base (..., 3, 3) and element 0)."""
    es = stretch_energy(x[..., :-1, :], x[..., 1:, :], Q, l_hat, mat.S)
    Qp = jnp.concatenate([Q_base[..., None, :, :], Q[..., :-1, :, :]], axis=-3)
    eb = bend_energy(Qp, Q, lv_hat, kappa_hat, mat.B)
    return jnp.sum(es, -1) + jnp.sum(eb, -1)


def skew(u):
    """Cross-product matrices [u]x (..., 3, 3) of u (..., 3)."""
    z = jnp.zeros_like(u[..., 0])
    return jnp.stack([
        jnp.stack([z, -u[..., 2], u[..., 1]], -1),
        jnp.stack([u[..., 2], z, -u[..., 0]], -1),
        jnp.stack([-u[..., 1], u[..., 0], z], -1),
    ], -2)


def log_jacobian_coefficients(th2):
    """c(theta) = 1 / theta^2 - (1 + cos theta) / (2 theta sin theta) and c'(theta) / theta for
    squared angles th2 (...), with their series below theta = 0.1 (float32 cancellation)."""
    small = th2 < 1e-2
    t2 = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(t2)
    half = 0.5 * th
    cot = jnp.cos(half) / jnp.sin(half)
    csc2 = 1.0 / jnp.sin(half) ** 2
    c = 1.0 / t2 - cot / (2.0 * th)
    dc = -2.0 / (t2 * th) + (th * csc2 + 2.0 * cot) / (4.0 * t2)
    c = jnp.where(small, 1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0, c)
    dc_over = jnp.where(small, 1.0 / 360.0 + th2 / 7560.0, dc / th)
    return c, dc_over


@struct.dataclass
class BendTerms:
    """Per Voronoi point: relative rotation ``R`` = Q Q_prev^T = exp(-[phi]x) (..., 3, 3), ``phi``
    (..., 3) [rad], couple ``m`` = B (phi / lv_hat - kappa_hat) (..., 3) [N m], ``A`` = d phi / d w
    (..., 3, 3) for a perturbation exp(-[w]x) R (I + [phi]x / 2 + c [phi]x^2), ``n`` = A^T m, and the
    coefficients ``c``, ``dc_over`` of :func:`log_jacobian_coefficients`."""

    R: jnp.ndarray
    phi: jnp.ndarray
    m: jnp.ndarray
    A: jnp.ndarray
    n: jnp.ndarray
    c: jnp.ndarray
    dc_over: jnp.ndarray


def bend_terms(Q_prev, Q, lv_hat, kappa_hat, B) -> BendTerms:
    """:class:`BendTerms` of the Voronoi points between frames Q_prev and Q (..., 3, 3)."""
    R = matmul3(Q, jnp.swapaxes(Q_prev, -1, -2))
    phi = log_of_products(R)
    m = B * (phi / lv_hat[..., None] - kappa_hat)
    th2 = jnp.sum(phi * phi, -1)
    c, dc_over = log_jacobian_coefficients(th2)
    P = skew(phi)
    A = jnp.eye(3, dtype=phi.dtype) + 0.5 * P + c[..., None, None] * matmul3(P, P)
    return BendTerms(R=R, phi=phi, m=m, A=A, n=rmatvec(A, m), c=c, dc_over=dc_over)


def internal_loads(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat: "Material"):
    """Internal nodal forces F = -dU/dx (..., M, 3) [N, world frame] and element torques
    tau = -dU/dtheta (..., E, 3) [N m, material frame] of the elastic energy U
    (:func:`elastic_energy`), theta the material-frame rotation Q -> exp(-[theta]x) Q, in closed
    form: element k with y = Q t / l_hat, g = S (y - e3) pulls its nodes by -/+ Q^T g and turns by
    l_hat y x g; Voronoi point k with n = A^T m (:class:`BendTerms`) turns element k by -n and
    element k - 1 by R^T n. Tested against :func:`internal_loads_autodiff`."""
    t = x[..., 1:, :] - x[..., :-1, :]
    y = matvec(Q, t) / l_hat[..., None]
    g = mat.S * (y - jnp.array([0.0, 0.0, 1.0], x.dtype))
    f = rmatvec(Q, g)  # world-frame tension of each element
    z = jnp.zeros_like(f[..., :1, :])
    F = jnp.concatenate([f, z], -2) - jnp.concatenate([z, f], -2)
    tau = l_hat[..., None] * jnp.cross(y, g)
    Qp = jnp.concatenate([Q_base[..., None, :, :], Q[..., :-1, :, :]], axis=-3)
    bt = bend_terms(Qp, Q, lv_hat, kappa_hat, mat.B)
    back = rmatvec(bt.R, bt.n)[..., 1:, :]
    tau = tau - bt.n + jnp.concatenate([back, jnp.zeros_like(back[..., :1, :])], -2)
    return F, tau


def internal_loads_autodiff(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat: "Material"):
    """The same loads as :func:`internal_loads` by reverse-mode autodiff of the energy (the
    reference the closed forms are tested against)."""

    def U(x, th):
        return jnp.sum(elastic_energy(x, matmul3(rotation_exp(th), Q), Q_base, l_hat, lv_hat, kappa_hat, mat))

    gx, gt = jax.grad(U, argnums=(0, 1))(x, jnp.zeros(Q.shape[:-1], Q.dtype))
    return -gx, -gt


def pyelastica_loads(st: Strains, Q, v, omega, l_hat, lv_hat, kappa_hat, mat: Material):
    """The earlier model's internal loads (``RodParams(forces="pyelastica")``, used by
    ``RodParams.reference()``): nodal forces (..., M, 3) [N, world frame] and element torques
    (..., E, 3) [N m, material frame] with PyElastica's 1 / e and 1 / eps^3 factors, which are not
    the gradient of :func:`elastic_energy` (about 0.5 % off in force at 1 % strain), including the
    Lagrangian-transport and unsteady-dilatation terms, exactly as in PyElastica's CosseratRod, except at the clamp: the clamp frame acts on element 0 through the
    base Voronoi point (length l_hat_0 / 2), so element 0 rotates freely and bending starts at
    node 0 (PyElastica instead holds element 0's frame fixed, which stiffens a cantilever by
    O(h / L))."""
    n = mat.S * st.sigma
    F = diff_pad(rmatvec(Q, n) / st.e[..., None])
    m = mat.B * (st.kappa - kappa_hat)
    inv_eps3 = (1.0 / st.eps**3)[..., None]
    tau = _next_minus(m * inv_eps3) + _next_mean(jnp.cross(st.kappa, m) * lv_hat[..., None] * inv_eps3)
    tau = tau + jnp.cross(st.Qt, n) * l_hat[..., None]
    e_rate = jnp.sum(st.t * (v[..., 1:, :] - v[..., :-1, :]), -1) / (st.l * l_hat)
    Jw_e = mat.J * omega / st.e[..., None]
    tau = tau + jnp.cross(Jw_e, omega) + Jw_e * (e_rate / st.e)[..., None]
    return F, tau



def kinetic_energy(v, omega, mat: Material):
    """Translational + rotational kinetic energy [J] summed over the last axes."""
    return 0.5 * jnp.sum(mat.mass * jnp.sum(v * v, -1), -1) + 0.5 * jnp.sum(jnp.sum(mat.J * omega**2, -1), -1)


def gravity_energy(x, mat: Material, g: float):
    """Gravitational potential energy [J] (z up) summed over the last axes."""
    return g * jnp.sum(mat.mass * x[..., 2], -1)
