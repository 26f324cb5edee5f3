"""Actuation: actions in [-1, 1] to commanded rest curvature / twist / section length (C3 limits),
the first-order lag of the rest state, and the rest geometry (element lengths, Voronoi curvatures)."""

from __future__ import annotations

import chex
import jax.numpy as jnp
import numpy as np

from tamarl_jax.physics.settings import RodSettings


def section_of_elements(p: RodSettings) -> np.ndarray:
    """Section index (E,) of each element, by the arc-length position of its midpoint."""
    return np.minimum((p.n_sections * (np.arange(p.n_elems) + 0.5) / p.n_elems).astype(np.int32), p.n_sections - 1)


def action_to_command(p: RodSettings, action: jnp.ndarray) -> jnp.ndarray:
    """Map actions (..., action_size) in [-1, 1] to commands (..., S, 4).

    Per section the action is (a_x, a_y, a_t, a_e). (a_x, a_y) is mapped from the square onto the
    disk of radius kappa_max by the elliptical grid map (smooth, bijective, no clipping), so the
    commanded bending curvature never exceeds kappa_max [1/m]. Twist kappa_z = tau_max a_t [1/m].
    The arm rest length is length_min + (a_e + 1) / 2 (length_max - length_min) [m], split over the
    sections in proportion to their element counts. Actions outside [-1, 1] are not clipped here;
    C3 metrics report the resulting rest state."""
    chex.assert_axis_dimension(action, -1, p.action_size)
    a = action.reshape(action.shape[:-1] + (p.n_sections, 4))
    ax, ay, at, ae = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    kx = p.kappa_max * ax * jnp.sqrt(jnp.maximum(1.0 - 0.5 * ay**2, 0.0))
    ky = p.kappa_max * ay * jnp.sqrt(jnp.maximum(1.0 - 0.5 * ax**2, 0.0))
    kz = p.tau_max * at
    frac = jnp.asarray(np.bincount(section_of_elements(p), minlength=p.n_sections) / p.n_elems, action.dtype)
    sec_len = (p.length_min + 0.5 * (ae + 1.0) * (p.length_max - p.length_min)) * frac
    return jnp.stack([kx, ky, kz, sec_len], axis=-1)


def retract_action(p: RodSettings, dtype=jnp.float32) -> jnp.ndarray:
    """The action (action_size,) of a straight arm at its shortest rest length: zero bend and
    twist, extension -1 in every section (the idle pose of the scripted controllers and the
    safety layer's backup action)."""
    return jnp.tile(jnp.asarray([0.0, 0.0, 0.0, -1.0], dtype), p.n_sections)


def lag(p: RodSettings, rest: jnp.ndarray, command: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Exact first-order lag update of the rest state towards ``command`` over ``dt`` seconds."""
    a = float(np.exp(-dt / p.lag_time))
    return command + (rest - command) * a


def rest_geometry(p: RodSettings, rest: jnp.ndarray):
    """Rest element lengths l_hat (..., E) [m], rest Voronoi lengths lv_hat (..., E) [m] and rest
    curvature/twist kappa_hat (..., E, 3) [1/m] (material frame) from the rest state (..., S, 4).
    Voronoi point j sits between elements j - 1 and j; j = 0 is the base point between the clamp
    frame and element 0, of length l_hat_0 / 2. A Voronoi point between elements of two sections
    takes the mean of their curvatures."""
    sec = section_of_elements(p)
    counts = np.bincount(sec, minlength=p.n_sections)
    per_elem = rest[..., sec, :]
    l_hat = per_elem[..., 3] / jnp.asarray(counts[sec], rest.dtype)
    lv_hat = jnp.concatenate([0.5 * l_hat[..., :1], 0.5 * (l_hat[..., 1:] + l_hat[..., :-1])], -1)
    k = per_elem[..., :3]
    kappa_hat = jnp.concatenate([k[..., :1, :], 0.5 * (k[..., 1:, :] + k[..., :-1, :])], -2)
    return l_hat, lv_hat, kappa_hat


def tip_speed_bound(p: RodSettings, rest: jnp.ndarray, delta: jnp.ndarray) -> jnp.ndarray:
    """Kinematic bound (..., ) [m] of how far any node of an arm moves when its rest state (..., S, 4)
    changes by ``delta`` (..., S, 4): a change of section s's curvature/twist by |dk| rotates
    everything beyond the section's start by at most |dk| l_s, a length change dl_s shifts it by
    |dl_s| and turns it by |kappa_s| |dl_s|; a rotation by phi moves a point at arc distance d by at
    most phi d, with d <= the arm's rest length beyond the section's start."""
    l = rest[..., 3]
    start = jnp.cumsum(l, -1) - l
    lever = jnp.sum(l, -1, keepdims=True) - start
    dk = jnp.sqrt(jnp.sum(delta[..., :3] ** 2, -1))
    k = jnp.sqrt(jnp.sum(rest[..., :3] ** 2, -1))
    dl = jnp.abs(delta[..., 3])
    return jnp.sum((dk * l + k * dl) * lever + dl, -1)


def rate_limited_lag(p: RodSettings, rest: jnp.ndarray, command: jnp.ndarray, dt: float):
    """First-order lag of the rest state towards ``command`` over ``dt`` [s], with the step scaled
    down (per arm, direction kept) so that :func:`tip_speed_bound` / dt stays below
    ``command_speed`` x ``v_max`` (C2 by the command, not by clipping the dynamics). Returns the new
    rest state and a bool (...,) per arm telling whether the rate limit acted."""
    target = lag(p, rest, command, dt)
    delta = target - rest
    bound = tip_speed_bound(p, rest, delta)
    cap = p.command_speed * p.v_max * dt
    over = bound > cap
    scale = jnp.where(over, cap / jnp.where(over, bound, 1.0), 1.0)
    return rest + delta * scale[..., None, None], over
