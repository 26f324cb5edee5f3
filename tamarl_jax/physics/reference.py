"""The same rod in PyElastica (optional dependency ``pyelastica``), for side-by-side validation.

PyElastica's OneEndFixedBC holds node 0 and the frame of element 0; our clamp holds node 0 and acts
on element 0 through a base Voronoi point of length h / 2. To model the same rod, the PyElastica rod
gets one extra clamped stub element of length ``stub`` x h in front of the base node (the stub's
frame is the clamp frame, the Voronoi point between stub and element 0 has length (1 + stub) h / 2),
which converges to our clamp as ``stub`` -> 0."""

from __future__ import annotations

import contextlib
import io
import time

import numpy as np

from tamarl_jax.physics.params import RodParams


def available() -> bool:
    try:
        import elastica  # noqa: F401
    except Exception:  # pragma: no cover - depends on the environment
        return False
    return True


def pyelastica_static(p: RodParams, kappa_hat, base_position, base_rotation, *, stub: float = 0.1,
                      t_end: float = 3.0, dt: float | None = None, damping: float | None = None):
    """Run PyElastica (PositionVerlet, GravityForces, OneEndFixedBC on the stub, AnalyticalLinearDamper)
    on one arm of ``p`` with rest curvature ``kappa_hat`` (E, 3) per Voronoi point (index 0: base
    point, our convention from :func:`rest_geometry`) for ``t_end`` seconds from the straight pose.
    Returns dict(x=(M, 3) node positions without the stub, wall_s, steps, dt, sim_s)."""
    import elastica as ea

    E = p.n_elems
    h = p.length / E
    R = np.asarray(base_rotation, np.float64)
    d3, d1 = R[:, 2], R[:, 0]
    base = np.asarray(base_position, np.float64)
    s = np.concatenate([[-stub * h], np.arange(E + 1) * h])
    pos = (base[:, None] + d3[:, None] * s[None, :])
    if dt is None:
        dt = 0.5 * min(stub, 1.0) * h / np.sqrt(p.youngs_modulus / p.density)
    nu = p.damping if damping is None else damping

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    sim = Sim()
    rod = ea.CosseratRod.straight_rod(
        E + 1, pos[:, 0], d3, d1, p.length + stub * h, p.radius, p.density,
        youngs_modulus=p.youngs_modulus, shear_modulus=p.G, position=pos,
    )
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    if p.gravity > 0:
        sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, 0.0, -p.gravity]))
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=nu, time_step=dt)
    sim.finalize()
    rod.rest_kappa[:] = np.asarray(kappa_hat, np.float64).T
    steps = int(round(t_end / dt))
    stepper = ea.PositionVerlet()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # integrate() prints the final time
        ea.integrate(stepper, sim, t_end, steps, progress_bar=False)
    wall = time.perf_counter() - t0
    x = rod.position_collection.T[1:].copy()

    return dict(x=x, wall_s=wall, steps=steps, dt=dt, sim_s=t_end)
