"""Per-control-step measurements of constraints C1-C3, contact and numerical health."""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from tamarl_jax.physics.params import RodParams


@struct.dataclass
class PhysicsMetrics:
    """Measured over one control step (``_sub``: over all substeps; otherwise at its end).

    C1: ``c1_obstacle_violations`` (node, sphere) pairs with |r - o| < r_l + r_arm;
    ``c1_workspace_violations`` nodes outside the box; ``c1_violations`` their sum.
    C2: ``c2_max_speed`` [m/s] largest node speed over the substeps (explicit scheme: before the
    clamp; implicit: the velocities the nodes move with, after the guard and the contact solve); ``c2_limited_count``
    node-substeps whose speed was limited to v_max; ``c2_limited_amount`` [m/s] sum of the removed
    speed; ``c2_max_speed_after`` [m/s] largest speed after limiting at the end of the step.
    C3: ``c3_curvature_violations`` Voronoi points with sqrt(kx^2 + ky^2) > kappa_max,
    ``c3_max_curvature`` [1/m]; ``c3_torsion_violations`` with |kz| > tau_max, ``c3_max_torsion``;
    ``c3_length_violations`` arms with arc length > length_max, ``c3_max_arc_length`` [m].
    Contact: ``min_arm_gap`` / ``min_obstacle_gap`` [m] smallest surface distance over substeps
    (negative: penetration; arm-arm is capped at the broadphase margin, obstacle inf if none);
    ``max_arm_penetration`` / ``max_obstacle_penetration`` [m]; ``max_contact_force`` [N] largest
    pair force; ``contact_overflow`` broadphase pairs (arm-arm and arm-sphere) within the margin that did not
    fit the candidate slots (they get no force this step).
    ``nan``: any non-finite state; ``blowup``: non-finite or a node farther than 4 length_max from
    its base.
    """

    c1_obstacle_violations: jnp.ndarray
    c1_workspace_violations: jnp.ndarray
    c1_violations: jnp.ndarray
    c2_max_speed: jnp.ndarray
    c2_limited_count: jnp.ndarray
    c2_limited_amount: jnp.ndarray
    c2_max_speed_after: jnp.ndarray
    c2_command_limited: jnp.ndarray
    c3_curvature_violations: jnp.ndarray
    c3_max_curvature: jnp.ndarray
    c3_torsion_violations: jnp.ndarray
    c3_max_torsion: jnp.ndarray
    c3_length_violations: jnp.ndarray
    c3_max_arc_length: jnp.ndarray
    min_arm_gap: jnp.ndarray
    min_obstacle_gap: jnp.ndarray
    max_arm_penetration: jnp.ndarray
    max_obstacle_penetration: jnp.ndarray
    max_contact_force: jnp.ndarray
    contact_overflow: jnp.ndarray
    nan: jnp.ndarray
    blowup: jnp.ndarray


def measure(p: RodParams, x, v, kappa, l, base_pos, obst, ws, sub) -> PhysicsMetrics:
    """Assemble :class:`PhysicsMetrics` from the end-of-step state (x, v (N, M, 3), curvature kappa
    (N, E, 3), Voronoi 0 at the base), element lengths l (N, E)) and the substep accumulators
    ``sub`` (dict)."""
    d = jnp.sqrt(jnp.sum((x[:, :, None, :] - obst.center) ** 2, -1))
    c1o = jnp.sum((d < obst.radius + p.radius) & obst.active).astype(jnp.int32)
    outside = jnp.any((x < ws.lo) | (x > ws.hi), -1)
    c1w = jnp.sum(outside).astype(jnp.int32)
    kb = jnp.sqrt(kappa[..., 0] ** 2 + kappa[..., 1] ** 2)
    kz = jnp.abs(kappa[..., 2])
    arc = jnp.sum(l, -1)
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(v)) & jnp.all(jnp.isfinite(kappa))
    far = jnp.max(jnp.sqrt(jnp.sum((x - base_pos[:, None, :]) ** 2, -1))) > 4.0 * p.length_max
    speed = jnp.sqrt(jnp.sum(v * v, -1))
    return PhysicsMetrics(
        c1_obstacle_violations=c1o,
        c1_workspace_violations=c1w,
        c1_violations=c1o + c1w,
        c2_max_speed=sub["max_speed"],
        c2_limited_count=sub["limited_count"],
        c2_limited_amount=sub["limited_amount"],
        c2_max_speed_after=jnp.max(speed),
        c2_command_limited=sub["command_limited"],
        c3_curvature_violations=jnp.sum(kb > p.kappa_max).astype(jnp.int32),
        c3_max_curvature=jnp.max(kb),
        c3_torsion_violations=jnp.sum(kz > p.tau_max).astype(jnp.int32),
        c3_max_torsion=jnp.max(kz),
        c3_length_violations=jnp.sum(arc > p.length_max).astype(jnp.int32),
        c3_max_arc_length=jnp.max(arc),
        min_arm_gap=sub["min_arm_gap"],
        min_obstacle_gap=sub["min_obstacle_gap"],
        max_arm_penetration=jnp.maximum(-sub["min_arm_gap"], 0.0),
        max_obstacle_penetration=jnp.maximum(-sub["min_obstacle_gap"], 0.0),
        max_contact_force=sub["max_contact_force"],
        contact_overflow=sub["overflow"],
        nan=~finite,
        blowup=(~finite) | far,
    )
