"""Time integration of the arms, two schemes behind one :func:`advance` / :func:`step`.

``implicit`` (default): linearly implicit Euler. Per control step the exact Hessian H of the
elastic energy is taken at the current configuration and the per-rod block-tridiagonal matrix
A = M + dt^2 H is factored once; each of the ``n_substeps`` substeps then solves
A du = dt f(q) - dt^2 H u for the change of the velocities u = (v, omega) with the forces f evaluated
afresh (elastic = -grad U, gravity, gyroscopic), applies the exponential damping, the counted speed
guard and the velocity-level contact solve, and moves x' = x + dt v', Q' = exp(-[dt omega']x) Q.
The rest state follows the command through the rate-limited lag (C2 by the command); an arm
whose fastest node still exceeds v_max has its whole velocity field (v and omega) scaled down
(the counted last-resort guard; scaling only the fast nodes would create strain rates that the
stiff shear and stretch modes turn into oscillation).

``explicit`` (the reference model, ``RodParams.reference()``): PyElastica's position-Verlet scheme
with the same conservative forces (or, for the reference, the PyElastica-style loads), penalty contact evaluated every ``n_contact_interval`` substeps
and held in between, node speeds clamped to v_max after every kick.
"""
from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.physics import blocktri, contact, contact_penalty, hessian, rod
from tamarl_jax.physics.actuation import action_to_command, lag, rate_limited_lag, rest_geometry
from tamarl_jax.physics.modes import mass_blocks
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


def _penalty_contact(p, x, v, obst, ws, cand, ok, ocand, ook):
    F = contact_penalty.wall_forces(p, x, v, ws)
    Fo, gap_o, fo = contact_penalty.obstacle_forces(p, x, v, obst, ocand, ook)
    F = F + Fo
    stats = dict(min_arm_gap=jnp.asarray(np.inf, x.dtype), min_obstacle_gap=gap_o, max_contact_force=fo)
    if p.n_arms > 1:
        Fa, gap_a, fa = contact_penalty.arm_arm_forces(p, x, v, cand, ok)
        F = F + Fa
        stats["min_arm_gap"] = gap_a
        stats["max_contact_force"] = jnp.maximum(fo, fa)
    return F, stats


def explicit_substep(p: RodParams, mat: rod.Material, carry, command, base, F_ext):
    """One position-Verlet substep of length p.dt: half drift, kick with the elastic, gravity and
    gyroscopic loads (or the PyElastica-style loads, ``p.forces``) plus the held external (contact)
    force ``F_ext`` (N, M, 3), analytic damping, speed clamp, half drift. ``carry`` = (x, v, Q, omega, rest, acc) with ``acc`` the dict of C2
    accumulators."""
    x, v, Q, omega, rest, acc = carry
    dt = p.dt
    x, Q = _kinematic(x, Q, v, omega, base, 0.5 * dt)
    rest = lag(p, rest, command, dt)
    l_hat, lv_hat, kappa_hat = rest_geometry(p, rest)
    Q_base = jnp.swapaxes(base.rotation, -1, -2)
    if p.forces == "pyelastica":
        st = rod.strains(x, Q, Q_base, l_hat, lv_hat)
        F, tau = rod.pyelastica_loads(st, Q, v, omega, l_hat, lv_hat, kappa_hat, mat)
        inertia = mat.J / st.e[..., None]
    else:
        F, tau = rod.internal_loads(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat)
        tau = tau - jnp.cross(omega, mat.J * omega)
        inertia = mat.J
    F = (F + F_ext).at[..., 2].add(-p.gravity * mat.mass)
    v = v + dt * F / mat.mass[:, None]
    omega = omega + dt * tau / inertia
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


def _accumulators(dtype, overflow):
    inf = jnp.asarray(np.inf, dtype)
    return dict(
        max_speed=jnp.zeros((), dtype),
        limited_count=jnp.zeros((), jnp.int32),
        limited_amount=jnp.zeros((), dtype),
        command_limited=jnp.zeros((), jnp.int32),
        min_arm_gap=inf,
        min_obstacle_gap=inf,
        max_contact_force=jnp.zeros((), dtype),
        overflow=overflow,
    )


def advance(p: RodParams, state: RodState, command, obst: Obstacles, ws: Workspace, n_substeps: int,
            use_contact: bool = True):
    """Advance ``n_substeps`` substeps of length p.dt holding the physical ``command`` (N, S, 4);
    returns the new state and the PhysicsMetrics of the interval."""
    if p.integrator == "implicit":
        x, v, Q, omega, rest, acc = _advance_implicit(p, state, command, obst, ws, n_substeps, use_contact)
    else:
        x, v, Q, omega, rest, acc = _advance_explicit(p, state, command, obst, ws, n_substeps, use_contact)
    Q = rod.orthonormalize(Q)
    l_hat, lv_hat, _ = rest_geometry(p, rest)
    st = rod.strains(x, Q, jnp.swapaxes(state.base.rotation, -1, -2), l_hat, lv_hat)
    m = measure(p, x, v, st.kappa, st.l, state.base.position, obst, ws, acc)
    new = state.replace(x=x, v=v, Q=Q, omega=omega, rest=rest, command=command,
                        time=state.time + n_substeps * p.dt)
    return new, m


def _advance_explicit(p, state, command, obst, ws, n_substeps, use_contact):
    dtype = state.x.dtype
    mat = rod.material(p, dtype)
    use_contact = use_contact and p.contact
    if use_contact and p.n_arms > 1:
        cand, ok, overflow = contact_penalty.broadphase(p, state.x)
    else:
        K = max(1, contact_penalty.n_candidates(p))
        cand = jnp.zeros((p.n_arms, p.n_elems, K), jnp.int32)
        ok = jnp.zeros((p.n_arms, p.n_elems, K), bool)
        overflow = jnp.zeros((), jnp.int32)
    ocand, ook, o_overflow = contact_penalty.obstacle_broadphase(p, state.x, obst)
    acc = _accumulators(dtype, overflow + o_overflow)
    k = p.n_contact_interval if use_contact else 1
    if n_substeps % k:
        raise ValueError(f"n_substeps={n_substeps} is not a multiple of the contact interval {k}")
    base = state.base

    def outer(carry, _):
        x, v = carry[0], carry[1]
        acc = carry[5]
        if use_contact:
            F_ext, stats = _penalty_contact(p, x, v, obst, ws, cand, ok, ocand, ook)
            acc = dict(acc)
            acc["min_arm_gap"] = jnp.minimum(acc["min_arm_gap"], stats["min_arm_gap"])
            acc["min_obstacle_gap"] = jnp.minimum(acc["min_obstacle_gap"], stats["min_obstacle_gap"])
            acc["max_contact_force"] = jnp.maximum(acc["max_contact_force"], stats["max_contact_force"])
        else:
            F_ext = jnp.zeros_like(x)
        carry = carry[:5] + (acc,)
        for _ in range(k):  # contact interval is small (1-4): unrolled
            carry = explicit_substep(p, mat, carry, command, base, F_ext)
        return carry, None

    carry = (state.x, state.v, state.Q, state.omega, state.rest, acc)
    carry, _ = jax.lax.scan(outer, carry, None, length=n_substeps // k)
    return carry


def _follow_rotation(x, Q, dv):
    """Material-frame angular velocity change (N, E, 3) that turns each element's frame with its edge
    when the contact solve changes the node velocities by ``dv`` (N, M, 3): the smallest rotation
    rate t x d(t')/|t|^2 of the edge t, so the contact creates no shear or twist rate."""
    t = x[:, 1:] - x[:, :-1]
    dt_ = dv[:, 1:] - dv[:, :-1]
    w = jnp.cross(t, dt_) / jnp.sum(t * t, -1, keepdims=True)
    return rod.matvec(Q, w)


def system_factor(p: RodParams, mat: rod.Material, x, Q, Q_base, rest, dt: float):
    """Hessian blocks (D, L) of the elastic energy at (x, Q) and the factorisation of
    A = M + dt^2 H, per rod."""
    l_hat, lv_hat, kappa_hat = rest_geometry(p, rest)
    D, L = hessian.hessian_blocks(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat, geometric=p.geometric_stiffness)
    Mb = mass_blocks(p, mat, x.dtype)
    A_D = D * (dt * dt) + jnp.eye(6, dtype=x.dtype) * Mb[..., None, :]
    return D, L, blocktri.factor(A_D, L * (dt * dt))


def _advance_implicit(p, state, command, obst, ws, n_substeps, use_contact):
    """Implicit substeps in chunks of one control step (p.n_substeps): the broadphase, the Hessian
    and the factorisation are refreshed at the start of every chunk."""
    dtype = state.x.dtype
    k = p.n_substeps
    if n_substeps % k:
        raise ValueError(f"n_substeps={n_substeps} is not a multiple of the control step's {k} substeps")
    contacts_on = use_contact and p.contact
    acc = _accumulators(dtype, jnp.zeros((), jnp.int32))
    carry = (state.x, state.v, state.Q, state.omega, state.rest, acc)
    if n_substeps == k:
        return _control_chunk(p, state.base, command, obst, ws, contacts_on, carry)
    carry, _ = jax.lax.scan(lambda c, _: (_control_chunk(p, state.base, command, obst, ws, contacts_on, c), None),
                            carry, None, length=n_substeps // k)
    return carry


def _control_chunk(p, base, command, obst, ws, contacts_on, carry):
    """One control step of p.n_substeps implicit substeps from ``carry`` = (x, v, Q, omega, rest,
    acc)."""
    x0, _, Q0, _, rest0, acc = carry
    dtype = x0.dtype
    dt = p.dt
    mat = rod.material(p, dtype)
    Q_base = jnp.swapaxes(base.rotation, -1, -2)
    if contacts_on:
        if p.n_arms > 1:
            pairs, ok, overflow = contact.arm_pairs(p, x0)
        else:
            pairs, ok, overflow = jnp.zeros((1, 2), jnp.int32), jnp.zeros((1,), bool), jnp.zeros((), jnp.int32)
        opairs, ook, o_over = contact.obstacle_pairs(p, x0, obst)
        acc = dict(acc)
        acc["overflow"] = acc["overflow"] + overflow + o_over
    H_D, H_L, fact = system_factor(p, mat, x0, Q0, Q_base, rest0, dt)
    inv_mass = jnp.broadcast_to(1.0 / mat.mass, (p.n_arms, p.n_nodes)).at[:, 0].set(0.0)
    damp = float(np.exp(-p.damping * dt))
    rdamp = float(np.exp(-p.rot_damping * dt))
    margin = jnp.asarray(contact.broadphase_margin(p), dtype)

    def sub(carry, i):
        (x, v, Q, omega, rest, acc), warm = carry
        rest, limited = rate_limited_lag(p, rest, command, dt)
        l_hat, lv_hat, kappa_hat = rest_geometry(p, rest)
        F, tau = rod.internal_loads(x, Q, Q_base, l_hat, lv_hat, kappa_hat, mat)
        F = F.at[..., 2].add(-p.gravity * mat.mass)
        tau = tau - jnp.cross(omega, mat.J * omega)
        u = hessian.to_blocks(v, omega)
        rhs = dt * jnp.concatenate([F[:, 1:], tau], -1) - (dt * dt) * hessian.block_matvec(H_D, H_L, u)
        u = u + blocktri.solve(fact, rhs)
        v, omega = hessian.from_blocks(u, jnp.zeros_like(v[:, :1]))
        v = v * damp
        omega = omega * rdamp
        speed = jnp.sqrt(jnp.sum(v * v, -1))
        if p.speed_guard:  # scale each arm's whole velocity field, so no strain rate is created
            over = speed > p.v_max
            top = jnp.max(speed, -1)
            scale = jnp.where(top > p.v_max, p.v_max / jnp.maximum(top, 1e-30), 1.0)
            v = v * scale[:, None, None]
            omega = omega * scale[:, None, None]
        else:
            over = jnp.zeros(speed.shape, bool)
        acc = dict(acc)
        acc["limited_count"] = acc["limited_count"] + jnp.sum(over).astype(jnp.int32)
        acc["limited_amount"] = acc["limited_amount"] + jnp.sum(jnp.where(over, speed - p.v_max, 0.0))
        acc["command_limited"] = acc["command_limited"] + jnp.sum(limited).astype(jnp.int32)
        if contacts_on:
            cs = contact.narrowphase(p, x, pairs, ok, opairs, ook, obst)
            v_free = v
            # the first substep starts cold (new pairs); the later ones are warm-started
            # a static count where both are equal (the loop is then unrolled: reverse-mode
            # differentiable, as the safety layer's lookahead needs)
            same = p.contact_iterations == p.contact_iterations_warm
            n_iter = p.contact_iterations if same else jnp.where(i == 0, p.contact_iterations, p.contact_iterations_warm)
            v, ln, lt = contact.solve(p, cs, x, v, inv_mass, dt, ws, n_iter, warm)
            warm = (ln, lt)
            if p.contact_follow:
                omega = omega + _follow_rotation(x, Q, v - v_free)
            big = jnp.asarray(np.inf, dtype)
            gap_a = jnp.min(jnp.where(cs.active & cs.arm_arm, cs.gap, margin))
            gap_o = jnp.min(jnp.where(cs.active & ~cs.arm_arm, cs.gap, big))
            acc["min_arm_gap"] = jnp.minimum(acc["min_arm_gap"], gap_a if p.n_arms > 1 else big)
            acc["min_obstacle_gap"] = jnp.minimum(acc["min_obstacle_gap"], gap_o)
            acc["max_contact_force"] = jnp.maximum(acc["max_contact_force"], jnp.max(ln) / dt)
        acc["max_speed"] = jnp.maximum(acc["max_speed"], jnp.sqrt(jnp.max(jnp.sum(v * v, -1))))
        x = x + dt * v
        x = x.at[:, 0].set(base.position)
        Q = rod.matmul3(rod.rotation_exp(dt * omega), Q)
        return ((x, v, Q, omega, rest, acc), warm), None

    carry = carry[:5] + (acc,)
    if contacts_on:
        C = 2 * pairs.shape[0] + opairs.shape[0]
        warm = (jnp.zeros((C,), dtype), jnp.zeros((C, 3), dtype))
    else:
        warm = None
    (carry, _), _ = jax.lax.scan(sub, (carry, warm), jnp.arange(p.n_substeps))
    return carry


@functools.partial(jax.jit, static_argnums=0)
def step(p: RodParams, state: RodState, action, obst: Obstacles, ws: Workspace):
    """One control step (1 / p.control_hz seconds, p.n_substeps substeps) of N arms under ``action``
    (N, action_size) in [-1, 1]. Returns (new RodState, PhysicsMetrics). jit / vmap-able over
    environments (vmap the state, action, obstacles and workspace)."""
    _check_inputs(p, state, action, obst, ws)
    command = action_to_command(p, action.astype(state.x.dtype))
    return advance(p, state, command, obst, ws, p.n_substeps)
