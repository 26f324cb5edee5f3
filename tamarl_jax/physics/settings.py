"""Fields of the rod configuration, their validation and the quantities that follow from them in
closed form (geometry, stiffness, contact frequency). The class to construct is
:class:`tamarl_jax.physics.params.RodParams`, which adds the substep timing; the modules below the
natural-frequency computation (rod mechanics, state, actuation) take a :class:`RodSettings`, so that
they do not depend on that computation.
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
class RodSettings:
    """Fields of the configuration of N identical soft arms, each a discrete Cosserat rod of
    ``n_nodes`` nodes (the class to construct is :class:`~tamarl_jax.physics.params.RodParams`,
    which adds the substep timing).

    Geometry / material (SI): ``length`` nominal rest length [m], ``radius`` [m], ``youngs_modulus``
    E [Pa], ``shear_modulus`` G [Pa] (None: E / 3, Poisson ratio 0.5), ``density`` [kg/m^3].
    Damping: ``damping`` [1/s] exponential decay rate of node velocities, ``rot_damping`` [1/s]
    of element angular velocities (PyElastica's AnalyticalLinearDamper, uniform protocol).
    ``rot_inertia_scale`` multiplies the elements' rotary inertia (1 = physical).

    Actuation (per section): commanded curvature |(kappa_x, kappa_y)| <= ``kappa_max`` [1/m], twist
    |kappa_z| <= ``tau_max`` [1/m], arm rest length in [``length_min``, ``length_max``] [m]; the rest
    state follows the command with time constant ``lag_time`` [s]. ``v_max`` [m/s] is the node speed
    limit (C2). With the implicit integrator the rest state's rate is limited so that a kinematic
    bound of the tip speed it causes stays below ``command_speed`` x v_max; node speeds above v_max
    are then clamped only as a counted last-resort guard (``speed_guard``; off: not clamped, only
    measured).

    Integrator: ``"implicit"`` (default): linearly implicit Euler with the exact Hessian of the
    elastic energy (refreshed every control step) and a per-rod block-tridiagonal solve,
    ``substeps`` per control step (0: 4); contact by velocity-level non-penetration with Coulomb
    ``friction``, ``contact_iterations`` Jacobi iterations in the first substep of a control step
    and ``contact_iterations_warm`` in the later ones (warm-started from the previous substep's
    impulses), at most ``contact_pairs``
    arm-arm segment pairs and ``obstacle_pairs`` segment-sphere pairs per environment (0: 6 per arm
    but at least 3 per element, and 4 per arm). ``geometric_stiffness`` keeps the stress terms of
    the Hessian (False: Gauss-Newton, positive semi-definite); ``contact_follow`` turns element
    frames with their edges when the contact solve changes node velocities. ``"explicit"``: the
    earlier model kept as the speed reference (:meth:`RodParams.reference`), symplectic position
    Verlet (``substeps`` 0: from :meth:`RodParams.stable_dt`), penalty contact of stiffness
    ``contact_stiffness`` [N/m], damping ``contact_damping`` [N s/m], ``contact_candidates`` /
    ``obstacle_candidates`` per segment, evaluated every ``contact_interval`` substeps (0: from the
    contact frequency), node speeds clamped to v_max every substep.
    ``contact`` False switches every contact off (control runs). ``control_hz`` control steps per
    second. ``forces``: ``"energy"`` (default) internal loads
    are the exact gradient of the elastic energy; ``"pyelastica"`` (explicit only) the earlier
    PyElastica-style loads, kept for the reference.
    """

    n_arms: int = 4
    n_nodes: int = 10
    n_sections: int = 3
    length: float = 0.5
    radius: float = 0.02
    youngs_modulus: float = 1.0e6
    shear_modulus: float | None = None
    density: float = 1100.0
    gravity: float = 9.81
    damping: float = 2.0
    rot_damping: float = 2.0
    rot_inertia_scale: float = 1.0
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
    integrator: str = "implicit"
    forces: str = "energy"
    command_speed: float = 1.0
    speed_guard: bool = True
    geometric_stiffness: bool = True
    contact_follow: bool = True
    contact: bool = True
    contact_iterations: int = 10
    contact_iterations_warm: int = 4
    contact_pairs: int = 0
    obstacle_pairs: int = 0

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
        if self.integrator not in ("implicit", "explicit"):
            raise ValueError(f"RodParams.integrator={self.integrator!r} must be 'implicit' or 'explicit'")
        if self.forces not in ("energy", "pyelastica"):
            raise ValueError(f"RodParams.forces={self.forces!r} must be 'energy' or 'pyelastica'")
        if self.forces == "pyelastica" and self.integrator != "explicit":
            raise ValueError("RodParams.forces='pyelastica' needs integrator='explicit'")
        _check("command_speed", self.command_speed, 0.0, 1.0, lo_open=True)
        _check("contact_iterations", self.contact_iterations, 1, 1000)
        _check("contact_iterations_warm", self.contact_iterations_warm, 1, 1000)
        _check("contact_pairs", self.contact_pairs, 0, 10**6)
        _check("obstacle_pairs", self.obstacle_pairs, 0, 10**6)
        for name in ("n_arms", "n_nodes", "n_sections", "contact_candidates", "contact_interval", "obstacle_candidates",
                     "substeps", "contact_iterations", "contact_iterations_warm", "contact_pairs", "obstacle_pairs"):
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

    @property
    def contact_omega(self) -> float:
        """Highest penalty-contact frequency [rad/s]: two node masses (reduced mass m / 2) on the
        contact spring."""
        m = self.density * self.area * self.length_min / self.n_elems
        return math.sqrt(2.0 * self.contact_stiffness / m)

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz
