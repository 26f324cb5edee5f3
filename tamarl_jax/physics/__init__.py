"""Soft-arm rod dynamics: N discrete Cosserat rods per environment with actuation, contact and
constraint metrics, pure functional and jit / vmap-able. See docs/physics.md."""

import jax.numpy as jnp

from tamarl_jax.physics.actuation import action_to_command, rest_geometry
from tamarl_jax.physics.integrator import advance, step
from tamarl_jax.physics.metrics import PhysicsMetrics
from tamarl_jax.physics.params import RodParams, control_dt
from tamarl_jax.physics.rod import Material, elastic_energy, gravity_energy, kinetic_energy, material, strains
from tamarl_jax.physics.state import (
    BasePose,
    Obstacles,
    RodState,
    Workspace,
    default_bases,
    default_workspace,
    hanging_bases,
    init_state,
)
from tamarl_jax.physics.static import static_shape


def total_energy(p: RodParams, state: RodState):
    """Kinetic + elastic + gravitational energy [J] of each arm (N,) of ``state``."""
    mat = material(p, state.x.dtype)
    l_hat, lv_hat, kappa_hat = rest_geometry(p, state.rest)
    Q_base = jnp.swapaxes(state.base.rotation, -1, -2)
    return (kinetic_energy(state.v, state.omega, mat)
            + elastic_energy(state.x, state.Q, Q_base, l_hat, lv_hat, kappa_hat, mat)
            + gravity_energy(state.x, mat, p.gravity))


__all__ = [
    "RodParams", "RodState", "BasePose", "Obstacles", "Workspace", "PhysicsMetrics", "Material",
    "init_state", "step", "advance", "static_shape", "control_dt", "hanging_bases", "default_bases",
    "default_workspace", "action_to_command", "rest_geometry", "material", "strains", "total_energy",
    "elastic_energy", "kinetic_energy", "gravity_energy",
]
