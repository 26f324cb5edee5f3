"""Static rod configuration: geometry, material, actuation limits, contact and integration settings.

All quantities are SI (m, kg, s, Pa, N). A :class:`RodParams` is frozen and hashable, so it is
passed to jitted functions as a static argument; every field is validated at construction. Its
fields and closed-form quantities are those of :class:`~tamarl_jax.physics.settings.RodSettings`;
this module adds the substep timing, which for the explicit integrator follows from the discrete
rod's highest natural frequency (:mod:`tamarl_jax.physics.modes`).
"""

from __future__ import annotations

import dataclasses
import math

from tamarl_jax.physics.modes import highest_frequency
from tamarl_jax.physics.settings import RodSettings


@dataclasses.dataclass(frozen=True)
class RodParams(RodSettings):
    """Configuration of N identical soft arms (the fields of :class:`RodSettings`) with the substep
    timing of the integrator: :attr:`n_substeps`, :attr:`dt`, :attr:`n_contact_interval` and, for
    the explicit scheme, :meth:`stable_dt`."""

    @classmethod
    def reference(cls, **overrides) -> "RodParams":
        """The earlier model, kept as the speed and behaviour reference: 21 nodes, explicit position
        Verlet at 96 substeps per control step, PyElastica-style loads, rotary inertia x4, penalty
        contact every 2 substeps, node speeds clamped to v_max."""
        base = dict(n_nodes=21, integrator="explicit", forces="pyelastica", rot_inertia_scale=4.0, substeps=96,
                    contact_interval=2)
        base.update(overrides)
        return cls(**base)

    def stable_dt(self) -> float:
        """Largest substep [s] of the explicit scheme: ``courant`` x 2 / omega_max, with omega_max the
        highest natural frequency of the discrete rod (generalised eigenvalue of the energy Hessian
        and the mass matrix, straight arm at the shortest rest length, clamped; see
        :func:`tamarl_jax.physics.modes.highest_frequency`)."""
        return self.courant * 2.0 / highest_frequency(self)

    @property
    def n_contact_interval(self) -> int:
        """Substeps between contact evaluations: the largest k with contact_omega k dt <= 1.5 (inside
        the stability bound 2 of a spring integrated with its force held over k dt), dividing
        n_substeps."""
        if self.integrator == "implicit":
            return 1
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
        """Substeps per control step: ``substeps`` if set; else 4 for the implicit integrator and, for
        the explicit one, the smallest multiple of the contact interval with dt <= stable_dt()."""
        if self.substeps:
            return int(self.substeps)
        if self.integrator == "implicit":
            return 4
        k = self._contact_k(self.stable_dt())
        return k * max(1, math.ceil(self.control_dt / (k * self.stable_dt())))

    @property
    def dt(self) -> float:
        """Substep length [s]."""
        return self.control_dt / self.n_substeps


def control_dt(p: RodParams) -> float:
    """Seconds of simulated time advanced by one :func:`step`."""
    return p.control_dt
