"""Traced pytrees: base poses, rod state, obstacles and workspace; construction of the initial state."""

from __future__ import annotations

import chex
import jax.numpy as jnp
import numpy as np
from flax import struct

from tamarl_jax.physics.actuation import rest_geometry, section_of_elements
from tamarl_jax.physics.settings import RodSettings


@struct.dataclass
class BasePose:
    """Clamped base of each arm. ``position`` (N, 3) [m]; ``rotation`` (N, 3, 3) maps arm-local to
    world coordinates: column 2 is the arm axis at the base, columns 0 and 1 the bending axes d1, d2."""

    position: jnp.ndarray
    rotation: jnp.ndarray


@struct.dataclass
class Obstacles:
    """Fixed-capacity set of L spheres: ``center`` (L, 3) [m], ``radius`` (L,) [m], ``active`` (L,) bool."""

    center: jnp.ndarray
    radius: jnp.ndarray
    active: jnp.ndarray

    @staticmethod
    def empty(n: int = 1, dtype=jnp.float32) -> "Obstacles":
        return Obstacles(
            center=jnp.zeros((n, 3), dtype), radius=jnp.zeros((n,), dtype), active=jnp.zeros((n,), bool)
        )


@struct.dataclass
class Workspace:
    """Axis-aligned box [lo, hi] (each (3,), m). Nodes outside count as C1 violations and are pushed
    back by a penalty wall."""

    lo: jnp.ndarray
    hi: jnp.ndarray


@struct.dataclass
class RodState:
    """State of N arms of M nodes (E = M - 1 elements).

    x, v (N, M, 3): node positions [m], velocities [m/s]. Q (N, E, 3, 3): element directors, rows
    d1, d2, d3 in world coordinates. omega (N, E, 3): angular velocity in the material frame [rad/s].
    rest (N, S, 4): actual rest state per section (kappa_x, kappa_y, kappa_z [1/m], section rest
    length [m]); command (N, S, 4): commanded target it lags towards. base: clamped base poses.
    time [s].
    """

    x: jnp.ndarray
    v: jnp.ndarray
    Q: jnp.ndarray
    omega: jnp.ndarray
    rest: jnp.ndarray
    command: jnp.ndarray
    base: BasePose
    time: jnp.ndarray


def hanging_bases(positions) -> BasePose:
    """Base poses at ``positions`` (N, 3) with every arm pointing straight down (-z)."""
    positions = jnp.asarray(positions)
    chex.assert_rank(positions, 2)
    chex.assert_axis_dimension(positions, 1, 3)
    rot = jnp.diag(jnp.array([1.0, -1.0, -1.0], positions.dtype))
    return BasePose(position=positions, rotation=jnp.broadcast_to(rot, (positions.shape[0], 3, 3)))


def default_workspace(p: RodSettings, dtype=jnp.float32) -> Workspace:
    """Box sized for ``p``: a square footprint holding the arms' mounts with spacing ~ length / 2,
    depth 1.3 x length_max below the top face at z = 0."""
    side = max(1.0, float(np.ceil(np.sqrt(p.n_arms)))) * 0.5 * p.length + 0.4 * p.length
    depth = 1.3 * p.length_max
    return Workspace(
        lo=jnp.array([-side / 2, -side / 2, -depth], dtype), hi=jnp.array([side / 2, side / 2, 0.0], dtype)
    )


def default_bases(p: RodSettings, ws: Workspace) -> BasePose:
    """Mounts on a regular grid on the top face of ``ws``, arms hanging down."""
    n = p.n_arms
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    lo, hi = np.asarray(ws.lo, np.float64), np.asarray(ws.hi, np.float64)
    xs = lo[0] + (np.arange(cols) + 0.5) * (hi[0] - lo[0]) / cols
    ys = lo[1] + (np.arange(rows) + 0.5) * (hi[1] - lo[1]) / rows
    grid = np.array([[x, y, hi[2]] for y in ys for x in xs])[:n]
    return hanging_bases(jnp.asarray(grid, ws.lo.dtype))


def neutral_rest(p: RodSettings, n_arms: int, dtype) -> jnp.ndarray:
    """Rest state (n_arms, S, 4) of a straight arm of the nominal length."""
    counts = np.bincount(section_of_elements(p), minlength=p.n_sections)
    sec_len = p.length * counts / p.n_elems
    rest = np.zeros((n_arms, p.n_sections, 4))
    rest[..., 3] = sec_len
    return jnp.asarray(rest, dtype)


def straight_arms(p: RodSettings, base: BasePose, rest: jnp.ndarray):
    """Node positions (N, M, 3) and directors (N, E, 3, 3) of straight arms along each base axis with
    the element rest lengths of ``rest``."""
    l_hat = rest_geometry(p, rest)[0]
    s = jnp.concatenate([jnp.zeros_like(l_hat[..., :1]), jnp.cumsum(l_hat, axis=-1)], axis=-1)
    axis = base.rotation[..., :, 2]
    x = base.position[..., None, :] + s[..., None] * axis[..., None, :]
    Q = jnp.broadcast_to(jnp.swapaxes(base.rotation, -1, -2)[..., None, :, :], l_hat.shape + (3, 3))
    return x, Q


def init_state(p: RodSettings, base: BasePose) -> RodState:
    """Straight, resting arms hanging from ``base`` with the neutral rest state (zero curvature and
    twist, nominal length); the held command equals the rest state."""
    chex.assert_shape(base.position, (p.n_arms, 3))
    chex.assert_shape(base.rotation, (p.n_arms, 3, 3))
    dtype = base.position.dtype
    rest = neutral_rest(p, p.n_arms, dtype)
    x, Q = straight_arms(p, base, rest)
    return RodState(
        x=x,
        v=jnp.zeros_like(x),
        Q=Q,
        omega=jnp.zeros(Q.shape[:-1], dtype),
        rest=rest,
        command=rest,
        base=base,
        time=jnp.zeros((), dtype),
    )
