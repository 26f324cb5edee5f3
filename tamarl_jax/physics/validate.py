"""Validation cases of the rod model against independent truth; ``python -m
tamarl_jax.physics.validate`` runs them at the default size, prints a table (case, result,
measured error, bound, seconds) and writes ``validation.json`` ({case: {"error": ..., "bound":
..., "pass": ...}}) and ``validation.png`` (each case's error as a fraction of its bound) to
``--out`` (default ``validation/``). The tests run the same cases at small size. Every error is defined in its case's docstring."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics
from tamarl_jax.physics import blocktri, bvp, contact, reference, rod
from tamarl_jax.physics import state as pstate
from tamarl_jax.topology import linking_number


def _horizontal_base(dtype):
    R = jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype)
    return physics.BasePose(position=jnp.zeros((3,), dtype), rotation=R)


def _hanging_base(dtype):
    return physics.BasePose(position=jnp.zeros((3,), dtype), rotation=jnp.diag(jnp.array([1.0, -1.0, -1.0], dtype)))


def _batched(base):
    return physics.BasePose(position=base.position[None], rotation=base.rotation[None])


def _big_ws(dtype, top: float = 10.0):
    return physics.Workspace(lo=jnp.full((3,), -10.0, dtype), hi=jnp.array([10.0, 10.0, top], dtype))


def _run(p, state, act, obst, ws, steps):
    """``steps`` control steps holding ``act``; returns the final state and per-step (x, metrics)."""
    @jax.jit
    def go(state):
        def body(s, _):
            s, m = physics.step(p, s, act, obst, ws)
            return s, (s.x, m)

        return jax.lax.scan(body, state, None, length=steps)

    return go(state)


def cantilever_large(n_nodes: int = 10, dtype=jnp.float32) -> dict:
    """Horizontal cantilever under its own weight at the operating stiffness (E = 1e6 Pa,
    w L^3 / EI = 13.5, tip sagging 0.77 L): static tip position against the planar Reissner-rod
    boundary-value solution (:mod:`tamarl_jax.physics.bvp`, scipy solve_bvp, extensible and
    shearable like the discrete rod). Error: tip distance / L."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, damping=5.0, rot_damping=5.0)
    x, res = physics.static_shape(p, jnp.zeros(p.action_size, dtype), _horizontal_base(dtype), tol=1e-5,
                                  return_residual=True)
    ref = bvp.cantilever_bvp(p.length, p.radius, p.youngs_modulus, p.G, p.density, p.gravity)
    tip = np.asarray(x[-1], np.float64)[[0, 2]]
    err = float(np.linalg.norm(tip - np.asarray(ref["tip"])) / p.length)
    return dict(error=err, bound=0.01, tip_m=tip.tolist(), bvp_tip_m=list(ref["tip"]),
                residual_speed=float(res))


def cantilever(n_nodes: int = 10, dtype=jnp.float32) -> dict:
    """Horizontal cantilever under its own weight, stiff (E = 5e7 Pa, tip deflection ~3 % of L):
    static tip deflection vs Timoshenko's w L^4 / (8 E I) + w L^2 / (2 k G A) (linear theory with
    shear, k = 27/28). Error relative to that value."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, youngs_modulus=5e7, damping=30.0, rot_damping=30.0)
    x, res = physics.static_shape(p, jnp.zeros(p.action_size, dtype), _horizontal_base(dtype), tol=1e-5,
                                  return_residual=True)
    delta = -float(x[-1, 2])
    exact = bvp.timoshenko_tip(p.length, p.radius, p.youngs_modulus, p.G, p.density, p.gravity)
    eb = p.line_weight * p.length**4 / (8.0 * p.bending_stiffness)
    return dict(error=abs(delta / exact - 1.0), bound=0.03, tip_deflection_m=delta, timoshenko_m=exact,
                euler_bernoulli_m=eb, residual_speed=float(res))


def refinement(sizes=(6, 11, 21, 41), dtype=jnp.float32) -> dict:
    """Observed order of convergence of the large-deflection cantilever tip (against the BVP
    solution) as the element count doubles: error = 2 - the smallest observed order, bound 0.2
    (order >= 1.8)."""
    errs = [cantilever_large(n, dtype)["error"] for n in sizes]
    orders = [float(np.log2(errs[i] / errs[i + 1])) for i in range(len(sizes) - 1)]
    return dict(error=max(0.0, 2.0 - min(orders)), bound=0.2, sizes=list(sizes), tip_err_over_L=errs,
                observed_orders=orders)


def arc(n_nodes: int = 10, a: float = 0.5, dtype=jnp.float32) -> dict:
    """Gravity off, constant curvature command kappa = a kappa_max on all sections: node positions
    vs the exact circular arc of that curvature tangent to the base (max distance / L), and the
    curvature of the circle through the first, middle and last node vs the command. Bound 0.6 %
    (measured at 10 nodes: 0.21 % at a = 0.5, 0.40 % at 0.7, 0.82 % at 1.0: the chords of a
    tighter arc)."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, gravity=0.0, damping=5.0, rot_damping=5.0)
    cmd = jnp.zeros(p.action_size, dtype).at[0::4].set(a)
    x = np.asarray(physics.static_shape(p, cmd, _hanging_base(dtype), tol=1e-5), np.float64)
    k = a * p.kappa_max
    s = np.linspace(0.0, p.length, p.n_nodes)
    exact = np.stack([0 * s, (1 - np.cos(k * s)) / k, -np.sin(k * s) / k], -1)
    err = np.max(np.linalg.norm(x - exact, axis=-1)) / p.length
    # radius of the circle through first, middle and last node
    A, B, C = x[0], x[len(x) // 2], x[-1]
    a_, b_, c_ = np.linalg.norm(B - C), np.linalg.norm(A - C), np.linalg.norm(A - B)
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A))
    k_fit = 4 * area / (a_ * b_ * c_)
    return dict(error=max(err, abs(k_fit / k - 1.0)), bound=0.006, position_error_over_L=err,
                curvature_fit=k_fit, curvature_cmd=k)


def twist(n_nodes: int = 10, a: float = 0.5, dtype=jnp.float32) -> dict:
    """Gravity off, twist command kappa_z = a tau_max: rotation angle of the last element's frame
    about the axis vs a tau_max (L - h / 2) (the frame sits at the element midpoint), relative.
    Bound 1 % (measured 0.45 % at 10 nodes, a = 0.5 to 1)."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, gravity=0.0, damping=5.0, rot_damping=5.0)
    cmd = jnp.zeros(p.action_size, dtype).at[2::4].set(a)
    base = _hanging_base(dtype)
    q = dataclasses.replace(p, damping=5.0)
    bp = physics.BasePose(position=base.position[None], rotation=base.rotation[None])
    state = physics.init_state(q, bp)
    command = physics.action_to_command(q, cmd[None])
    state = state.replace(rest=command, command=command)
    from tamarl_jax.physics.static import relax

    state, _ = jax.jit(lambda s: relax(q, s, command, 1e-5, 20.0))(state)
    Q = np.asarray(state.Q[0, -1], np.float64)
    d1b, d2b = np.asarray(base.rotation[:, 0]), np.asarray(base.rotation[:, 1])
    angle = np.arctan2(Q[0] @ d2b, Q[0] @ d1b)
    h = p.length / p.n_elems
    exact = a * p.tau_max * (p.length - 0.5 * h)
    tip_dev = float(np.linalg.norm(np.asarray(state.x[0, -1]) - np.array([0, 0, -p.length])))
    return dict(error=abs(angle / exact - 1.0), bound=0.01, angle_rad=float(angle), expected_rad=exact,
                tip_offset_m=tip_dev)


def energy_decay(n_nodes: int = 10, steps: int = 120, dtype=jnp.float32) -> dict:
    """Soft horizontal cantilever released straight under gravity, no actuation: total energy
    (kinetic + elastic + gravitational) sampled every control step must not increase (error: largest
    step-to-step increase relative to the energy released) and the arm must come to rest (final
    node speed below 1e-3 m/s)."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, damping=3.0, rot_damping=3.0)
    base = _horizontal_base(dtype)
    bp = physics.BasePose(position=base.position[None], rotation=base.rotation[None])
    state = physics.init_state(p, bp)
    obst = physics.Obstacles.empty(1, dtype)
    ws = physics.Workspace(lo=jnp.full((3,), -10.0, dtype), hi=jnp.full((3,), 10.0, dtype))
    act = jnp.zeros((1, p.action_size), dtype)

    def body(s, _):
        s, m = physics.step(p, s, act, obst, ws)
        return s, (physics.total_energy(p, s)[0], m.c2_max_speed_after)

    state, (E, speed) = jax.lax.scan(body, state, None, length=steps)
    E = np.concatenate([[float(physics.total_energy(p, physics.init_state(p, bp))[0])], np.asarray(E, np.float64)])
    released = E[0] - E[-1]
    inc = float(np.max(np.diff(E)) / released)
    rest = float(speed[-1])
    # float32 round-off of the energy: measured 2.4e-7 (120 steps) and 3.9e-7 (140); final speed 1.7e-5 m/s
    return dict(error=max(inc, 0.0), bound=2e-6, final_speed=rest, final_speed_bound=1e-4,
                rest=bool(rest < 1e-3), energy_start=E[0], energy_end=E[-1], pass_rest=rest < 1e-3)


def energy_conservation(n_nodes: int = 10, t_end: float = 10.0, forces: str = "energy", dtype=jnp.float64) -> dict:
    """Undamped, contact-free horizontal cantilever released straight under gravity, integrated by
    the symplectic explicit scheme at half its stable substep for ``t_end`` seconds: largest drift of
    the total energy (kinetic + elastic + gravitational) from its initial value, relative to the
    peak kinetic energy. A conservative force field keeps it bounded at O(dt^2); ``forces =
    "pyelastica"`` runs the earlier, non-conservative loads for comparison."""
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:
        with jax.enable_x64(True):
            return energy_conservation(n_nodes, t_end, forces, dtype)
    q = physics.RodParams(n_arms=1, n_nodes=n_nodes, damping=0.0, rot_damping=0.0, integrator="explicit",
                          forces=forces, v_max=1e3, contact_stiffness=0.0)
    n_sub = 2 * int(np.ceil(q.control_dt / q.stable_dt()))
    p = dataclasses.replace(q, substeps=n_sub)
    bp = _batched(_horizontal_base(dtype))
    state = physics.init_state(p, bp)
    obst = physics.Obstacles.empty(1, dtype)
    ws = _big_ws(dtype)
    steps = int(round(t_end / p.control_dt))

    @jax.jit
    def go(state):
        def body(s, _):
            s, _m = physics.advance(p, s, s.command, obst, ws, p.n_substeps, use_contact=False)
            mat = rod.material(p, dtype)
            return s, (physics.total_energy(p, s)[0], physics.kinetic_energy(s.v, s.omega, mat)[0])

        return jax.lax.scan(body, state, None, length=steps)

    E0 = float(physics.total_energy(p, state)[0])
    _, (E, K) = go(state)
    E, K = np.asarray(E, np.float64), np.asarray(K, np.float64)
    drift = float(np.max(np.abs(E - E0)) / np.max(K))
    return dict(error=drift, bound=1e-3, forces=forces, substeps=n_sub, dt_s=p.dt, peak_kinetic_J=float(np.max(K)),
                final_drift=float((E[-1] - E0) / np.max(K)))


def force_check(n_nodes: int = 10, seed: int = 0) -> dict:
    """In float64 at a random bent, stretched and twisted configuration: the closed-form forces and
    torques against central finite differences of the elastic energy (step 1e-6), and the
    closed-form Hessian blocks against the symmetric part of central differences of the loads.
    Error: largest relative deviation."""
    from tamarl_jax.physics import hessian
    from tamarl_jax.physics.actuation import rest_geometry

    with jax.enable_x64(True):
        f64 = jnp.float64
        p = physics.RodParams(n_arms=1, n_nodes=n_nodes)
        rng = np.random.default_rng(seed)
        base = physics.hanging_bases(jnp.zeros((1, 3), f64))
        rest = physics.action_to_command(p, jnp.asarray(rng.uniform(-1, 1, (1, p.action_size)), f64))
        x, Q = pstate.straight_arms(p, base, rest)
        x = x + jnp.asarray(rng.normal(0, 0.01, x.shape), f64).at[:, 0].set(0.0)
        Q = rod.matmul3(rod.rotation_exp(jnp.asarray(rng.normal(0, 0.2, Q.shape[:-1]), f64)), Q)
        l_hat, lv_hat, kappa_hat = rest_geometry(p, rest)
        mat = rod.material(p, f64)
        Qb = jnp.swapaxes(base.rotation, -1, -2)

        energy = jax.jit(lambda x, th: jnp.sum(rod.elastic_energy(x, rod.matmul3(rod.rotation_exp(th), Q), Qb, l_hat,
                                                                  lv_hat, kappa_hat, mat)))

        def U(x, th):
            return float(energy(x, th))

        F, tau = rod.internal_loads(x, Q, Qb, l_hat, lv_hat, kappa_hat, mat)
        h = 1e-6
        th0 = jnp.zeros(Q.shape[:-1], f64)
        Ffd = np.zeros(x.shape)
        tfd = np.zeros(th0.shape)
        for i in range(1, p.n_nodes):
            for c in range(3):
                e = jnp.zeros_like(x).at[0, i, c].set(h)
                Ffd[0, i, c] = -(U(x + e, th0) - U(x - e, th0)) / (2 * h)
        for k in range(p.n_elems):
            for c in range(3):
                e = th0.at[0, k, c].set(h)
                tfd[0, k, c] = -(U(x, e) - U(x, -e)) / (2 * h)
        ef = float(np.max(np.abs(np.asarray(F)[:, 1:] - Ffd[:, 1:])) / np.max(np.abs(Ffd)))
        et = float(np.max(np.abs(np.asarray(tau) - tfd)) / np.max(np.abs(tfd)))
        D, L = hessian.hessian_blocks(x, Q, Qb, l_hat, lv_hat, kappa_hat, mat)
        H = np.asarray(blocktri.dense(D[0], L[0]))

        @jax.jit
        def loads(x, th):
            Fx, tq = rod.internal_loads(x, rod.matmul3(rod.rotation_exp(th), Q), Qb, l_hat, lv_hat, kappa_hat, mat)
            return jnp.concatenate([Fx[0, 1:], tq[0]], -1).reshape(-1)

        def loads_vec(x, th):
            return np.asarray(loads(x, th))

        Hfd = np.zeros_like(H)
        for k in range(p.n_elems):
            for c in range(6):
                if c < 3:
                    e = jnp.zeros_like(x).at[0, k + 1, c].set(h)
                    col = -(loads_vec(x + e, th0) - loads_vec(x - e, th0)) / (2 * h)
                else:
                    e = th0.at[0, k, c - 3].set(h)
                    col = -(loads_vec(x, e) - loads_vec(x, -e)) / (2 * h)
                Hfd[:, 6 * k + c] = col
        # the torque at exp(-[theta]x) Q is the derivative along a rotation composed after theta, so
        # the differenced Jacobian carries an antisymmetric Lie-bracket part; the Hessian is its
        # symmetric part
        Hfd = 0.5 * (Hfd + Hfd.T)
        eh = float(np.max(np.abs(H - Hfd)) / np.max(np.abs(Hfd)))
    # finite differences of step h in float64 carry about eps / h = 1e-10 of round-off: measured
    # 1.3e-11 (forces), 9.8e-11 (torques), 2.6e-11 (Hessian)
    return dict(error=max(ef, et, eh), bound=1e-9, force_err=ef, torque_err=et, hessian_err=eh)


def resting_contact(kind: str = "pair", t_end: float = 5.0, dtype=jnp.float32) -> dict:
    """Resting contact with the speed guard off. ``pair``: two straight hanging arms whose bases are
    2 r - 0.5 mm apart, zero command. ``sphere``: a hanging arm bent (0.3 kappa_max) against a
    sphere (r = 5 cm) that overlaps its straight pose by 0.5 mm. Error: largest node speed over the
    last second (after 4 s) [m/s], bound 3 mm/s (pair) and 0.5 mm/s (sphere), a few times the
    speeds measured (0.85 mm/s and 0.09 mm/s on a 2-core AMD EPYC; 0.44 mm/s for the pair in an
    earlier measurement on a 2-core Xeon); ``pass_gap``: no
    interpenetration beyond 5 % of r at any substep."""
    if kind == "pair":
        p = physics.RodParams(n_arms=2, speed_guard=False)
        d = 2 * p.radius - 5e-4
        base = physics.hanging_bases(jnp.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]], dtype))
        act = jnp.zeros((2, p.action_size), dtype)
        obst = physics.Obstacles.empty(1, dtype)
    else:
        p = physics.RodParams(n_arms=1, speed_guard=False)
        base = physics.hanging_bases(jnp.zeros((1, 3), dtype))
        R = 0.05
        obst = physics.Obstacles(center=jnp.array([[R + p.radius - 5e-4, 0.0, -0.35]], dtype),
                                 radius=jnp.array([R], dtype), active=jnp.array([True]))
        act = jnp.zeros((1, p.action_size), dtype).at[0, 1::4].set(0.3)
    state = physics.init_state(p, base)
    steps = int(round(t_end / p.control_dt))
    _, (_, m) = _run(p, state, act, obst, _big_ws(dtype, 0.01), steps)
    tail = int(round(1.0 / p.control_dt))
    speed = float(np.max(np.asarray(m.c2_max_speed)[-tail:]))
    gap = np.asarray(m.min_arm_gap if kind == "pair" else m.min_obstacle_gap)
    min_gap = float(np.min(gap))
    return dict(error=speed, bound=3e-3 if kind == "pair" else 5e-4, kind=kind, min_gap_over_r=min_gap / p.radius,
                pass_gap=min_gap > -0.05 * p.radius,
                final_contact_force_N=float(np.asarray(m.max_contact_force)[-1]))


def action_reaction(n_arms: int = 6, seed: int = 0) -> dict:
    """Random crossing arms (bases 3 cm apart, random bends) and random node velocities: one
    velocity-level contact solve (arm-arm only). The arms' total momentum change must vanish:
    error = |sum_i m_i dv_i| / sum_c |impulse_c| (float32 rounding: 0.5-13e-9 over seeds 0-2), bound 3e-8."""
    p = physics.RodParams(n_arms=n_arms)
    rng = np.random.default_rng(seed)
    pos = np.stack([0.03 * np.arange(n_arms), rng.normal(0, 0.01, n_arms), np.zeros(n_arms)], -1)
    base = physics.hanging_bases(jnp.asarray(pos, jnp.float32))
    rest = physics.action_to_command(p, jnp.asarray(rng.uniform(-1, 1, (n_arms, p.action_size)), jnp.float32))
    x, _ = pstate.straight_arms(p, base, pstate.neutral_rest(p, n_arms, jnp.float32))
    x = x + jnp.asarray(rng.normal(0, 0.01, x.shape), jnp.float32).at[:, 0].set(0.0)
    v = jnp.asarray(rng.normal(0, 0.2, x.shape), jnp.float32).at[:, 0].set(0.0)
    del rest
    mat = rod.material(p)

    @jax.jit  # one program (op by op, the broadphase, narrowphase and solve took 14 s of compiles)
    def collide(x, v):
        pairs, ok, overflow = contact.arm_pairs(p, x)
        obst = physics.Obstacles.empty(1)
        opairs, ook, _ = contact.obstacle_pairs(p, x, obst)
        cs = contact.narrowphase(p, x, pairs, ok, opairs, ook, obst)
        inv_mass = jnp.broadcast_to(1.0 / mat.mass, (p.n_arms, p.n_nodes)).at[:, 0].set(0.0)
        v2, ln, lt = contact.solve(p, cs, x, v, inv_mass, p.dt, _big_ws(jnp.float32), p.contact_iterations)
        return cs, v2, ln, lt, overflow

    cs, v2, ln, lt, overflow = collide(x, v)
    # clamped nodes do not move; the clamp takes their share, so count impulses, not momenta
    P = np.asarray(ln)[:, None] * np.asarray(cs.n) + np.asarray(lt)
    w = np.asarray(jnp.where(cs.active[:, None], cs.w, 0.0))
    total = np.sum(w.sum(-1)[:, None] * P, 0)
    scale = float(np.sum(np.linalg.norm(P, axis=-1)))
    dp = np.asarray((v2 - v) * mat.mass[None, :, None])[:, 1:].sum((0, 1))
    return dict(error=float(np.linalg.norm(total) / max(scale, 1e-30)), bound=3e-8,
                active_contacts=int(np.sum(np.asarray(cs.active) & (np.asarray(ln) > 0))),
                impulse_sum_N_s=scale, momentum_change_free_nodes=dp.tolist(), overflow=int(overflow))


def friction(ratio: float = 0.5, settle: float = 2.0, dtype=jnp.float32) -> dict:
    """A horizontal arm (E = 1e6) sags onto a sphere (r = 10 cm) whose contact normal is tilted
    sideways by alpha with tan(alpha) = ``ratio`` x mu, so gravity pulls the arm down the slope with
    a tangential / normal force ratio of about tan(alpha) (the arm's sideways elasticity is unloaded
    at first). Error: displacement of the material point of the arm in contact (segment and
    position along it fixed after ``settle`` s) over the following 2 s [m]. With ratio < 1 it must
    stick (bound 1 mm); with ratio > 1 it slides (``pass_slides``: more than 1 cm)."""
    p = physics.RodParams(n_arms=1)
    alpha = float(np.arctan(ratio * p.friction))
    R = 0.1
    xc = 0.2
    d = R + p.radius
    centre = np.array([xc, d * np.sin(alpha), -d * np.cos(alpha) - 0.002])
    obst = physics.Obstacles(center=jnp.asarray(centre[None], dtype), radius=jnp.array([R], dtype),
                             active=jnp.array([True]))
    state = physics.init_state(p, _batched(_horizontal_base(dtype)))
    steps = int(round((settle + 2.0) / p.control_dt))
    act = jnp.zeros((1, p.action_size), dtype)
    _, (xs, m) = _run(p, state, act, obst, _big_ws(dtype), steps)
    xs = np.asarray(xs, np.float64)[:, 0]
    i1 = int(round(settle / p.control_dt)) - 1

    def material_point(x, k, t):
        return x[k] + t * (x[k + 1] - x[k])

    a0, a1 = xs[i1, :-1], xs[i1, 1:]
    tt = np.clip(np.sum((centre - a0) * (a1 - a0), -1) / np.sum((a1 - a0) ** 2, -1), 0.0, 1.0)
    cp = a0 + tt[:, None] * (a1 - a0)
    k = int(np.argmin(np.linalg.norm(cp - centre, axis=-1)))
    slip = float(np.linalg.norm(material_point(xs[-1], k, tt[k]) - material_point(xs[i1], k, tt[k])))
    out = dict(ratio=ratio, tan_alpha=float(np.tan(alpha)), mu=p.friction, slip_m=slip, contact_segment=k,
               contact_force_N=float(np.asarray(m.max_contact_force)[-1]),
               min_gap_over_r=float(np.min(np.asarray(m.min_obstacle_gap))) / p.radius)
    if ratio < 1.0:
        return dict(error=slip, bound=1e-3, **out)
    return dict(error=max(0.0, 0.01 - slip), bound=0.0, pass_slides=slip > 0.01, **out)  # shortfall below 1 cm


def _held_random_run(p, n_arms, spacing, steps, hold, seed, obst=None, dtype=jnp.float32):
    """Arms on a line ``spacing`` apart under uniform random actions held ``hold`` control steps;
    returns node positions (steps, N, M, 3) and the metrics."""
    pos = np.stack([spacing * (np.arange(n_arms) - (n_arms - 1) / 2), np.zeros(n_arms), np.zeros(n_arms)], -1)
    base = physics.hanging_bases(jnp.asarray(pos, dtype))
    state = physics.init_state(p, base)
    obst = physics.Obstacles.empty(1, dtype) if obst is None else obst
    ws = _big_ws(dtype, 0.01)

    @jax.jit
    def go(key):
        def body(s, i):
            a = jax.random.uniform(jax.random.fold_in(key, i // hold), (n_arms, p.action_size), dtype, -1.0, 1.0)
            s, m = physics.step(p, s, a, obst, ws)
            return s, (s.x, m)

        return jax.lax.scan(body, state, jnp.arange(steps))[1]

    return go(jax.random.PRNGKey(seed))


def _fine(p: physics.RodParams) -> physics.RodParams:
    """The fine reference of ``p``: every element split in four (the section boundaries stay
    where they are), 4x the substeps."""
    return dataclasses.replace(p, n_nodes=4 * p.n_elems + 1, substeps=4 * p.n_substeps)


def trajectories(n_arms: int = 4, t_end: float = 3.0, hold_s: float = 1.0, seeds=(0, 1), dtype=jnp.float32) -> dict:
    """Contact-free arms (1 m apart) under held random commands for ``t_end`` s: node positions of
    the default model against the fine reference (41 nodes, 4x finer time step) at the same arc
    positions (every 4th fine node). Error: largest distance over nodes, arms, steps and seeds / L."""
    p = physics.RodParams(n_arms=n_arms)
    q = _fine(p)
    steps = int(round(t_end / p.control_dt))
    hold = int(round(hold_s / p.control_dt))
    worst, per_seed = 0.0, []
    for seed in seeds:
        xa, _ = _held_random_run(p, n_arms, 1.0, steps, hold, seed, dtype=dtype)
        xb, _ = _held_random_run(q, n_arms, 1.0, steps, hold, seed, dtype=dtype)
        stride = (q.n_nodes - 1) // (p.n_nodes - 1)
        d = np.linalg.norm(np.asarray(xa) - np.asarray(xb)[:, :, ::stride], axis=-1)
        per_seed.append(float(d.max() / p.length))
        worst = max(worst, per_seed[-1])
    return dict(error=worst, bound=0.005, per_seed_over_L=per_seed, fine_nodes=q.n_nodes, fine_substeps=q.n_substeps)


def contact_statistics(n_arms: int = 4, t_end: float = 3.0, hold_s: float = 1.0, seeds=(0, 1, 2, 3),
                       dtype=jnp.float32) -> dict:
    """Arms 6 cm apart (they touch) under held random commands: mean tip speed [m/s], contact count
    (control steps with a contact force, summed) and smallest surface gap [m] over ``seeds``, default
    model vs the fine reference. Error: largest relative difference of the three, bound 0.1."""
    p = physics.RodParams(n_arms=n_arms)
    q = _fine(p)
    steps = int(round(t_end / p.control_dt))
    hold = int(round(hold_s / p.control_dt))
    stats = {}
    for name, r in (("default", p), ("fine", q)):
        tip_speed, count, gap = [], 0, np.inf
        for seed in seeds:
            x, m = _held_random_run(r, n_arms, 0.06, steps, hold, seed, dtype=dtype)
            tips = np.asarray(x)[:, :, -1]
            tip_speed.append(np.mean(np.linalg.norm(np.diff(tips, axis=0), axis=-1)) / r.control_dt)
            count += int(np.sum(np.asarray(m.max_contact_force) > 0))
            gap = min(gap, float(np.min(np.asarray(m.min_arm_gap))))
        stats[name] = dict(mean_tip_speed=float(np.mean(tip_speed)), contact_steps=count, min_gap=gap)
    d, f = stats["default"], stats["fine"]
    rel = {k: abs(d[k] - f[k]) / max(abs(f[k]), 1e-12) for k in ("mean_tip_speed", "contact_steps")}
    rel["min_gap_over_r"] = abs(d["min_gap"] - f["min_gap"]) / p.radius
    return dict(error=max(rel.values()), bound=0.1, relative=rel, **stats)


def gauss_linking(x, y) -> float:
    """Open-chain Gauss linking number of polylines x (n, 3), y (m, 3), exact per segment pair in
    float64 (tamarl_jax.topology.linking_number)."""
    with jax.enable_x64(True):
        return float(linking_number(jnp.asarray(x, jnp.float64), jnp.asarray(y, jnp.float64)))


def arm_collision(n_nodes: int = 10, steps: int = 100, contact: bool = True, dtype=jnp.float32) -> dict:
    """Arm A (base at the origin) curls towards +x (half curvature command) while arm B (base at
    (0.08, 0.2, 0)) sweeps towards -y at full curvature command, so that without contact B's centre
    line passes through A's. Smallest surface gap over all contact evaluations relative to the
    radius (must stay above -0.03; measured -0.011) and the largest jump of the open linking number between
    consecutive control steps (must stay below 0.5). ``contact=False`` is the control run without
    contact forces (strand passage: gap near -2 r, linking jump near 1)."""
    p = physics.RodParams(n_arms=2, n_nodes=n_nodes, contact=contact)
    base = physics.hanging_bases(jnp.array([[0.0, 0.0, 0.0], [0.08, 0.2, 0.0]], dtype))
    state = physics.init_state(p, base)
    act = jnp.zeros((2, p.action_size), dtype).at[0, 1::4].set(0.5).at[1, 0::4].set(-1.0)
    obst = physics.Obstacles.empty(1, dtype)
    ws = physics.Workspace(lo=jnp.full((3,), -2.0, dtype), hi=jnp.array([2.0, 2.0, 0.01], dtype))
    _, (xs, m) = _run(p, state, act, obst, ws, steps)
    xs = np.asarray(xs, np.float64)
    lk = np.array([gauss_linking(xs[t, 0], xs[t, 1]) for t in range(steps)])
    lk = np.concatenate([[0.0], lk])
    jump = float(np.max(np.abs(np.diff(lk))))
    if contact:
        gap = float(np.min(np.asarray(m.min_arm_gap)))
    else:  # no contact points are formed: measure the surface gap from the node positions
        gap = float(min(_segment_gap(xs[t, 0], xs[t, 1]) for t in range(steps))) - 2 * p.radius
    return dict(error=-gap / p.radius, bound=0.03, min_gap_over_r=gap / p.radius, max_lk_jump=jump,
                lk_bound=0.5, final_lk=float(lk[-1]),
                command_limited_arm_substeps=int(np.sum(np.asarray(m.c2_command_limited))),
                guard_node_substeps=int(np.sum(np.asarray(m.c2_limited_count))),
                max_speed=float(np.max(np.asarray(m.c2_max_speed))), pass_lk=jump < 0.5)


def _segment_gap(a, b) -> float:
    """Smallest distance [m] between the centre lines of polylines a (n, 3) and b (m, 3)."""
    p0, p1 = a[:-1, None], a[1:, None]
    q0, q1 = b[None, :-1], b[None, 1:]
    s, t = contact.segment_closest(jnp.asarray(p0), jnp.asarray(p1), jnp.asarray(q0), jnp.asarray(q1))
    s, t = np.asarray(s)[..., None], np.asarray(t)[..., None]
    return float(np.min(np.linalg.norm(p0 + s * (p1 - p0) - q0 - t * (q1 - q0), axis=-1)))


def sphere_collision(n_nodes: int = 10, steps: int = 40, dtype=jnp.float32) -> dict:
    """A hanging arm bent at full curvature command into a sphere (r = 0.05 m) placed on its path:
    smallest surface gap over substeps relative to the arm radius (must stay above -0.015;
    measured -0.0039)."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes)
    base = physics.hanging_bases(jnp.zeros((1, 3), dtype))
    state = physics.init_state(p, base)
    act = jnp.zeros((1, p.action_size), dtype).at[0, 0::4].set(1.0)
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.12, -0.40]], dtype), radius=jnp.array([0.05], dtype),
                             active=jnp.array([True]))
    ws = physics.Workspace(lo=jnp.full((3,), -2.0, dtype), hi=jnp.array([2.0, 2.0, 0.01], dtype))
    _, (xs, m) = _run(p, state, act, obst, ws, steps)
    gap = float(np.min(np.asarray(m.min_obstacle_gap)))
    return dict(error=-gap / p.radius, bound=0.015, min_gap_over_r=gap / p.radius,
                max_contact_force_N=float(np.max(np.asarray(m.max_contact_force))),
                c1_violation_steps=int(np.sum(np.asarray(m.c1_obstacle_violations) > 0)))


def random_arms(n_arms: int = 10, n_nodes: int = 10, steps: int = 100, seed: int = 0, hold: int = 20,
                dtype=jnp.float32) -> dict:
    """n_arms arms in the default workspace with three spheres under uniform random actions, each
    held for ``hold`` control steps: no NaN / blow-up (error = number of flagged steps, bound 0),
    and the constraint metrics summed (max / min for extrema); repeated with the same seed the
    trajectory is bit-identical."""
    p = physics.RodParams(n_arms=n_arms, n_nodes=n_nodes)
    ws = physics.default_workspace(p, dtype)
    state = physics.init_state(p, physics.default_bases(p, ws))
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.2, -0.35], [-0.3, -0.2, -0.3], [0.3, 0.2, -0.45]], dtype),
                             radius=jnp.array([0.05, 0.05, 0.05], dtype), active=jnp.array([True, True, True]))

    @jax.jit
    def run(key):
        def body(s, i):
            k = jax.random.fold_in(key, i // hold)
            a = jax.random.uniform(k, (n_arms, p.action_size), dtype, -1.0, 1.0)
            s, m = physics.step(p, s, a, obst, ws)
            return s, m

        return jax.lax.scan(body, state, jnp.arange(steps))

    s1, m1 = run(jax.random.PRNGKey(seed))
    s2, m2 = run(jax.random.PRNGKey(seed))
    same = bool(np.array_equal(np.asarray(s1.x), np.asarray(s2.x)))
    bad = int(np.sum(np.asarray(m1.blowup)))
    guard = float(np.sum(np.asarray(m1.c2_limited_count))) / (steps * p.n_substeps * n_arms * (p.n_nodes - 1))
    summary = {k: float(np.max(np.asarray(v))) if ("max" in k or "min" in k) else float(np.sum(np.asarray(v)))
               for k, v in dataclasses.asdict(m1).items() if k not in ("nan", "blowup")}
    summary["min_arm_gap"] = float(np.min(np.asarray(m1.min_arm_gap)))
    summary["min_obstacle_gap"] = float(np.min(np.asarray(m1.min_obstacle_gap)))
    return dict(error=bad, bound=0, deterministic=same, pass_det=same, guard_fraction=guard,
                pass_guard=guard < 0.01, metrics=summary)


def pyelastica(n_nodes: int = 10, t_end: float = 3.0, stub: float = 0.25, dtype=jnp.float32) -> dict:
    """Same hanging arm in PyElastica: static shape under gravity alone and under a held curvature
    command (sections 0.5 and 1.0 x kappa_max): largest node distance / L (bound 0.01; measured
    0.21 % at the default t_end, 0.28 % at 1.5 s), with the
    wall-clock of both sides. Skipped (None) when pyelastica is not importable."""
    if not reference.available():
        return dict(error=None, bound=0.01, skipped="pyelastica not importable")
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, damping=8.0, rot_damping=8.0)
    base = _hanging_base(dtype)
    out = {}
    worst = 0.0
    for name, a in [("gravity", 0.0), ("curvature_half", 0.5), ("curvature_full", 1.0)]:
        cmd = jnp.zeros(p.action_size, dtype).at[0::4].set(a).at[1::4].set(0.3 * a)
        t0 = time.perf_counter()
        x = np.asarray(physics.static_shape(p, cmd, base), np.float64)
        ours_s = time.perf_counter() - t0
        khat = np.asarray(physics.rest_geometry(p, physics.action_to_command(p, cmd[None]))[2][0], np.float64)
        r = reference.pyelastica_static(p, khat, np.asarray(base.position), np.asarray(base.rotation), stub=stub,
                                        t_end=t_end)
        err = float(np.max(np.linalg.norm(x - r["x"], axis=-1)) / p.length)
        tip = float(np.linalg.norm(x[-1] - r["x"][-1]) / p.length)
        worst = max(worst, err)
        out[name] = dict(max_node_err_over_L=err, tip_err_over_L=tip, pyelastica_wall_s=r["wall_s"],
                         pyelastica_steps=r["steps"], ours_static_wall_s=ours_s)
    return dict(error=worst, bound=0.01, **out)


def command_lag(n_commands: int = 8, hold_s: float = 4.0, seed: int = 0, dtype=jnp.float32) -> dict:
    """How far one hanging arm lags its commanded equilibrium: uniform random commands held
    ``hold_s`` each; the tip's distance to the static shape of the held command
    (:func:`static_shape`) at 0.5, 1, 2 and 4 s after each change, median and largest over the
    commands, / L. Informational (no bound): the rate limit sets how fast the arm may follow."""
    p = physics.RodParams(n_arms=1)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, (n_commands, p.action_size)).astype(np.float32)
    hold = int(round(hold_s / p.control_dt))
    state = physics.init_state(p, physics.hanging_bases(jnp.zeros((1, 3), dtype)))
    obst = physics.Obstacles.empty(1, dtype)
    ws = _big_ws(dtype, 0.01)

    @jax.jit
    def go(state, a):
        def body(s, _):
            s, m = physics.step(p, s, a[None], obst, ws)
            return s, s.x[0, -1]

        return jax.lax.scan(body, state, None, length=hold)

    marks = {t: int(round(t / p.control_dt)) - 1 for t in (0.5, 1.0, 2.0, hold_s)}
    dist = {k: [] for k in marks}
    base = _hanging_base(dtype)
    for a in acts:
        state, tips = go(state, jnp.asarray(a, dtype))
        eq = np.asarray(physics.static_shape(p, jnp.asarray(a, dtype), base))[-1]
        for k, i in marks.items():
            dist[k].append(float(np.linalg.norm(np.asarray(tips[i]) - eq)) / p.length)
    table = {f"{k:g}s": dict(median=float(np.median(v)), max=float(np.max(v))) for k, v in dist.items()}
    return dict(error=None, bound=None, info=True, tip_lag_over_L=table)


CASES = {
    "cantilever_large": cantilever_large, "cantilever": cantilever, "refinement": refinement, "arc": arc,
    "twist": twist, "energy_decay": energy_decay, "energy_conservation": lambda dtype=None: energy_conservation(),
    "energy_conservation_reference_loads": lambda dtype=jnp.float64: energy_conservation(forces="pyelastica"),
    "force_check": lambda dtype=None: force_check(), "resting_contact_pair": lambda dtype=jnp.float32: resting_contact(
        "pair", dtype=dtype), "resting_contact_sphere": lambda dtype=jnp.float32: resting_contact("sphere", dtype=dtype),
    "action_reaction": lambda dtype=None: action_reaction(), "friction_stick": lambda dtype=jnp.float32: friction(
        0.5, dtype=dtype), "friction_slide": lambda dtype=jnp.float32: friction(2.0, dtype=dtype),
    "arm_collision": arm_collision, "arm_collision_no_contact": lambda dtype=jnp.float32: arm_collision(
        contact=False, dtype=dtype), "sphere_collision": sphere_collision, "random_arms": random_arms,
    "trajectories": trajectories, "contact_statistics": contact_statistics, "command_lag": command_lag,
    "pyelastica": pyelastica,
}
CONTROLS = {"energy_conservation_reference_loads", "arm_collision_no_contact"}  # must fail: they show the test bites


def _passed(r: dict) -> bool:
    if r.get("error") is None:
        return False
    ok = r["error"] <= r["bound"]
    for k, v in r.items():
        if k.startswith("pass_"):
            ok = ok and bool(v)
    return bool(ok)


def _finite(o):
    """Replace non-finite floats (e.g. an infinite gap when nothing was near) by None for strict JSON."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)) and not np.isfinite(o):
        return None
    return o


def summary(res: dict) -> str:
    """One line per case: PASS / FAIL (controls: SHOWN when they fail as they must), error, bound."""
    lines = [f"{'case':38s} {'result':9s} {'error':>12s} {'bound':>10s}  seconds"]
    for name, r in res.items():
        if name.startswith("_"):
            continue
        status = _status(name, r)
        err = r.get("error")
        err_s = "-" if err is None else f"{err:.4g}"
        bound = r.get("bound")
        bound_s = "-" if bound is None else f"{bound:.3g}"
        lines.append(f"{name:38s} {status:9s} {err_s:>12s} {bound_s:>10s}  {r['wall_s']:.1f}")
    return "\n".join(lines)


def _status(name: str, r: dict) -> str:
    if name in CONTROLS:
        return "SHOWN" if r.get("pass") is False else "NOT SHOWN"
    if r.get("info"):
        return "INFO"
    return {True: "PASS", False: "FAIL", None: "SKIP"}[r.get("pass")]


def figure(res: dict, path: str) -> str:
    """Bar chart of every case's measured error divided by its bound (log scale; 1 = the bound):
    green passed, red failed, grey the controls that must fail and cases without a bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in res if not n.startswith("_") and res[n].get("error") is not None and res[n].get("bound")]
    ratio = [max(float(res[n]["error"]) / float(res[n]["bound"]), 1e-6) for n in names]
    colour = {"PASS": "tab:green", "FAIL": "tab:red"}
    fig, ax = plt.subplots(figsize=(7.5, 0.32 * len(names) + 1.4), dpi=100)
    ax.barh(range(len(names)), ratio, color=[colour.get(_status(n, res[n]), "tab:grey") for n in names])
    ax.axvline(1.0, color="k", lw=1)
    ax.set_xscale("log")
    ax.set_yticks(range(len(names)), [f"{n} ({_status(n, res[n])})" for n in names], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("measured error / bound (pass: < 1; the controls must exceed 1)")
    ax.set_title(f"rod model validation, {res.get('_meta', {}).get('dtype', '')}", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated cases (default all: {','.join(CASES)})")
    ap.add_argument("--x64", action="store_true", help="run in float64")
    ap.add_argument("--out", default="validation", help="folder for validation.json and validation.png (default validation/)")
    args = ap.parse_args(argv)
    unknown = [c for c in args.cases.split(",") if c not in CASES]
    if unknown:
        ap.error(f"--cases: unknown case(s) {unknown}; known: {', '.join(CASES)}")
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if args.x64 else jnp.float32
    res = {}
    for name in args.cases.split(","):
        t0 = time.perf_counter()
        r = CASES[name](dtype=dtype)
        r["wall_s"] = time.perf_counter() - t0
        r["pass"] = _passed(r) if r.get("error") is not None else None
        res[name] = r
        print(f"{name}: {_status(name, r)} ({r['wall_s']:.1f} s)", flush=True)
    res["_meta"] = dict(jax=jax.__version__, devices=[str(d) for d in jax.devices()], dtype=str(jnp.dtype(dtype)))
    print(summary(res))
    os.makedirs(args.out, exist_ok=True)
    js = os.path.join(args.out, "validation.json")
    with open(js, "w") as f:
        json.dump(_finite(res), f, indent=1, default=float)
    print(f"wrote {js} and {figure(res, os.path.join(args.out, 'validation.png'))}")
    return 0 if all(_status(n, r) in ("PASS", "SHOWN", "INFO") for n, r in res.items() if not n.startswith("_")) else 1


if __name__ == "__main__":
    sys.exit(main())
