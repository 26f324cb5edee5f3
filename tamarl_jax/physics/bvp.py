"""Reference solution of the planar large-deflection cantilever under its own weight (numpy/scipy only).

A straight rod of rest length ``L`` [m] and circular cross-section of radius ``r`` [m] is clamped at
``s = 0`` with its axis along +x; gravity acts along -z, giving a line weight ``w = rho A g`` [N/m]
uniform per unit *rest* length ``s`` in [0, L]. The rod is a planar Reissner rod (extensible and
shearable) with the same linear constitutive law as the discrete Cosserat rod of this package:

* material-frame strains, with director ``d3 = (cos phi, sin phi)`` and ``d1 = (-sin phi, cos phi)``:
  axial strain ``eps_a = r'.d3 - 1``, shear strain ``gamma = r'.d1``, curvature ``kappa = phi'``;
* resultants ``n3 = EA eps_a``, ``n1 = kGA gamma`` (k = 27/28), ``Mb = EI phi'``; world force
  ``N = n3 d3 + n1 d1`` (force exerted by the part beyond ``s`` on the part before it).

Equilibrium along the rest arc length ``s``: ``N' + f = 0`` with ``f = (0, -w)`` and
``Mb' + (x' Nz - z' Nx) = 0``. Boundary conditions: ``x = z = phi = 0`` at ``s = 0`` (clamp),
``N = 0`` and ``Mb = 0`` at ``s = L`` (free end). The position derivative is obtained by inverting
the constitutive law: ``(x', z') = (1 + (N.d3)/EA) d3 + ((N.d1)/kGA) d1``.

With this sign convention the rod sags (``z < 0``): near the clamp ``Nz = -w (L - s)``, so
``Mb' = w (L - s) > 0``, ``Mb(L) = 0`` gives ``Mb < 0`` and the section angle decreases.

The six-state problem is solved with :func:`scipy.integrate.solve_bvp` in nondimensional form
(lengths / L, forces / (EI / L^2), moments / (EI / L)), which leaves three numbers: the load
parameter ``q = w L^3 / EI`` and the compliances ``EI / (EA L^2)`` and ``EI / (kGA L^2)``. Large
deflections are reached by continuation in the load (adaptive steps from ``q = 0``, each solve
seeded with the previous solution).

All inputs and outputs are SI (m, Pa, kg/m^3, m/s^2, N, N m, rad).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_bvp

SHEAR_CORRECTION = 27.0 / 28.0  # Timoshenko shear coefficient k, as in the discrete rod
_CONTINUATION_TOL = 1e-6  # solve_bvp tolerance of the intermediate continuation steps

__all__ = ["SHEAR_CORRECTION", "cantilever_bvp", "cantilever_bvp_from_params", "timoshenko_tip"]


def _section(length: float, radius: float, youngs_modulus: float, shear_modulus: float,
             density: float, gravity: float) -> tuple[float, float, float, float, float]:
    """(w [N/m], EI [N m^2], EA [N], kGA [N], A [m^2]) of the circular section."""
    for name, v in (("length", length), ("radius", radius), ("youngs_modulus", youngs_modulus),
                    ("shear_modulus", shear_modulus), ("density", density)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}={v!r} must be finite and > 0")
    if not math.isfinite(gravity) or gravity < 0:
        raise ValueError(f"gravity={gravity!r} must be finite and >= 0")
    area = math.pi * radius**2
    ei = youngs_modulus * math.pi * radius**4 / 4.0
    w = density * area * gravity
    return w, ei, youngs_modulus * area, SHEAR_CORRECTION * shear_modulus * area, area


def timoshenko_tip(length: float, radius: float, youngs_modulus: float, shear_modulus: float,
                   density: float, gravity: float = 9.81) -> float:
    """Linear (small-deflection) Timoshenko tip deflection of the self-weight cantilever [m].

    ``w L^4 / (8 EI) + w L^2 / (2 k G A)`` with ``w = rho A g`` [N/m], ``I = pi r^4 / 4``,
    ``A = pi r^2`` and ``k = 27/28``; positive means downward (-z).
    """
    w, ei, _, kga, _ = _section(length, radius, youngs_modulus, shear_modulus, density, gravity)
    return w * length**4 / (8.0 * ei) + w * length**2 / (2.0 * kga)


def _rhs_factory(a_ax: float, a_sh: float):
    """Nondimensional right-hand side and its analytic Jacobian for compliances a_ax, a_sh.

    State ``y = (x, z, phi, Nx, Nz, Mb)`` (lengths / L, forces / (EI/L^2), moment / (EI/L));
    ``q = w L^3 / EI``.
    """

    def _kin(y):
        phi, nx, nz = y[2], y[3], y[4]
        c, sn = np.cos(phi), np.sin(phi)
        n3 = nx * c + nz * sn          # axial force N.d3
        n1 = -nx * sn + nz * c         # shear force N.d1
        e = 1.0 + a_ax * n3            # 1 + eps_a
        g = a_sh * n1                  # gamma
        return c, sn, n3, n1, e, g, e * c - g * sn, e * sn + g * c

    def rhs(s, y, q):
        _, _, _, n3, n1, _, xp, zp = _kin(y)
        dy = np.zeros_like(y)
        dy[0] = xp
        dy[1] = zp
        dy[2] = y[5]                          # phi' = Mb / EI
        # dy[3] = 0                           # Nx' = -f_x = 0
        dy[4] = q                             # Nz' = -f_z = +w
        dy[5] = -(xp * y[4] - zp * y[3])      # Mb' = -(r' x N)
        return dy

    def jac(s, y, q):
        nx, nz = y[3], y[4]
        c, sn, n3, n1, e, g, xp, zp = _kin(y)
        xp_phi = a_ax * n1 * c - e * sn + a_sh * n3 * sn - g * c
        zp_phi = a_ax * n1 * sn + e * c - a_sh * n3 * c - g * sn
        xp_nx = a_ax * c * c + a_sh * sn * sn
        xp_nz = (a_ax - a_sh) * sn * c
        zp_nx = xp_nz
        zp_nz = a_ax * sn * sn + a_sh * c * c
        J = np.zeros((6, 6) + np.shape(y)[1:])
        J[0, 2], J[0, 3], J[0, 4] = xp_phi, xp_nx, xp_nz
        J[1, 2], J[1, 3], J[1, 4] = zp_phi, zp_nx, zp_nz
        J[2, 5] = 1.0
        J[5, 2] = -(xp_phi * nz - zp_phi * nx)
        J[5, 3] = -(xp_nx * nz - zp_nx * nx - zp)
        J[5, 4] = -(xp_nz * nz + xp - zp_nz * nx)
        return J

    return rhs, jac


def _bc(ya, yb):
    return np.array([ya[0], ya[1], ya[2], yb[3], yb[4], yb[5]])


_BC_JAC_A = np.zeros((6, 6))
_BC_JAC_A[0, 0] = _BC_JAC_A[1, 1] = _BC_JAC_A[2, 2] = 1.0
_BC_JAC_B = np.zeros((6, 6))
_BC_JAC_B[3, 3] = _BC_JAC_B[4, 4] = _BC_JAC_B[5, 5] = 1.0


def _bc_jac(ya, yb):
    return _BC_JAC_A, _BC_JAC_B


def cantilever_bvp(length: float, radius: float, youngs_modulus: float, shear_modulus: float,
                   density: float, gravity: float = 9.81, n_mesh: int = 200, tol: float = 1e-10,
                   axial_stiffness: float | None = None, shear_stiffness: float | None = None,
                   max_nodes: int = 100_000, max_steps: int = 400) -> dict:
    """Large-deflection equilibrium of the self-weight cantilever (planar Reissner rod).

    Parameters (SI): ``length`` L [m], ``radius`` r [m], ``youngs_modulus`` E [Pa],
    ``shear_modulus`` G [Pa], ``density`` rho [kg/m^3], ``gravity`` g [m/s^2]. ``axial_stiffness``
    EA [N] and ``shear_stiffness`` kGA [N] override ``E pi r^2`` and ``(27/28) G pi r^2``; pass
    ``math.inf`` for an inextensible / unshearable rod. ``n_mesh`` is the number of nodes of the
    initial mesh and of the returned uniform grid; ``tol`` is solve_bvp's relative residual
    tolerance (on the nondimensional problem); ``max_nodes`` caps solve_bvp's adaptive mesh and
    ``max_steps`` the number of load-continuation attempts.

    Returns a dict with ``tip`` = (x, z) [m] of the free end (z < 0 is below the clamp), the arrays
    ``s`` (uniform rest arc length [m], ``n_mesh`` points), ``x``, ``z`` [m], ``phi`` [rad],
    ``Nx``, ``Nz`` [N], ``Mb`` [N m] on that grid, ``load_parameter`` q = w L^3 / EI,
    ``n_continuation`` (number of successful load steps), ``mesh_nodes`` (final solver mesh size)
    and ``converged`` (True; a failure at the final load raises :class:`ValueError`).
    """
    if n_mesh < 4:
        raise ValueError(f"n_mesh={n_mesh!r} must be >= 4")
    w, ei, ea, kga, _ = _section(length, radius, youngs_modulus, shear_modulus, density, gravity)
    if axial_stiffness is not None:
        ea = float(axial_stiffness)
    if shear_stiffness is not None:
        kga = float(shear_stiffness)
    if not (ea > 0 and kga > 0):
        raise ValueError(f"axial_stiffness={ea!r} and shear_stiffness={kga!r} must be > 0")
    L = float(length)
    q_final = w * L**3 / ei
    a_ax = 0.0 if math.isinf(ea) else ei / (ea * L**2)
    a_sh = 0.0 if math.isinf(kga) else ei / (kga * L**2)
    rhs, jac = _rhs_factory(a_ax, a_sh)

    # q = 0: the straight, unloaded rod is the exact solution.
    mesh = np.linspace(0.0, 1.0, n_mesh)
    y = np.zeros((6, n_mesh))
    y[0] = mesh

    # Continuation in the load at a loose tolerance (each step only seeds the next one), then one
    # solve at the final load with the requested tolerance.
    step_tol = max(tol, _CONTINUATION_TOL)
    q_done, dq, n_ok, sol, trial = 0.0, min(q_final, 1.0), 0, None, None
    for _ in range(max_steps):
        if q_done >= q_final:
            break
        q_try = min(q_final, q_done + dq)
        trial = solve_bvp(lambda s, yy: rhs(s, yy, q_try), _bc, mesh, y, tol=step_tol,
                          max_nodes=max_nodes, fun_jac=lambda s, yy: jac(s, yy, q_try),
                          bc_jac=_bc_jac)
        if trial.status == 0:
            sol, q_done, n_ok = trial, q_try, n_ok + 1
            # Resample onto the base grid: nodes added while Newton struggled in a long step
            # would otherwise accumulate over the continuation and slow every later solve.
            mesh = np.linspace(0.0, 1.0, n_mesh)
            y = trial.sol(mesh)
            dq *= 1.5
        else:
            dq *= 0.5
            if dq < 1e-6 * max(q_final, 1.0):
                break
    if q_final > 0 and q_done < q_final:
        msg = "" if trial is None else f"; last solve_bvp message: {trial.message}"
        raise ValueError(
            f"solve_bvp did not converge for the self-weight cantilever at load q = wL^3/EI = "
            f"{q_final:.6g}: load continuation stopped at q = {q_done:.6g}{msg}")
    if sol is not None and tol < step_tol:
        final = solve_bvp(lambda s, yy: rhs(s, yy, q_final), _bc, mesh, y, tol=tol,
                          max_nodes=max_nodes, fun_jac=lambda s, yy: jac(s, yy, q_final),
                          bc_jac=_bc_jac)
        if final.status != 0:
            raise ValueError(
                f"solve_bvp did not converge for the self-weight cantilever at load q = wL^3/EI = "
                f"{q_final:.6g} with tol={tol:g} (max_nodes={max_nodes}): {final.message}")
        sol = final

    s_unit = np.linspace(0.0, 1.0, n_mesh)
    if sol is None:  # zero load
        yy = np.vstack([s_unit, np.zeros((5, n_mesh))])
        y_tip, nodes = yy[:, -1], n_mesh
    else:
        yy, y_tip, nodes = sol.sol(s_unit), sol.y[:, -1], sol.x.size
    f_scale, m_scale = ei / L**2, ei / L
    return {
        "tip": (float(y_tip[0] * L), float(y_tip[1] * L)),
        "s": s_unit * L,
        "x": yy[0] * L,
        "z": yy[1] * L,
        "phi": yy[2],
        "Nx": yy[3] * f_scale,
        "Nz": yy[4] * f_scale,
        "Mb": yy[5] * m_scale,
        "load_parameter": q_final,
        "n_continuation": n_ok,
        "mesh_nodes": int(nodes),
        "converged": True,
    }


def cantilever_bvp_from_params(params, **kwargs) -> dict:
    """:func:`cantilever_bvp` for an object with RodParams-like attributes (``length``, ``radius``,
    ``youngs_modulus``, ``shear_modulus`` (None: E / 3), ``density``, ``gravity``)."""
    g_mod = params.shear_modulus if params.shear_modulus is not None else params.youngs_modulus / 3.0
    return cantilever_bvp(params.length, params.radius, params.youngs_modulus, g_mod,
                          params.density, getattr(params, "gravity", 9.81), **kwargs)
