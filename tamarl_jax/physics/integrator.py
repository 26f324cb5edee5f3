"""Time integration: PyElastica's position-Verlet scheme for the Cosserat rod, ``n_substeps``
substeps per control step, clamped bases, analytic exponential damping, node speed limit (C2);
contact forces evaluated every ``n_contact_interval`` substeps and held in between (multi-rate)."""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.physics import contact, rod
from tamarl_jax.physics.actuation import action_to_command, lag, rest_geometry
from tamarl_jax.physics.metrics import PhysicsMetrics, measure
from tamarl_jax.physics.params import RodParams
from tamarl_jax.physics.state import Obstacles, RodState, Workspace


def _kinematic(x, Q, v, omega, base, h):
    x = x + h * v
    Q = rod.matmul3(rod.rotation_exp(h * omega), Q)
    x = x.at[:, 0].set(base.position)
    return x, Q


def limit_speed(v, v_max):
    """Scale node velocities (..., 3) down to |v| <= v_max [m/s]; returns (v, speed before,
    limited mask)."""
    speed = jnp.sqrt(jnp.sum(v * v, -1) + 1e-30)
    over = speed > v_max
    scale = jnp.where(over, v_max / speed, 1.0)
    return v * scale[..., None], speed, over


def _contact(p, x, v, obst, ws, cand, ok, ocand, ook):
    F = contact.wall_forces(p, x, v, ws)
    Fo, gap_o, fo = contact.obstacle_forces(p, x, v, obst, ocand, ook)
    F = F + Fo
    stats = dict(min_arm_gap=jnp.asarray(np.inf, x.dtype), min_obstacle_gap=gap_o, max_contact_force=fo)
    if p.n_arms > 1:
        Fa, gap_a, fa = contact.arm_arm_forces(p, x, v, cand, ok)
        F = F + Fa
        stats["min_arm_gap"] = gap_a
        stats["max_contact_force"] = jnp.maximum(fo, fa)
    return F, stats


def substep(p: RodParams, mat: rod.Material, carry, command, base, F_ext):
    """One position-Verlet substep of length p.dt: half drift, kick with internal and gravity loads
    plus the held external (contact) force ``F_ext`` (N, M, 3), analytic damping, speed limit, half
    drift. ``carry`` = (x, v, Q, omega, rest, acc) with ``acc`` the dict of C2 accumulators."""
    x, v, Q, omega, rest, acc = carry
    dt = p.dt
    x, Q = _kinematic(x, Q, v, omega, base, 0.5 * dt)
    rest = lag(p, rest, command, dt)
    l_hat, lv_hat, kappa_hat = rest_geometry(p, rest)
    st = rod.strains(x, Q, jnp.swapaxes(base.rotation, -1, -2), l_hat, lv_hat)
    F, tau = rod.internal_loads(st, Q, v, omega, l_hat, lv_hat, kappa_hat, mat)
    F = (F + F_ext).at[..., 2].add(-p.gravity * mat.mass)
    v = v + dt * F / mat.mass[:, None]
    omega = omega + dt * tau * st.e[..., None] / mat.J
    v = v * float(np.exp(-p.damping * dt))
    omega = omega * float(np.exp(-p.rot_damping * dt))
    v = v.at[:, 0].set(0.0)
    v, speed, over = limit_speed(v, p.v_max)
    x, Q = _kinematic(x, Q, v, omega, base, 0.5 * dt)
    acc = dict(acc)
    acc["max_speed"] = jnp.maximum(acc["max_speed"], jnp.max(speed))
    acc["limited_count"] = acc["limited_count"] + jnp.sum(over).astype(jnp.int32)
    acc["limited_amount"] = acc["limited_amount"] + jnp.sum(jnp.where(over, speed - p.v_max, 0.0))
    return x, v, Q, omega, rest, acc


def _check_inputs(p: RodParams, state: RodState, action, obst: Obstacles, ws: Workspace):
    chex.assert_shape(state.x, (p.n_arms, p.n_nodes, 3))
    chex.assert_shape(state.Q, (p.n_arms, p.n_elems, 3, 3))
    chex.assert_shape(action, (p.n_arms, p.action_size))
    chex.assert_rank(obst.center, 2)
    if obst.center.shape[0] < 1:
        raise ValueError("Obstacles must hold at least one (possibly inactive) sphere: use Obstacles.empty(1)")
    chex.assert_shape(ws.lo, (3,))
    chex.assert_shape(ws.hi, (3,))


def advance(p: RodParams, state: RodState, command, obst: Obstacles, ws: Workspace, n_substeps: int,
            use_contact: bool = True):
    """Advance ``n_substeps`` substeps holding the physical ``command`` (N, S, 4); returns the new
    state and the PhysicsMetrics of the interval."""
    dtype = state.x.dtype
    mat = rod.material(p, dtype)
    if use_contact and p.n_arms > 1:
        cand, ok, overflow = contact.broadphase(p, state.x)
    else:
        K = max(1, contact.n_candidates(p))
        cand = jnp.zeros((p.n_arms, p.n_elems, K), jnp.int32)
        ok = jnp.zeros((p.n_arms, p.n_elems, K), bool)
        overflow = jnp.zeros((), jnp.int32)
    ocand, ook, o_overflow = contact.obstacle_broadphase(p, state.x, obst)
    overflow = overflow + o_overflow
    inf = jnp.asarray(np.inf, dtype)
    acc = dict(
        max_speed=jnp.zeros((), dtype),
        limited_count=jnp.zeros((), jnp.int32),
        limited_amount=jnp.zeros((), dtype),
        min_arm_gap=inf,
        min_obstacle_gap=inf,
        max_contact_force=jnp.zeros((), dtype),
        overflow=overflow,
    )
    k = p.n_contact_interval if use_contact else 1
    if n_substeps % k:
        raise ValueError(f"n_substeps={n_substeps} is not a multiple of the contact interval {k}")
    base = state.base

    def inner(carry, F_ext):
        return substep(p, mat, carry, command, base, F_ext), None

    def outer(carry, _):
        x, v = carry[0], carry[1]
        acc = carry[5]
        if use_contact:
            F_ext, stats = _contact(p, x, v, obst, ws, cand, ok, ocand, ook)
            acc = dict(acc)
            acc["min_arm_gap"] = jnp.minimum(acc["min_arm_gap"], stats["min_arm_gap"])
            acc["min_obstacle_gap"] = jnp.minimum(acc["min_obstacle_gap"], stats["min_obstacle_gap"])
            acc["max_contact_force"] = jnp.maximum(acc["max_contact_force"], stats["max_contact_force"])
        else:
            F_ext = jnp.zeros_like(x)
        carry = carry[:5] + (acc,)
        for _ in range(k):  # contact interval is small (1-4): unrolled
            carry, _ = inner(carry, F_ext)
        return carry, None

    carry = (state.x, state.v, state.Q, state.omega, state.rest, acc)
    (x, v, Q, omega, rest, acc), _ = jax.lax.scan(outer, carry, None, length=n_substeps // k)
    Q = rod.orthonormalize(Q)
    l_hat, lv_hat, _ = rest_geometry(p, rest)
    st = rod.strains(x, Q, jnp.swapaxes(state.base.rotation, -1, -2), l_hat, lv_hat)
    m = measure(p, x, v, st.kappa, st.l, state.base.position, obst, ws, acc)
    new = state.replace(x=x, v=v, Q=Q, omega=omega, rest=rest, command=command,
                        time=state.time + n_substeps * p.dt)
    return new, m


@functools.partial(jax.jit, static_argnums=0)
def step(p: RodParams, state: RodState, action, obst: Obstacles, ws: Workspace):
    """One control step (1 / p.control_hz seconds, p.n_substeps substeps) of N arms under ``action``
    (N, action_size) in [-1, 1]. Returns (new RodState, PhysicsMetrics). jit / vmap-able over
    environments (vmap the state, action, obstacles and workspace)."""
    _check_inputs(p, state, action, obst, ws)
    command = action_to_command(p, action.astype(state.x.dtype))
    return advance(p, state, command, obst, ws, p.n_substeps)
