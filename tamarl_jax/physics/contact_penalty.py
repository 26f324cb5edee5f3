"""Penalty contact of the explicit reference integrator (``RodParams.reference()``): arm-arm
segment-segment (per-segment candidate lists from a broadphase once per control step, analytic
closest points), arm-sphere obstacles and workspace walls; penalty normal force with normal damping
and regularised Coulomb friction, forces per node [N, world frame]. Functions act on one
environment: x, v (N, M, 3). The default implicit integrator uses :mod:`tamarl_jax.physics.contact`
instead (velocity-level non-penetration with Coulomb friction)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.physics.contact import segment_closest
from tamarl_jax.physics.params import RodParams

_V_EPS = 1e-3  # m/s, friction regularisation speed


def _norm(a, axis=-1, keepdims=False):
    return jnp.sqrt(jnp.sum(a * a, axis=axis, keepdims=keepdims) + 1e-30)


def _normal_and_friction(p: RodParams, dvec, gap, vrel):
    """Penalty force [N] on the first body for separation vector ``dvec`` (second -> first), surface
    ``gap`` [m] (< 0: penetration) and relative velocity ``vrel`` (first - second)."""
    dist = _norm(dvec)
    n = dvec / dist[..., None]
    vn = jnp.sum(vrel * n, -1)
    fn = jnp.where(gap < 0.0, jnp.maximum(-p.contact_stiffness * gap - p.contact_damping * vn, 0.0), 0.0)
    vt = vrel - vn[..., None] * n
    ft = -p.friction * fn[..., None] * vt / jnp.sqrt(jnp.sum(vt * vt, -1, keepdims=True) + _V_EPS**2)
    return fn[..., None] * n + ft


def _to_nodes(F0, F1):
    """Nodal forces (..., M, 3) from per-segment forces at its start node F0 and end node F1 (..., E, 3)."""
    z = jnp.zeros_like(F0[..., :1, :])
    return jnp.concatenate([F0, z], -2) + jnp.concatenate([z, F1], -2)


def broadphase_margin(p: RodParams) -> float:
    """Gap [m] below which two segments become candidates: within one control step each node moves at
    most v_max * T (speeds are limited every substep), so a segment's bounding sphere centre moves at
    most v_max T and its half-length grows at most v_max T; two segments can close at most 4 v_max T."""
    return 4.0 * p.v_max * p.control_dt + 0.25 * p.radius


def n_candidates(p: RodParams) -> int:
    return min(p.contact_candidates, (p.n_arms - 1) * p.n_elems)


def broadphase(p: RodParams, x):
    """Arm-arm candidate segments for the control step starting at ``x`` (N, M, 3).

    Returns ``cand`` (N, E, K) int32 flat segment indices (arm * E + element) of the K nearest
    other-arm segments by bounding-sphere gap, ``ok`` (N, E, K) bool (gap below
    :func:`broadphase_margin`) and ``overflow`` (int32): number of segment pairs within the margin
    that did not fit in the K slots (those pairs get no contact force this control step)."""
    N, E = p.n_arms, p.n_elems
    K = n_candidates(p)
    c = 0.5 * (x[:, 1:] + x[:, :-1]).reshape(N * E, 3)
    hl = 0.5 * _norm(x[:, 1:] - x[:, :-1]).reshape(N * E)
    dist = _norm(c[:, None, :] - c[None, :, :])
    gap = dist - hl[:, None] - hl[None, :] - 2.0 * p.radius
    arm = np.repeat(np.arange(N), E)
    same = jnp.asarray(arm[:, None] == arm[None, :])
    gap = jnp.where(same, jnp.inf, gap)
    margin = broadphase_margin(p)
    neg, idx = jax.lax.top_k(-gap, K)
    ok = -neg < margin
    overflow = jnp.sum(jnp.maximum(jnp.sum(gap < margin, -1) - K, 0)).astype(jnp.int32)
    return idx.reshape(N, E, K).astype(jnp.int32), ok.reshape(N, E, K), overflow


def arm_arm_forces(p: RodParams, x, v, cand, ok):
    """Nodal contact forces (N, M, 3) [N] between different arms over the candidate pairs, the
    minimum surface gap [m] over valid candidates (broadphase margin if none) and the largest pair
    force magnitude [N]. Each segment evaluates its own candidates and receives only its own share,
    so no scatter is needed; a pair found by both segments yields equal and opposite forces."""
    N, M, E = p.n_arms, p.n_nodes, p.n_elems
    x0, x1, v0, v1 = x[:, :-1], x[:, 1:], v[:, :-1], v[:, 1:]
    packed = jnp.concatenate([x0, x1, v0, v1], -1).reshape(N * E, 12)[cand]
    q0, q1, w0, w1 = packed[..., 0:3], packed[..., 3:6], packed[..., 6:9], packed[..., 9:12]
    p0, p1 = x0[:, :, None, :], x1[:, :, None, :]
    s, t = segment_closest(p0, p1, q0, q1)
    ca = p0 + s[..., None] * (p1 - p0)
    cb = q0 + t[..., None] * (q1 - q0)
    dvec = ca - cb
    gap = _norm(dvec) - 2.0 * p.radius
    va = v0[:, :, None, :] + s[..., None] * (v1 - v0)[:, :, None, :]
    vb = w0 + t[..., None] * (w1 - w0)
    F = _normal_and_friction(p, dvec, gap, va - vb) * ok[..., None]
    F0 = jnp.sum((1.0 - s)[..., None] * F, -2)
    F1 = jnp.sum(s[..., None] * F, -2)
    min_gap = jnp.min(jnp.where(ok, gap, broadphase_margin(p)))
    return _to_nodes(F0, F1), min_gap, jnp.max(_norm(F))


def obstacle_broadphase(p: RodParams, x, obst):
    """Per segment, the ``p.obstacle_candidates`` nearest active spheres for the control step
    starting at ``x``: ``idx`` (N, E, Ko) int32, ``ok`` (N, E, Ko) bool (bounding-sphere gap below
    the margin) and ``overflow`` (int32) sphere-segment pairs within the margin left out."""
    L = obst.radius.shape[0]
    Ko = min(p.obstacle_candidates, L)
    c = 0.5 * (x[:, 1:] + x[:, :-1])
    hl = 0.5 * _norm(x[:, 1:] - x[:, :-1])
    gap = _norm(c[:, :, None, :] - obst.center) - hl[..., None] - p.radius - obst.radius
    gap = jnp.where(obst.active, gap, jnp.inf)
    margin = 2.0 * p.v_max * p.control_dt + 0.25 * p.radius
    neg, idx = jax.lax.top_k(-gap, Ko)
    ok = -neg < margin
    overflow = jnp.sum(jnp.maximum(jnp.sum(gap < margin, -1) - Ko, 0)).astype(jnp.int32)
    return idx.astype(jnp.int32), ok, overflow


def obstacle_forces(p: RodParams, x, v, obst, idx, ok):
    """Nodal forces (N, M, 3) [N] from the candidate spheres ``idx`` / ``ok`` (from
    :func:`obstacle_broadphase`) on the arms' segments (capsules of radius ``p.radius``), the
    minimum surface gap [m] over candidates (inf if none) and the largest force [N]."""
    x0, x1, v0, v1 = x[:, :-1, None, :], x[:, 1:, None, :], v[:, :-1, None, :], v[:, 1:, None, :]
    d = x1 - x0
    c = obst.center[idx]
    t = jnp.clip(jnp.sum((c - x0) * d, -1) / jnp.maximum(jnp.sum(d * d, -1), 1e-30), 0.0, 1.0)
    cp = x0 + t[..., None] * d
    dvec = cp - c
    gap = _norm(dvec) - p.radius - obst.radius[idx]
    vel = v0 + t[..., None] * (v1 - v0)
    F = _normal_and_friction(p, dvec, gap, vel) * ok[..., None]
    F0 = jnp.sum((1.0 - t)[..., None] * F, -2)
    F1 = jnp.sum(t[..., None] * F, -2)
    min_gap = jnp.min(jnp.where(ok, gap, jnp.inf))
    return _to_nodes(F0, F1), min_gap, jnp.max(_norm(F))


def wall_forces(p: RodParams, x, v, ws):
    """Penalty forces (N, M, 3) [N] pushing node centres back inside the workspace box."""
    below = ws.lo - x
    above = x - ws.hi
    f_lo = jnp.where(below > 0.0, jnp.maximum(p.contact_stiffness * below - p.contact_damping * v, 0.0), 0.0)
    f_hi = jnp.where(above > 0.0, jnp.maximum(p.contact_stiffness * above + p.contact_damping * v, 0.0), 0.0)
    return f_lo - f_hi
