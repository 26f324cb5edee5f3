"""Validation cases of the rod model against independent truth; ``python -m
tamarl_jax.physics.validate`` runs them at full size and prints one JSON object
{case: {"error": ..., "bound": ..., "pass": ...}}. The tests run the same cases at small size."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics
from tamarl_jax.topology import linking_number
from tamarl_jax.physics import reference


def _horizontal_base(dtype):
    R = jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype)
    return physics.BasePose(position=jnp.zeros((3,), dtype), rotation=R)


def _hanging_base(dtype):
    return physics.BasePose(position=jnp.zeros((3,), dtype), rotation=jnp.diag(jnp.array([1.0, -1.0, -1.0], dtype)))


def cantilever(n_nodes: int = 21, dtype=jnp.float32) -> dict:
    """Horizontal cantilever under its own weight (E = 5e7 Pa, tip deflection ~3 % of L): static tip
    deflection vs the Euler-Bernoulli value w L^4 / (8 E I). Error relative to that value."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes, youngs_modulus=5e7, damping=30.0, rot_damping=30.0)
    x, res = physics.static_shape(p, jnp.zeros(p.action_size, dtype), _horizontal_base(dtype), tol=1e-4,
                                  return_residual=True)
    delta = -float(x[-1, 2])
    exact = p.line_weight * p.length**4 / (8.0 * p.bending_stiffness)
    shear = p.line_weight * p.length**2 / (2.0 * (27.0 / 28.0) * p.G * p.area)
    return dict(error=abs(delta / exact - 1.0), bound=0.03, tip_deflection_m=delta, euler_bernoulli_m=exact,
                timoshenko_m=exact + shear, residual_speed=float(res))


def arc(n_nodes: int = 21, a: float = 0.5, dtype=jnp.float32) -> dict:
    """Gravity off, constant curvature command kappa = a kappa_max on all sections: node positions
    vs the exact circular arc of that curvature tangent to the base (max distance / L), and the
    curvature of the circle through the last three... measured as the mean discrete curvature."""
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
    return dict(error=max(err, abs(k_fit / k - 1.0)), bound=0.03, position_error_over_L=err,
                curvature_fit=k_fit, curvature_cmd=k)


def twist(n_nodes: int = 21, a: float = 0.5, dtype=jnp.float32) -> dict:
    """Gravity off, twist command kappa_z = a tau_max: rotation angle of the last element's frame
    about the axis vs a tau_max (L - h / 2) (the frame sits at the element midpoint), relative."""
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
    return dict(error=abs(angle / exact - 1.0), bound=0.03, angle_rad=float(angle), expected_rad=exact,
                tip_offset_m=tip_dev)


def energy_decay(n_nodes: int = 21, steps: int = 120, dtype=jnp.float32) -> dict:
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
    return dict(error=max(inc, 0.0), bound=1e-3, final_speed=rest, final_speed_bound=1e-3,
                rest=bool(rest < 1e-3), energy_start=E[0], energy_end=E[-1], pass_rest=rest < 1e-3)


def refinement(sizes=(11, 21, 41), dtype=jnp.float32) -> dict:
    """Cantilever deflection and arc position errors at increasing node counts: errors must decrease
    (error: largest ratio err(finer) / err(coarser), bound 1)."""
    c = [cantilever(n, dtype)["tip_deflection_m"] for n in sizes]
    p = physics.RodParams(n_arms=1)
    exact_t = p.line_weight * p.length**4 / (8 * 5e7 * p.second_moment) + p.line_weight * p.length**2 / (
        2 * (27 / 28) * (5e7 / 3) * p.area)
    ec = [abs(d / exact_t - 1) for d in c]
    ea = [arc(n, 0.5, dtype)["position_error_over_L"] for n in sizes]
    ratios = [ec[i + 1] / ec[i] for i in range(len(sizes) - 1)] + [ea[i + 1] / ea[i] for i in range(len(sizes) - 1)]
    return dict(error=float(max(ratios)), bound=1.0, sizes=list(sizes), cantilever_err_vs_timoshenko=ec,
                arc_err=ea)


def gauss_linking(x, y) -> float:
    """Open-chain Gauss linking number of polylines x (n, 3), y (m, 3), exact per segment pair in
    float64 (tamarl_jax.topology.linking_number)."""
    with jax.enable_x64(True):
        return float(linking_number(jnp.asarray(x, jnp.float64), jnp.asarray(y, jnp.float64)))


def _run(p, state, act, obst, ws, steps):
    def body(s, _):
        s, m = physics.step(p, s, act, obst, ws)
        return s, (s.x, m)

    return jax.lax.scan(body, state, None, length=steps)


def arm_collision(n_nodes: int = 21, steps: int = 40, contact: bool = True, dtype=jnp.float32) -> dict:
    """Arm A (base at the origin) curls towards +x (half curvature command) while arm B (base at
    (0.08, 0.2, 0)) sweeps towards -y at full curvature command, so that without contact B's centre
    line passes through A's. Smallest surface gap over all contact evaluations relative to the
    radius (must stay above -0.05) and the largest jump of the open linking number between
    consecutive control steps (must stay below 0.5). ``contact=False`` is the control run without
    contact forces (strand passage: gap near -2 r, linking jump near 1)."""
    p = physics.RodParams(n_arms=2, n_nodes=n_nodes, contact_stiffness=2e4 if contact else 0.0,
                          friction=0.3 if contact else 0.0, contact_damping=5.0 if contact else 0.0)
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
    gap = float(np.min(np.asarray(m.min_arm_gap)))
    limited = int(np.sum(np.asarray(m.c2_limited_count)))
    return dict(error=-gap / p.radius, bound=0.05, min_gap_over_r=gap / p.radius, max_lk_jump=jump,
                lk_bound=0.5, final_lk=float(lk[-1]), speed_limited_node_substeps=limited,
                max_speed_before_limit=float(np.max(np.asarray(m.c2_max_speed))), pass_lk=jump < 0.5)


def sphere_collision(n_nodes: int = 21, steps: int = 40, dtype=jnp.float32) -> dict:
    """A hanging arm bent at full curvature command into a sphere (r = 0.05 m) placed on its path:
    smallest surface gap over substeps relative to the arm radius (must stay above -0.05)."""
    p = physics.RodParams(n_arms=1, n_nodes=n_nodes)
    base = physics.hanging_bases(jnp.zeros((1, 3), dtype))
    state = physics.init_state(p, base)
    act = jnp.zeros((1, p.action_size), dtype).at[0, 0::4].set(1.0)
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.12, -0.40]], dtype), radius=jnp.array([0.05], dtype),
                             active=jnp.array([True]))
    ws = physics.Workspace(lo=jnp.full((3,), -2.0, dtype), hi=jnp.array([2.0, 2.0, 0.01], dtype))
    _, (xs, m) = _run(p, state, act, obst, ws, steps)
    gap = float(np.min(np.asarray(m.min_obstacle_gap)))
    return dict(error=-gap / p.radius, bound=0.05, min_gap_over_r=gap / p.radius,
                max_contact_force_N=float(np.max(np.asarray(m.max_contact_force))),
                c1_violation_steps=int(np.sum(np.asarray(m.c1_obstacle_violations) > 0)))


def random_arms(n_arms: int = 10, n_nodes: int = 21, steps: int = 100, seed: int = 0, hold: int = 20,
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
    summary = {k: float(np.max(np.asarray(v))) if ("max" in k or "min" in k) else float(np.sum(np.asarray(v)))
               for k, v in dataclasses.asdict(m1).items() if k not in ("nan", "blowup")}
    summary["min_arm_gap"] = float(np.min(np.asarray(m1.min_arm_gap)))
    summary["min_obstacle_gap"] = float(np.min(np.asarray(m1.min_obstacle_gap)))
    return dict(error=bad, bound=0, deterministic=same, pass_det=same, metrics=summary)


def pyelastica(n_nodes: int = 21, t_end: float = 3.0, stub: float = 0.25, dtype=jnp.float32) -> dict:
    """Same hanging arm in PyElastica: static shape under gravity alone and under a held curvature
    command (sections 0.5 and 1.0 x kappa_max): largest node distance / L (bound 0.02), with the
    wall-clock of both sides. Skipped (None) when pyelastica is not importable."""
    if not reference.available():
        return dict(error=None, bound=0.02, skipped="pyelastica not importable")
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
    return dict(error=worst, bound=0.02, **out)


CASES = {
    "cantilever": cantilever, "arc": arc, "twist": twist, "energy_decay": energy_decay,
    "refinement": refinement, "arm_collision": arm_collision, "sphere_collision": sphere_collision,
    "random_arms": random_arms, "pyelastica": pyelastica,
}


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--x64", action="store_true", help="run in float64")
    args = ap.parse_args(argv)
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
    res["_meta"] = dict(jax=jax.__version__, devices=[str(d) for d in jax.devices()], dtype=str(jnp.dtype(dtype)))
    print(json.dumps(_finite(res), default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
