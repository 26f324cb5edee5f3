"""Independent checks of the self-weight cantilever reference solution (tamarl_jax.physics.bvp).

Pure numpy/scipy; no JAX. Truths used: the linear Timoshenko beam (small load), a separately coded
shooting solution of the inextensible elastica (large load), and the boundary conditions / exact
force distribution of the problem itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tamarl_jax.physics.bvp import cantilever_bvp, timoshenko_tip

L, R, RHO, G_ACC = 0.5, 0.02, 1100.0, 9.81


def _elastica_tip(q: float) -> tuple[float, float]:
    """Tip (x/L, z/L) of the inextensible, unshearable elastica under uniform self-weight.

    theta = downward rotation of the section, s in [0, 1] (units of L):
    theta'' = -q (1 - s) cos(theta), theta(0) = 0, theta'(1) = 0, with q = w L^3 / EI.
    Shooting on c = theta'(0); the root lies in [0, q/2] since theta'(0) = q int (1-s) cos(theta).
    """

    def rhs(s, y):
        th, dth = y[0], y[1]
        return [dth, -q * (1.0 - s) * math.cos(th), math.cos(th), -math.sin(th)]

    def shoot(c):
        sol = solve_ivp(rhs, (0.0, 1.0), [0.0, c, 0.0, 0.0], method="DOP853",
                        rtol=1e-12, atol=1e-13)
        return sol.y[:, -1]

    c = brentq(lambda c: shoot(c)[1], 0.0, 0.5 * q, xtol=1e-14, rtol=1e-14)
    end = shoot(c)
    return float(end[2]), float(end[3])


def _modulus_for_load(q: float) -> float:
    """E [Pa] giving w L^3 / EI = q for the test geometry (w = rho pi r^2 g, I = pi r^4 / 4)."""
    return 4.0 * RHO * G_ACC * L**3 / (q * R**2)


def test_small_load_matches_timoshenko():
    E = 5e7
    res = cantilever_bvp(L, R, E, E / 3.0, RHO, G_ACC)
    lin = timoshenko_tip(L, R, E, E / 3.0, RHO, G_ACC)
    assert res["converged"]
    assert res["load_parameter"] == pytest.approx(0.2698, rel=1e-3)
    # Measured: BVP deflection 0.0169294 m vs linear 0.0169449 m, relative error -0.091 %
    # (geometric nonlinearity at w L^3 / EI = 0.27; the rod's extension is ~1e-6).
    rel = -res["tip"][1] / lin - 1.0
    assert abs(rel) < 5e-3
    assert res["tip"][1] < 0.0


def test_inextensible_limit_matches_elastica_shooting():
    q = 13.0
    E = _modulus_for_load(q)
    A = math.pi * R**2
    ref_x, ref_z = _elastica_tip(q)
    # Shooting gives tip (x, z) / L = (0.573886, -0.759135) at q = 13.
    assert ref_z < -0.7 and 0.5 < ref_x < 0.6
    # Near-rigid axial and shear stiffness (compliance ratios EI / (EA L^2) ~ 1e-10).
    res = cantilever_bvp(L, R, E, 1e6 * E, RHO, G_ACC, axial_stiffness=1e6 * E * A)
    assert res["load_parameter"] == pytest.approx(q, rel=1e-12)
    tx, tz = res["tip"][0] / L, res["tip"][1] / L
    # Measured relative differences: x 2.3e-11, z 3.5e-9 (residual compliance ~1e-10 of EI/L^2).
    assert tx == pytest.approx(ref_x, rel=1e-8)
    assert tz == pytest.approx(ref_z, rel=1e-8)
    # Exactly rigid (infinite EA and kGA) gives the same elastica; measured 2.1e-14 (x) and 7.5e-15 (z)
    # relative, round-off of the two solvers.
    rig = cantilever_bvp(L, R, E, E, RHO, G_ACC, axial_stiffness=math.inf, shear_stiffness=math.inf)
    assert rig["tip"][0] / L == pytest.approx(ref_x, rel=1e-12)
    assert rig["tip"][1] / L == pytest.approx(ref_z, rel=1e-12)


def test_boundary_conditions_and_large_load_shape():
    E = 1e6  # operating stiffness, w L^3 / EI ~ 13.5
    res = cantilever_bvp(L, R, E, E / 3.0, RHO, G_ACC)
    w = RHO * math.pi * R**2 * G_ACC
    assert res["converged"]
    s = res["s"]
    assert s[0] == 0.0 and s[-1] == pytest.approx(L)
    # Clamp at s = 0.
    for key in ("x", "z", "phi"):
        assert abs(res[key][0]) < 1e-12
    # Free end: no force, no moment (force scale w L ~ 6.8 N, moment scale w L^2 ~ 3.4 N m).
    for key in ("Nx", "Nz", "Mb"):
        assert abs(res[key][-1]) < 1e-9
    # Equilibrium: N(s) = (0, -w (L - s)) exactly.
    np.testing.assert_allclose(res["Nx"], 0.0, atol=1e-9)
    np.testing.assert_allclose(res["Nz"], -w * (L - s), atol=1e-8)
    # Sags below the base, and the tip is pulled back towards the clamp.
    tx, tz = res["tip"]
    assert tz < 0.0 and tx < L
    assert tz < -0.5 * L
    assert res["x"][-1] == pytest.approx(tx) and res["z"][-1] == pytest.approx(tz)
    assert np.all(np.diff(res["phi"]) <= 1e-12)  # section angle decreases monotonically
    assert -math.pi / 2 < res["phi"][-1] < 0.0


def test_failure_raises_value_error():
    with pytest.raises(ValueError, match="did not converge"):
        cantilever_bvp(L, R, 1e6, 1e6 / 3.0, RHO, G_ACC, max_steps=1)
    with pytest.raises(ValueError):
        cantilever_bvp(L, -R, 1e6, 1e6 / 3.0, RHO, G_ACC)
