"""Benchmark of the rod physics: environment control steps per second for the simple (4 arms),
medium (6) and complex (10) scenarios over batch sizes, with compile time; the reference model
(``RodParams.reference()``: the earlier explicit 21-node model) timed in the same process on the
same layouts, printed as a ratio; and PyElastica simulating the same arms for the same simulated
time as the external peer (simulated seconds per wall second, ratio).

Plain JAX (imports only jax, numpy and tamarl_jax.physics); PyElastica is optional.

    python bench/physics.py --scenarios simple,medium,complex --batch-sizes 4096,16384,1024,64,1 \
        --steps 10 --no-peer --budget-s 170 --out bench_physics.json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from tamarl_jax import physics  # noqa: E402
from tamarl_jax.physics import reference  # noqa: E402

SCENARIOS = {"simple": (4, 4), "medium": (6, 8), "complex": (10, 12)}  # (arms, spheres)


def layout(p: physics.RodParams, n_obst: int, seed: int = 0):
    """Workspace, hanging bases and ``n_obst`` spheres (r 4-6 cm) placed at least 3 cm (surface)
    away from every arm's initial vertical line, seeded."""
    ws = physics.default_workspace(p)
    bases = physics.default_bases(p, ws)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(ws.lo), np.asarray(ws.hi)
    b = np.asarray(bases.position)[:, :2]
    cs, rs = [], []
    while len(cs) < n_obst:
        r = rng.uniform(0.04, 0.06)
        c = rng.uniform(lo + r, hi - r)
        c[2] = rng.uniform(-p.length, -0.15)
        if np.min(np.linalg.norm(b - c[:2], axis=1)) > r + p.radius + 0.03:
            cs.append(c)
            rs.append(r)
    obst = physics.Obstacles(center=jnp.asarray(np.array(cs), jnp.float32), radius=jnp.asarray(rs, jnp.float32),
                             active=jnp.ones((n_obst,), bool))
    return ws, bases, obst


def bench_jax(p, ws, bases, obst, batch: int, steps: int, seed: int = 0, repeats: int = 3):
    """Compile time [s] and wall time [s] (median of ``repeats`` calls) of ``steps`` control steps
    of ``batch`` environments under uniform random actions (resampled every step on device), and
    the metrics of the last call summed."""
    s0 = physics.init_state(p, bases)
    tile = lambda t: jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), t)
    S, O, W = tile(s0), tile(obst), tile(ws)
    vstep = jax.vmap(lambda s, a, o, w: physics.step(p, s, a, o, w))

    @jax.jit
    def run(S, key):
        def body(c, k):
            a = jax.random.uniform(k, (batch, p.n_arms, p.action_size), minval=-1.0, maxval=1.0)
            c, m = vstep(c, a, O, W)
            return c, (jnp.sum(m.blowup), jnp.sum(m.contact_overflow), jnp.min(m.min_arm_gap))
        return jax.lax.scan(body, S, jax.random.split(key, steps))

    t0 = time.perf_counter()
    compiled = run.lower(S, jax.random.PRNGKey(seed)).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(S, jax.random.PRNGKey(seed))  # warm-up
    jax.block_until_ready(out)
    walls = []
    state = out[0]
    for r in range(repeats):  # the median of ``repeats`` timed calls, each continuing the rollout
        t0 = time.perf_counter()
        state, (blow, over, gap) = compiled(state, jax.random.PRNGKey(seed + 1 + r))
        jax.block_until_ready(state.x)
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    return dict(compile_s=compile_s, wall_s=wall, env_steps_per_s=batch * steps / wall,
                sim_s_per_wall_s=batch * steps * p.control_dt / wall, blowups=int(np.sum(blow)),
                contact_overflow=int(np.sum(over)), min_arm_gap=float(np.min(gap)))


def bench_peer(p, n_arms: int, sim_time: float):
    """PyElastica (PositionVerlet, OneEndFixedBC, gravity, uniform analytical damping, rest curvature
    of a random held command per arm; no contact) simulating ``n_arms`` arms for ``sim_time`` s at
    the stable substep of the same discretisation with physical rotational inertia."""
    import elastica as ea

    q = physics.RodParams(n_arms=1, n_nodes=p.n_nodes, rot_inertia_scale=1.0, contact_stiffness=0.0)
    dt = q.stable_dt()

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    sim = Sim()
    rng = np.random.default_rng(0)
    rods = []
    for j in range(n_arms):
        start = np.array([0.3 * j, 0.0, 0.0])
        rod = ea.CosseratRod.straight_rod(p.n_elems, start, np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]),
                                          p.length, p.radius, p.density, youngs_modulus=p.youngs_modulus,
                                          shear_modulus=p.G)
        sim.append(rod)
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
        sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, 0.0, -p.gravity]))
        sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=p.damping, time_step=dt)
        rods.append(rod)
    sim.finalize()
    for rod in rods:
        a = rng.uniform(-1, 1, size=p.action_size).astype(np.float32)
        kh = np.asarray(physics.rest_geometry(p, physics.action_to_command(p, jnp.asarray(a)[None]))[2][0])
        rod.rest_kappa[:] = kh[1:].T
    steps = int(round(sim_time / dt))
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # integrate() prints the final time
        ea.integrate(ea.PositionVerlet(), sim, sim_time, steps, progress_bar=False)
    wall = time.perf_counter() - t0
    finite = bool(all(np.all(np.isfinite(r.position_collection)) for r in rods))
    return dict(dt=dt, steps=steps, sim_s=sim_time, wall_s=wall, sim_s_per_wall_s=sim_time / wall, finite=finite)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default="simple,medium,complex")
    ap.add_argument("--batch-sizes", default="1,64,1024,4096,16384")
    ap.add_argument("--steps", type=int, default=10, help="timed control steps per configuration")
    ap.add_argument("--peer-time", type=float, default=1.0, help="simulated seconds for PyElastica")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--no-reference", action="store_true", help="skip the in-process reference model")
    ap.add_argument("--reference-steps", type=int, default=0,
                    help="timed control steps of the (slow) reference model; 0: steps / 4, at least 2")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per configuration (median reported)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--budget-s", type=float, default=0.0,
                    help="skip (and report) the remaining configurations once this many seconds have passed; 0: no limit")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    peer_ok = (not args.no_peer) and reference.available()
    meta = dict(jax=jax.__version__, backend=jax.default_backend(), devices=[str(d) for d in jax.devices()],
                device_kind=jax.devices()[0].device_kind, host=platform.processor() or platform.machine(),
                cpu_count=os.cpu_count(), steps=args.steps)
    print(json.dumps(meta))
    if not args.no_peer and not peer_ok:
        print("note: pyelastica (elastica) not importable: PyElastica peer skipped")
    results = dict(meta=meta, scenarios={})
    for name in args.scenarios.split(","):
        n_arms, n_obst = SCENARIOS[name]
        p = physics.RodParams(n_arms=n_arms)
        ws, bases, obst = layout(p, n_obst)
        info = dict(n_arms=n_arms, n_obstacles=n_obst, n_nodes=p.n_nodes, control_hz=p.control_hz,
                    substeps=p.n_substeps, dt=p.dt, contact_interval=p.n_contact_interval, runs={})
        print(f"# {name}: {n_arms} arms x {p.n_nodes} nodes, {n_obst} spheres, {p.control_hz:g} Hz, "
              f"{p.n_substeps} substeps (dt {p.dt * 1e3:.3f} ms), contact every {p.n_contact_interval}")
        for b in [int(x) for x in args.batch_sizes.split(",")]:
            if args.budget_s and time.perf_counter() - t_start > args.budget_s:
                print(f"{name:8s} batch {b:6d}: skipped (time budget {args.budget_s:g} s spent)", flush=True)
                info["runs"][b] = dict(skipped="time budget")
                continue
            r = bench_jax(p, ws, bases, obst, b, args.steps, repeats=args.repeats)
            info["runs"][b] = r
            line = (f"{name:8s} batch {b:6d}: {r['env_steps_per_s']:12.1f} env steps/s  "
                    f"compile {r['compile_s']:6.1f} s  sim {r['sim_s_per_wall_s']:10.2f} s/s  "
                    f"blowups {r['blowups']} overflow {r['contact_overflow']}")
            if not args.no_reference:
                ref = physics.RodParams.reference(n_arms=n_arms)
                rr = bench_jax(ref, ws, physics.default_bases(ref, ws), obst, b,
                               args.reference_steps or max(2, args.steps // 4), repeats=args.repeats)
                r["reference"] = rr
                r["ratio_vs_reference"] = r["env_steps_per_s"] / rr["env_steps_per_s"]
                line += f"  | reference {rr['env_steps_per_s']:9.1f} env steps/s, ratio {r['ratio_vs_reference']:5.1f}x"
            print(line, flush=True)
        if peer_ok:
            pe = bench_peer(p, n_arms, args.peer_time)
            done = [r for r in info["runs"].values() if "sim_s_per_wall_s" in r]
            best = max(done, key=lambda r: r["sim_s_per_wall_s"]) if done else dict(sim_s_per_wall_s=float("nan"))
            one = info["runs"].get(1) if "sim_s_per_wall_s" in info["runs"].get(1, {}) else None
            pe["ratio_best_batch"] = best["sim_s_per_wall_s"] / pe["sim_s_per_wall_s"]
            if one is not None:
                pe["ratio_batch1"] = one["sim_s_per_wall_s"] / pe["sim_s_per_wall_s"]
            info["pyelastica"] = pe
            print(f"{name:8s} PyElastica: {pe['sim_s_per_wall_s']:.3f} sim s / wall s (dt {pe['dt'] * 1e3:.3f} ms, "
                  f"{pe['steps']} steps, no contact); ratio ours/PyElastica: best batch "
                  f"{pe['ratio_best_batch']:.1f}x" + (f", batch 1 {pe['ratio_batch1']:.2f}x" if one else ""),
                  flush=True)
        results["scenarios"][name] = info
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
