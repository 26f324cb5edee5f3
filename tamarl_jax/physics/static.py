"""Static equilibrium of one arm under gravity for a held command, by dynamic relaxation of the same
discrete rod (so the static answer is exactly the dynamics' rest state)."""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp

from tamarl_jax.physics.actuation import action_to_command
from tamarl_jax.physics.integrator import advance
from tamarl_jax.physics.state import BasePose, Obstacles, RodState, Workspace, straight_arms


def relax(p, state: RodState, command, tol: float, max_time: float, chunk_time: float = 0.25):
    """Run the contact-free dynamics of ``state`` holding ``command`` (N, S, 4) until the largest node
    speed is below ``tol`` [m/s] or ``max_time`` [s] of simulated time passed. Returns the state and
    the final largest node speed."""
    n_chunk = max(1, int(round(chunk_time / p.control_dt)))  # control steps per convergence check
    n_max = max(1, int(round(max_time / (n_chunk * p.control_dt))))
    obst = Obstacles.empty(1, state.x.dtype)
    big = jnp.full((3,), 1e6, state.x.dtype)
    ws = Workspace(lo=-big, hi=big)

    def cond(c):
        i, _, speed = c
        return (i < n_max) & (speed > tol)

    def control(s, _):
        s, m = advance(p, s, command, obst, ws, p.n_substeps, use_contact=False)
        return s, m.nan

    def body(c):
        i, s, _ = c
        s, nan = jax.lax.scan(control, s, None, length=n_chunk)
        speed = jnp.sqrt(jnp.max(jnp.sum(s.v * s.v, -1)))
        return i + 1, s, jnp.where(jnp.any(nan), -1.0, speed).astype(s.x.dtype)

    _, state, speed = jax.lax.while_loop(cond, body, (0, state, jnp.asarray(jnp.inf, state.x.dtype)))
    return state, speed


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _static(p, command, base: BasePose, tol, max_time):
    q = dataclasses.replace(p, n_arms=1, damping=max(p.damping, 5.0), rot_damping=max(p.rot_damping, 5.0),
                            speed_guard=True)
    cmd = action_to_command(q, command[None])
    x, Q = straight_arms(q, base, cmd)
    s = RodState(x=x, v=jnp.zeros_like(x), Q=Q, omega=jnp.zeros(Q.shape[:-1], x.dtype), rest=cmd,
                 command=cmd, base=base, time=jnp.zeros((), x.dtype))
    s, speed = relax(q, s, cmd, tol, max_time)
    return s.x[0], speed


def static_shape(p, command, base_pose: BasePose, tol: float = 1e-5, max_time: float = 30.0,
                 return_residual: bool = False):
    """Static equilibrium node positions (M, 3) [m] of one arm of ``p`` under gravity, holding the
    action ``command`` (action_size,) in [-1, 1] (the rest state equal to the command), clamped at
    ``base_pose`` (BasePose with position (3,) or (1, 3)). Found by damped dynamic relaxation until
    the node speed is below ``tol`` [m/s] (at most ``max_time`` simulated seconds); with
    ``return_residual`` also returns that final speed (NaN-free runs only: -1 flags non-finite)."""
    chex.assert_shape(command, (p.action_size,))
    base = BasePose(position=jnp.reshape(base_pose.position, (1, 3)), rotation=jnp.reshape(base_pose.rotation, (1, 3, 3)))
    x, speed = _static(p, jnp.asarray(command, base.position.dtype), base, float(tol), float(max_time))
    return (x, speed) if return_residual else x
