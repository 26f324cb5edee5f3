"""Contact of the implicit integrator: non-penetration of the arms' capsules (radius r around each
segment) against each other, against spheres and against the workspace walls, with Coulomb friction,
solved at the velocity level every substep.

Pipeline per environment (x, v (N, M, 3)):

1. Broadphase, once per control step (:func:`arm_pairs`, :func:`obstacle_pairs`): the closest
   segment pairs of different arms (and segment-sphere pairs) by bounding-sphere gap, compacted into
   fixed-capacity lists of *unordered* pairs; pairs within the margin that do not fit are counted in
   ``overflow`` (they get no contact this control step). Each pair appears once, so every contact
   impulse acts on both partners, equal and opposite.
2. Narrowphase, every substep (:func:`narrowphase`): analytic closest points of the two segments
   (for parallel ones the middle of their overlap); near-parallel segments get a second contact
   point at the end of their overlap farther from the first, so a line contact is spread over the
   overlap instead of loading one node.
3. Velocity solve (:func:`solve`): each contact c is the constraint
   ``g_c + dt * v_n,c >= 0`` on the relative normal velocity v_n (so the surfaces do not
   interpenetrate at the end of the substep, x' = x + dt v'), with a normal impulse >= 0 and a
   friction impulse inside the Coulomb cone |p_t| <= mu p_n (sticking when the impulse needed to stop
   sliding fits in the cone). Solved by projected Jacobi iterations with mass splitting (a node
   touched by n contacts lends each of them 1/n of its mass, and the velocity updates are summed),
   which converges for any number of contacts per node and never double-counts a shared node. The
   wall constraint keeps node centres inside the box. A penetration that exists at the start of a
   substep (or a node outside the box) is removed at no more than v_max.

Impulses are in N s; ``impulse / dt`` is the mean contact force over the substep [N].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tamarl_jax.physics.params import RodParams

PARALLEL_SIN2 = 0.04  # segments with sin^2(angle) below this (about 11.5 deg) get a second contact point


def _norm(a, keepdims=False):
    n = jnp.sqrt(_dot(a, a) + 1e-30)
    return n[..., None] if keepdims else n


def _dot(u, v):
    """Dot product over the last axis of size 3, written out by components (fuses into one
    elementwise kernel, also under vmap, where a reduction over a minor axis of 3 does not)."""
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def _unit(dv, dist):
    """dv / dist, or +z where the two centre lines meet (no direction to push along)."""
    ez = jnp.zeros_like(dv).at[..., 2].set(1.0)
    return jnp.where((dist > 1e-9)[..., None], dv / jnp.maximum(dist, 1e-9)[..., None], ez)


def segment_closest(p0, p1, q0, q1):
    """Parameters (s, t) in [0, 1] of the closest points p0 + s (p1 - p0), q0 + t (q1 - q0) of two
    segments (Ericson, Real-Time Collision Detection 5.1.9). Parallel segments take the middle of
    their overlap (or the nearer ends when they do not overlap; every point of the overlap is a
    closest point then) without dividing by zero."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    denom = a * e - b * b
    a_s = jnp.maximum(a, 1e-30)
    e_s = jnp.maximum(e, 1e-30)
    nonpar = denom > 1e-6 * a * e
    lo, hi = overlap(a_s, b, c)
    s = jnp.where(nonpar, jnp.clip((b * f - c * e) / jnp.where(nonpar, denom, 1.0), 0.0, 1.0), 0.5 * (lo + hi))
    t = (b * s + f) / e_s
    s = jnp.where(t < 0.0, jnp.clip(-c / a_s, 0.0, 1.0), jnp.where(t > 1.0, jnp.clip((b - c) / a_s, 0.0, 1.0), s))
    t = jnp.clip(t, 0.0, 1.0)
    return s, t


def overlap(a, b, c):
    """Interval [lo, hi] of the first segment's parameter covered by the projection of the second one
    (a = |d1|^2, b = d1.d2, c = d1.(p0 - q0)); collapses to the nearer end when they do not overlap."""
    s_q0 = -c / a
    s_q1 = (b - c) / a
    lo = jnp.clip(jnp.minimum(s_q0, s_q1), 0.0, 1.0)
    hi = jnp.clip(jnp.maximum(s_q0, s_q1), 0.0, 1.0)
    return lo, hi


def broadphase_margin(p: RodParams) -> float:
    """Surface gap [m] below which two segments become contact pairs for a control step: every node
    moves at most v_max T in a control step (the command rate limit keeps it there and the speed
    guard enforces it), and the distance between two segments changes by at most the largest
    displacement of their end points on each side, so two segments close by at most 2 v_max T."""
    return 2.0 * p.v_max * p.control_dt + 0.25 * p.radius


def n_arm_pairs(p: RodParams) -> int:
    """Capacity of the arm-arm pair list (``contact_pairs``; 0: 6 per arm, and at least 3 per element
    of one arm, what a line contact of two arms along their whole length takes)."""
    total = p.n_elems * p.n_elems * p.n_arms * (p.n_arms - 1) // 2
    cap = p.contact_pairs or max(6 * p.n_arms, 3 * p.n_elems)
    return max(1, min(cap, total))


def n_obstacle_pairs(p: RodParams, n_spheres: int) -> int:
    """Capacity of the segment-sphere pair list (``obstacle_pairs``, 0: 4 per arm)."""
    cap = p.obstacle_pairs or 4 * p.n_arms
    return max(1, min(cap, p.n_arms * p.n_elems * n_spheres))


def _segments(x):
    N, M = x.shape[0], x.shape[1]
    c = 0.5 * (x[:, 1:] + x[:, :-1]).reshape(N * (M - 1), 3)
    hl = 0.5 * _norm(x[:, 1:] - x[:, :-1]).reshape(N * (M - 1))
    return c, hl


def arm_pairs(p: RodParams, x):
    """Arm-arm contact pairs for the control step starting at ``x`` (N, M, 3).

    Exact segment-segment surface gaps of the segments of every pair of arms (a < b), one (E, E)
    block per arm pair; within a block every segment proposes the other arm's two nearest segments
    (a segment touching the other arm at a joint touches two), from both sides, so a pair is
    proposed once however many of its two segments propose it. P proposals within the margin are
    kept, smallest gap first, pairs whose closest points are interior before those closest at an
    end node (a line contact between two arms is then held by about one pair per segment). Returns
    ``pairs`` (P, 2) int32 flat segment indices (arm * E + element, first < second), ``ok`` (P,)
    bool (gap below :func:`broadphase_margin`) and ``overflow`` (int32): proposals within the
    margin left out."""
    N, E = p.n_arms, p.n_elems
    P = n_arm_pairs(p)
    ia, ib = np.triu_indices(N, 1)  # static arm pairs, a < b
    a0, a1 = x[:, :-1], x[:, 1:]
    p0, p1 = a0[ia][:, :, None, :], a1[ia][:, :, None, :]  # (K, E, 1, 3): segments of arm a
    q0, q1 = a0[ib][:, None, :, :], a1[ib][:, None, :, :]  # (K, 1, E, 3): segments of arm b
    s, t = segment_closest(p0, p1, q0, q1)
    d = p0 + s[..., None] * (p1 - p0) - q0 - t[..., None] * (q1 - q0)
    g = jnp.sqrt(_dot(d, d) + 1e-30) - 2.0 * p.radius  # (K, E, E)

    def two_nearest(g, axis):
        first = jnp.min(g, axis, keepdims=True)
        second = jnp.min(jnp.where(g <= first, jnp.inf, g), axis, keepdims=True)
        return g <= second

    keep = two_nearest(g, 2) | two_nearest(g, 1)
    gs = jnp.where(keep, g, jnp.inf).reshape(-1)
    # rank pairs that are closest at interior points first: a pair closest at a shared end node is
    # also held by the neighbouring segment's pair (ranking only; ``ok`` uses the gap)
    at_end = ((s <= 0.0) | (s >= 1.0) | (t <= 0.0) | (t >= 1.0)).reshape(-1)
    margin = broadphase_margin(p)
    _, sel = jax.lax.top_k(-(gs + jnp.where(at_end, 0.25 * p.radius, 0.0)), P)
    ok = gs[sel] < margin
    overflow = jnp.maximum(jnp.sum(gs < margin) - P, 0).astype(jnp.int32)
    k, ij = sel // (E * E), sel % (E * E)
    seg_a = jnp.asarray(ia, jnp.int32)[k] * E + ij // E
    seg_b = jnp.asarray(ib, jnp.int32)[k] * E + ij % E
    return jnp.stack([seg_a, seg_b], -1).astype(jnp.int32), ok, overflow


def obstacle_margin(p: RodParams) -> float:
    """Broadphase margin [m] of segment-sphere pairs (spheres are fixed: 2 v_max T + r / 4)."""
    return 2.0 * p.v_max * p.control_dt + 0.25 * p.radius


def obstacle_pairs(p: RodParams, x, obst):
    """Segment-sphere contact pairs for the control step: ``pairs`` (Po, 2) int32 (flat segment,
    sphere), ``ok`` (Po,) bool and ``overflow`` (int32) pairs within the margin left out."""
    L = obst.radius.shape[0]
    Po = n_obstacle_pairs(p, L)
    c, hl = _segments(x)
    gap = _norm(c[:, None, :] - obst.center) - hl[:, None] - p.radius - obst.radius
    gap = jnp.where(obst.active, gap, jnp.inf).reshape(-1)
    margin = obstacle_margin(p)
    neg, sel = jax.lax.top_k(-gap, Po)
    ok = -neg < margin
    overflow = jnp.maximum(jnp.sum(gap < margin) - Po, 0).astype(jnp.int32)
    return jnp.stack([sel // L, sel % L], -1).astype(jnp.int32), ok, overflow


@struct.dataclass
class Contacts:
    """C contact points of one environment at the start of a substep. ``idx`` (C, 4) int32 flat node
    indices (arm * M + node; N * M is the immovable ground for spheres), ``w`` (C, 4) barycentric
    weights, signed (+ on the first body, - on the second), so the relative velocity is
    sum_j w_j v_idx_j; ``n`` (C, 3) unit normal from the second body to the first; ``gap`` (C,) surface
    gap [m]; ``active`` (C,) bool; ``arm_arm`` (C,) bool."""

    idx: jnp.ndarray
    w: jnp.ndarray
    n: jnp.ndarray
    gap: jnp.ndarray
    active: jnp.ndarray
    arm_arm: jnp.ndarray


def narrowphase(p: RodParams, x, pairs, ok, opairs, ook, obst) -> Contacts:
    """Contact points at positions ``x`` (N, M, 3) for the broadphase lists: two per arm-arm pair
    (closest points, and for near-parallel segments the far end of their overlap), one per
    segment-sphere pair."""
    N, M, E = p.n_arms, p.n_nodes, p.n_elems
    ground = N * M
    xf = x.reshape(N * M, 3)

    def nodes(seg):
        return (seg // E) * M + seg % E

    ia, ib = nodes(pairs[:, 0]), nodes(pairs[:, 1])
    p0, p1, q0, q1 = xf[ia], xf[ia + 1], xf[ib], xf[ib + 1]
    s, t = segment_closest(p0, p1, q0, q1)
    d1, d2 = p1 - p0, q1 - q0
    a = jnp.maximum(_dot(d1, d1), 1e-30)
    e = jnp.maximum(_dot(d2, d2), 1e-30)
    b = _dot(d1, d2)
    c = _dot(d1, p0 - q0)
    lo, hi = overlap(a, b, c)
    sin2 = 1.0 - b * b / (a * e)
    s2 = jnp.where(jnp.abs(s - lo) < jnp.abs(s - hi), hi, lo)
    t2 = jnp.clip((b * s2 + _dot(d2, p0 - q0)) / e, 0.0, 1.0)
    second = ok & (sin2 < PARALLEL_SIN2) & (hi - lo > 0.1)

    def arm_contact(s, t):
        ca = p0 + s[:, None] * d1
        cb = q0 + t[:, None] * d2
        dv = ca - cb
        dist = _norm(dv)
        idx = jnp.stack([ia, ia + 1, ib, ib + 1], -1)
        w = jnp.stack([1.0 - s, s, -(1.0 - t), -t], -1)
        return idx, w, _unit(dv, dist), dist - 2.0 * p.radius

    i1, w1, n1, g1 = arm_contact(s, t)
    i2, w2, n2, g2 = arm_contact(s2, t2)
    # segment-sphere
    io = nodes(opairs[:, 0])
    o0, o1 = xf[io], xf[io + 1]
    oc, orad = obst.center[opairs[:, 1]], obst.radius[opairs[:, 1]]
    do = o1 - o0
    to = jnp.clip(_dot(oc - o0, do) / jnp.maximum(_dot(do, do), 1e-30), 0.0, 1.0)
    dv = o0 + to[:, None] * do - oc
    dist = _norm(dv)
    g = jnp.full_like(io, ground)
    i3 = jnp.stack([io, io + 1, g, g], -1)
    w3 = jnp.stack([1.0 - to, to, jnp.zeros_like(to), jnp.zeros_like(to)], -1)
    n3 = _unit(dv, dist)
    g3 = dist - p.radius - orad
    ook = ook & obst.active[opairs[:, 1]]
    P, Po = pairs.shape[0], opairs.shape[0]
    return Contacts(
        idx=jnp.concatenate([i1, i2, i3]).astype(jnp.int32),
        w=jnp.concatenate([w1, w2, w3]),
        n=jnp.concatenate([n1, n2, n3]),
        gap=jnp.concatenate([g1, g2, g3]),
        active=jnp.concatenate([ok, second, ook]),
        arm_arm=jnp.asarray(np.r_[np.ones(2 * P, bool), np.zeros(Po, bool)]),
    )


def solve(p: RodParams, cs: Contacts, x, v, inv_mass, dt: float, ws, iterations: int, warm=None):
    """Velocity-level contact solve for one substep of length ``dt`` [s].

    ``x``, ``v`` (N, M, 3) positions at the substep start and the contact-free end-of-substep node
    velocities; ``inv_mass`` (N, M) inverse node masses [1/kg] (0 for clamped nodes); ``warm``
    optional (normal (C,), friction (C, 3)) impulses of the previous substep for the same contact
    slots, applied first (warm start; the normal one is kept >= 0, the friction one is projected on
    the tangent plane and into the cone). Returns the
    corrected velocities (N, M, 3), the normal impulses (C,) [N s] and the friction impulses (C, 3)
    [N s] on the first body of each contact (the second body receives the opposite impulse).
    ``iterations``: a Python int (the loop is unrolled) or a traced int32 scalar."""
    N, M = x.shape[0], x.shape[1]
    vf = jnp.concatenate([v.reshape(N * M, 3), jnp.zeros((1, 3), v.dtype)])
    im = jnp.concatenate([inv_mass.reshape(N * M), jnp.zeros((1,), v.dtype)])
    # a contact that cannot close within the substep (speed guard v_max per node) stays out
    live = cs.active & (cs.gap < 4.0 * p.v_max * dt + 1e-4)
    w = jnp.where(live[:, None], cs.w, 0.0)
    touches = (w != 0.0) & (im[cs.idx] > 0.0)
    count = jnp.zeros((N * M + 1,), v.dtype).at[cs.idx].add(touches.astype(v.dtype))
    k = jnp.sum(w * w * im[cs.idx] * jnp.maximum(count[cs.idx], 1.0), -1)
    k_inv = jnp.where(live & (k > 0.0), 1.0 / jnp.where(k > 0.0, k, 1.0), 0.0)
    # an existing penetration is pushed out at no more than v_max (it is measured, not hidden)
    bias = jnp.minimum(-cs.gap / dt, p.v_max)
    lo = ws.lo[None, :]
    hi = ws.hi[None, :]
    xf = jnp.concatenate([x.reshape(N * M, 3), jnp.zeros((1, 3), x.dtype)])
    movable = (im > 0.0)[:, None]
    v_lo = jnp.where(movable, jnp.minimum((lo - xf) / dt, p.v_max), -jnp.inf)
    v_hi = jnp.where(movable, jnp.maximum((hi - xf) / dt, -p.v_max), jnp.inf)

    def body(_, c):
        vf, lam_n, lam_t = c
        vrel = jnp.sum(w[..., None] * vf[cs.idx], -2)
        vn = _dot(vrel, cs.n)
        ln = jnp.maximum(lam_n + (bias - vn) * k_inv, 0.0)
        vt = vrel - vn[:, None] * cs.n
        lt = lam_t - vt * k_inv[:, None]
        cap = p.friction * ln
        lt_norm = _norm(lt)
        lt = lt * jnp.minimum(1.0, cap / lt_norm)[:, None]
        P = (ln - lam_n)[:, None] * cs.n + (lt - lam_t)
        dv = (w[..., None] * P[:, None, :]) * im[cs.idx][..., None]
        vf = vf.at[cs.idx].add(dv)
        vf = jnp.clip(vf, v_lo, v_hi)
        return vf, ln, lt

    C = cs.gap.shape[0]
    if warm is None:
        ln0, lt0 = jnp.zeros((C,), v.dtype), jnp.zeros((C, 3), v.dtype)
    else:
        ln0 = jnp.where(live, jnp.maximum(warm[0], 0.0), 0.0)
        lt0 = warm[1] - _dot(warm[1], cs.n)[:, None] * cs.n
        lt0 = jnp.where(live[:, None], lt0 * jnp.minimum(1.0, p.friction * ln0 / _norm(lt0))[:, None], 0.0)
        P0 = ln0[:, None] * cs.n + lt0
        vf = vf.at[cs.idx].add((w[..., None] * P0[:, None, :]) * im[cs.idx][..., None])
    init = (vf, ln0, lt0)
    vf, ln, lt = jax.lax.fori_loop(0, iterations, body, init, unroll=isinstance(iterations, int))
    vf = jnp.clip(vf, v_lo, v_hi)
    return vf[:-1].reshape(N, M, 3), ln, lt
