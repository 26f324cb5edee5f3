"""Topology-aware eligibility rules of the greedy scheduler (``schedule.rule``): which free arm
may take which ready process without crossing or linking with another arm. Each returns a
(K, N) bool table, True where sending arm i to target k is ruled out."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax import topology as topo
from tamarl_jax.envs import tasks as T
from tamarl_jax.envs.layout import Layout
from tamarl_jax.envs.reach import ReachTable, predicted_shape


def segment_gap_2d(p0, p1, q0, q1):
    """Distance [m] between 2-D segments p0-p1 and q0-q1 (broadcasting over leading axes)."""

    def point_seg(x, a, b):
        ab = b - a
        t = jnp.clip(jnp.sum((x - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
        return jnp.linalg.norm(x - (a + t[..., None] * ab), axis=-1)

    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    cross = (orient(p0, p1, q0) * orient(p0, p1, q1) < 0) & (orient(q0, q1, p0) * orient(q0, q1, p1) < 0)
    d = jnp.minimum(jnp.minimum(point_seg(p0, q0, q1), point_seg(p1, q0, q1)),
                    jnp.minimum(point_seg(q0, p0, p1), point_seg(q1, p0, p1)))
    return jnp.where(cross, 0.0, d)


def crossing_paths(tasks: T.TaskState, layout: Layout, tips: jax.Array, clearance: float) -> jax.Array:
    """(K, N) bool: sending arm i to target k would cross another arm, seen from above: the
    segment from mount i to target k passes within ``clearance`` m of the footprint of some arm
    j != i (busy: mount j to its target; idle: mount j to its tip)."""
    m, tg = layout.mounts[:, :2], layout.targets[:, :2]
    busy = tasks.assignment >= 0
    foot_end = jnp.where(busy[:, None], tg[jnp.maximum(tasks.assignment, 0)], tips[:, :2])
    gap = segment_gap_2d(m[None, :, None], tg[:, None, None], m[None, None, :], foot_end[None, None, :])
    n = m.shape[0]
    return jnp.any((gap < clearance) & ~jnp.eye(n, dtype=bool)[None], axis=-1)


def shape_conflicts(table: ReachTable, tasks: T.TaskState, layout: Layout, x: jax.Array, clearance: float,
                    lk_max: float) -> jax.Array:
    """(K, N) bool: the static shape arm i would take at target k (``reach.predicted_shape``)
    comes within ``clearance`` m (centreline to centreline) of, or links with |Lk| >= ``lk_max``,
    another arm j: a busy arm's static shape at its own target, an idle arm's current
    centreline ``x[j]`` (N, M, 3)."""
    m, tg = layout.mounts, layout.targets
    busy = tasks.assignment >= 0
    shape = jax.vmap(lambda mt: jax.vmap(lambda t: predicted_shape(table, mt, t))(tg))(m)  # (N, K, M, 3)
    own = jax.vmap(lambda mt, t: predicted_shape(table, mt, t))(m, tg[jnp.maximum(tasks.assignment, 0)])
    others = jnp.where(busy[:, None, None], own, x)  # (N, M, 3)

    def conflict(cand, other):
        d = jnp.min(jnp.linalg.norm(cand[:, None] - other[None], axis=-1))
        return (d < clearance) | (jnp.abs(topo.linking_number(cand, other)) >= lk_max)

    c = jax.vmap(lambda arm_shapes: jax.vmap(lambda cand: jax.vmap(lambda o: conflict(cand, o))(others))(arm_shapes))(shape)
    n = m.shape[0]
    c = c & ~jnp.eye(n, dtype=bool)[:, None, :]  # (N, K, N): candidate arm, task, other arm
    return jnp.any(c, axis=-1).T
