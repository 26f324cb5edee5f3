"""Static rod configuration: geometry, material, actuation limits, contact and integration settings.

All quantities are SI (m, kg, s, Pa, N). A :class:`RodParams` is frozen and hashable, so it is
passed to jitted functions as a static argument; every field is validated at construction.
"""

from __future__ import annotations

import dataclasses
import math


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> None:
    ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok or not math.isfinite(float(value)):
        bracket = "(" if lo_open else "["
        raise ValueError(f"RodParams.{name}={value!r} is outside the allowed range {bracket}{lo}, {hi}]")


@dataclasses.dataclass(frozen=True)
class RodParams:
    """Configuration of N identical soft arms, each a discrete Cosserat rod of ``n_nodes`` nodes.

    Geometry / material (SI): ``length`` nominal rest length [m], ``radius`` [m], ``youngs_modulus``
    E [Pa], ``shear_modulus`` G [Pa] (None: E / 3, Poisson ratio 0.5), ``density`` [kg/m^3].
    Damping: ``damping`` [1/s] exponential decay rate of node velocities, ``rot_damping`` [1/s]
    of element angular velocities (PyElastica's AnalyticalLinearDamper, uniform protocol).
    ``rot_inertia_scale`` multiplies the elements' mass second moment of inertia (1 = physical).

    Actuation (per section): commanded curvature |(kappa_x, kappa_y)| <= ``kappa_max`` [1/m], twist
    |kappa_z| <= ``tau_max`` [1/m], arm rest length in [``length_min``, ``length_max``] [m]; the rest
    state follows the command with time constant ``lag_time`` [s]. ``v_max`` [m/s] is the node speed
    limit (C2).

    Contact: penalty stiffness ``contact_stiffness`` [N/m], normal damping ``contact_damping``
    [N s/m], Coulomb ``friction`` coefficient, ``contact_candidates`` arm-arm candidate segments and
    ``obstacle_candidates`` spheres kept per segment by the broadphase (once per control step). Contact forces are evaluated every
    ``contact_interval`` substeps and held in between (0: chosen from the contact frequency, see
    :attr:`n_contact_interval`).

    Integration: ``control_hz`` control steps per second, ``substeps`` symplectic position-Verlet
    substeps per control step (0: chosen from the stability estimate :meth:`stable_dt`).
    """

    n_arms: int = 4
    n_nodes: int = 21
    n_sections: int = 3
    length: float = 0.5
    radius: float = 0.02
    youngs_modulus: float = 1.0e6
    shear_modulus: float | None = None
    density: float = 1100.0
    gravity: float = 9.81
    damping: float = 2.0
    rot_damping: float = 2.0
    rot_inertia_scale: float = 4.0
    kappa_max: float = 8.0
    tau_max: float = 4.0
    length_min: float = 0.4
    length_max: float = 0.6
    lag_time: float = 0.2
    v_max: float = 0.3
    contact_stiffness: float = 2.0e4
    contact_damping: float = 5.0
    friction: float = 0.3
    contact_candidates: int = 4
    contact_interval: int = 0
    obstacle_candidates: int = 2
    control_hz: float = 20.0
    substeps: int = 0
    courant: float = 0.8

    def __post_init__(self) -> None:
        _check("n_arms", self.n_arms, 1, 4096)
        _check("n_nodes", self.n_nodes, 4, 4096)
        _check("n_sections", self.n_sections, 1, self.n_nodes - 1)
        _check("length", self.length, 0.0, 100.0, lo_open=True)
        _check("radius", self.radius, 0.0, self.length, lo_open=True)
        _check("youngs_modulus", self.youngs_modulus, 0.0, 1e12, lo_open=True)
        if self.shear_modulus is not None:
            _check("shear_modulus", self.shear_modulus, 0.0, 1e12, lo_open=True)
        _check("density", self.density, 0.0, 1e5, lo_open=True)
        _check("gravity", self.gravity, 0.0, 100.0)
        _check("damping", self.damping, 0.0, 1e6)
        _check("rot_damping", self.rot_damping, 0.0, 1e6)
        _check("rot_inertia_scale", self.rot_inertia_scale, 1.0, 1e6)
        _check("kappa_max", self.kappa_max, 0.0, 1e4)
        _check("tau_max", self.tau_max, 0.0, 1e4)
        _check("length_min", self.length_min, 0.0, self.length, lo_open=True)
        _check("length_max", self.length_max, self.length, 100.0)
        _check("lag_time", self.lag_time, 0.0, 100.0, lo_open=True)
        _check("v_max", self.v_max, 0.0, 1e3, lo_open=True)
        _check("contact_stiffness", self.contact_stiffness, 0.0, 1e9)
        _check("contact_damping", self.contact_damping, 0.0, 1e6)
        _check("friction", self.friction, 0.0, 10.0)
        _check("contact_candidates", self.contact_candidates, 1, 1024)
        _check("contact_interval", self.contact_interval, 0, 10**6)
        _check("obstacle_candidates", self.obstacle_candidates, 1, 1024)
        _check("control_hz", self.control_hz, 0.0, 1e5, lo_open=True)
        _check("substeps", self.substeps, 0, 10**6)
        _check("courant", self.courant, 0.0, 1.0, lo_open=True)
        for name in ("n_arms", "n_nodes", "n_sections", "contact_candidates", "contact_interval", "obstacle_candidates", "substeps"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ValueError(f"RodParams.{name}={getattr(self, name)!r} must be an integer")

    # ----- derived quantities (Python floats; static) -----
    @property
    def n_elems(self) -> int:
        return self.n_nodes - 1

    @property
    def action_size(self) -> int:
        """Per-arm action dimension: n_sections x (kappa_x, kappa_y, twist, extension)."""
        return 4 * self.n_sections

    @property
    def G(self) -> float:
        return self.youngs_modulus / 3.0 if self.shear_modulus is None else self.shear_modulus

    @property
    def area(self) -> float:
        return math.pi * self.radius**2

    @property
    def second_moment(self) -> float:
        """Area second moment I = pi r^4 / 4 [m^4]."""
        return math.pi * self.radius**4 / 4.0

    @property
    def bending_stiffness(self) -> float:
        """EI [N m^2]."""
        return self.youngs_modulus * self.second_moment

    @property
    def line_weight(self) -> float:
        """Weight per unit length w = rho A g [N/m]."""
        return self.density * self.area * self.gravity

    def stable_dt(self) -> float:
        """Largest substep [s] the explicit scheme is run at: ``courant`` x the smallest period bound
        of the stiffest discrete modes (axial wave h/c, shear-rotation and bend-rotation of one
        element, bending of the node chain), evaluated at the shortest rest element length."""
        h = self.length_min / self.n_elems
        rho, E, G, r = self.density, self.youngs_modulus, self.G, self.radius
        c_axial = math.sqrt(E / rho)
        w_axial = 2.0 * c_axial / h
        j = self.rot_inertia_scale
        w_shear = math.sqrt((27.0 / 28.0) * G * self.area * 4.0 / (rho * self.second_moment * j))
        w_bend_rot = 2.0 * math.sqrt(E / (rho * j)) / h
        w_rot = math.sqrt(w_shear**2 + w_bend_rot**2)
        w_bend = math.sqrt(E * self.second_moment / (rho * self.area)) * (2.0 / h) ** 2
        w = max(w_axial, w_rot, w_bend)
        return self.courant * 2.0 / w

    @property
    def contact_omega(self) -> float:
        """Highest penalty-contact frequency [rad/s]: two node masses (reduced mass m / 2) on the
        contact spring."""
        m = self.density * self.area * self.length_min / self.n_elems
        return math.sqrt(2.0 * self.contact_stiffness / m)

    @property
    def n_contact_interval(self) -> int:
        """Substeps between contact evaluations: the largest k with contact_omega k dt <= 1.5 (inside
        the stability bound 2 of a spring integrated with its force held over k dt), dividing
        n_substeps."""
        k = min(self._contact_k(self.dt), self.n_substeps)
        while self.n_substeps % k:
            k -= 1
        return k

    def _contact_k(self, dt: float) -> int:
        if self.contact_interval:
            return int(self.contact_interval)
        w = self.contact_omega
        k_max = max(1, math.ceil(self.control_dt / dt))
        return 1 if w == 0.0 else min(k_max, max(1, int(math.floor(1.5 / (w * dt)))))

    @property
    def n_substeps(self) -> int:
        """Substeps per control step: ``substeps`` if set, else the smallest multiple of the contact
        interval with dt <= stable_dt()."""
        if self.substeps:
            return int(self.substeps)
        k = self._contact_k(self.stable_dt())
        return k * max(1, math.ceil(self.control_dt / (k * self.stable_dt())))

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def dt(self) -> float:
        """Substep length [s]."""
        return self.control_dt / self.n_substeps


def control_dt(p: RodParams) -> float:
    """Seconds of simulated time advanced by one :func:`step`."""
    return p.control_dt
