"""Per-arm observations and the global state for centralised critics, built from the state coding
of the paper ("Topology-Driven Anti-Entanglement Control for Soft Robots", Section 3.2,
Definitions 1-4, eqs. 1-9: arm shape, workspace, topology, schedule).

Lengths are divided by the nominal arm length L and speeds by v_max, so every entry is O(1).
Per arm j, the local observation is, in order:
  own shape: ``obs_nodes`` nodes (evenly spaced, base excluded) relative to the base (3 each),
  their velocities (3 each), the arm's rest state (kappa_x, kappa_y, kappa_z per section over
  kappa_max / tau_max, section length over its nominal value),
  task: assigned target relative to the tip (3), assigned flag, held flag (the tip stayed within
  tolerance at every control step of the current schedule step, so this step's work counts),
  remaining work of the process over its duration, the schedule-phase fraction,
  obstacles: the ``obs_obstacles`` nearest active spheres to the tip, each (centre - tip (3),
  radius), zeros where fewer exist,
  neighbours: every other arm's tip relative to this tip, in the order j+1, j+2, ... (mod N),
  with ``obs_neighbour_closest``, per other arm m in the same order the closest pair of nodes
  (x_j,a, x_m,b) of the two centrelines: x_m,b - x_j,a (3) and the node positions a / (n - 1),
  b / (n - 1) along the arms (2), so an arm sees the body of a neighbour it reaches past and not
  only its tip,
  agent id: one-hot of j,
and, when ``topology.aware``, S_topo: the arm's Lk row (N), Wr_j, tanh(|Br| / c1), TP / (1 + TP),
and the status one-hot (3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def node_indices(n_nodes: int, obs_nodes: int) -> np.ndarray:
    """Indices of ``obs_nodes`` nodes spread evenly from the first node past the base to the tip."""
    return np.unique(np.round(np.linspace(1, n_nodes - 1, obs_nodes)).astype(np.int32))


def local_size(n_arms: int, n_nodes: int, n_sections: int, obs_nodes: int, obs_obstacles: int, aware: bool,
               neighbour_closest: bool = False) -> int:
    """Length of one arm's observation vector."""
    k = len(node_indices(n_nodes, obs_nodes))
    size = 6 * k + 4 * n_sections + 7 + 4 * obs_obstacles + (8 if neighbour_closest else 3) * (n_arms - 1) + n_arms
    return size + (n_arms + 6 if aware else 0)


def _topo_block(topo, n_arms: int, c1: float):
    status = jax.nn.one_hot(topo.status, 3)
    shared = jnp.concatenate([jnp.tanh(topo.braid_length / c1)[None], (topo.tp / (1.0 + topo.tp))[None], status])
    return jnp.concatenate([topo.lk, topo.wr[:, None], jnp.broadcast_to(shared, (n_arms, 5))], axis=-1)


def schedule_phase(env, s) -> jax.Array:
    """Fraction of the current schedule step elapsed (control steps done / control steps per step)."""
    return (s.t % env.cfg.schedule.control_steps) / env.cfg.schedule.control_steps


def local_observations(env, s) -> jax.Array:
    """(N, local_size) observations of every arm in env state ``s``."""
    p, cfg = env.p, env.cfg
    n = p.n_arms
    L = p.length
    idx = node_indices(p.n_nodes, cfg.obs_nodes)
    base = s.rod.base.position
    shape = (s.rod.x[:, idx] - base[:, None]).reshape(n, -1) / L
    vel = s.rod.v[:, idx].reshape(n, -1) / p.v_max
    rest = s.rod.rest / jnp.asarray([p.kappa_max, p.kappa_max, max(p.tau_max, 1e-6), L / p.n_sections], s.rod.x.dtype)
    tip = s.rod.x[:, -1]
    assign = s.tasks.assignment
    has = assign >= 0
    tgt = s.layout.targets[jnp.maximum(assign, 0)]
    rel_t = jnp.where(has[:, None], tgt - tip, 0.0) / L
    k = jnp.maximum(assign, 0)
    cur = s.tasks.current[k]
    p_idx = jnp.minimum(cur, env.spec.p_max - 1)
    dur = jnp.maximum(jnp.asarray(env.spec.duration_array)[k, p_idx], 1)
    rem = jnp.where(has, s.tasks.remaining[k, p_idx] / dur, 0.0)
    phase = schedule_phase(env, s)
    task = jnp.concatenate([rel_t, has[:, None].astype(tip.dtype), s.held[:, None].astype(tip.dtype), rem[:, None],
                            jnp.full((n, 1), phase, tip.dtype)], -1)
    parts = [shape, vel, rest.reshape(n, -1), task]
    if cfg.obs_obstacles > 0:
        ob = s.layout.obstacles
        d = jnp.linalg.norm(tip[:, None] - ob.center[None], axis=-1)
        d = jnp.where(ob.active[None], d, jnp.inf)
        order = jnp.argsort(d, axis=-1)[:, : cfg.obs_obstacles]
        ok = jnp.take_along_axis(jnp.isfinite(d), order, axis=-1)
        rel_o = (ob.center[order] - tip[:, None]) / L
        rad = ob.radius[order][..., None] / L
        parts.append(jnp.where(ok[..., None], jnp.concatenate([rel_o, rad], -1), 0.0).reshape(n, -1))
    if n > 1:
        roll = (np.arange(n)[:, None] + np.arange(1, n)[None, :]) % n
        parts.append(((tip[roll] - tip[:, None]) / L).reshape(n, -1))
        if cfg.obs_neighbour_closest:
            parts.append(closest_nodes(s.rod.x, roll, L))
    parts.append(jnp.eye(n, dtype=tip.dtype))
    if cfg.topology.aware:
        parts.append(_topo_block(s.topo, n, cfg.topology.c1))
    return jnp.concatenate(parts, axis=-1).astype(jnp.float32)


def closest_nodes(x: jax.Array, roll: np.ndarray, length: float) -> jax.Array:
    """(N, 5 (N - 1)): for arm j and each other arm m = roll[j, i], the closest pair of nodes
    (a on arm j, b on arm m) of the centrelines ``x`` (N, n_nodes, 3) in m: (x_m,b - x_j,a) /
    ``length`` (3), a / (n_nodes - 1), b / (n_nodes - 1). Ties go to the lowest a, then b."""
    n, nn = x.shape[0], x.shape[1]
    diff = x[roll][:, :, None, :, :] - x[:, None, :, None, :]  # (N, N-1, a, b, 3): x_m,b - x_j,a
    d2 = jnp.sum(diff * diff, axis=-1).reshape(n, n - 1, nn * nn)
    ab = jnp.argmin(d2, axis=-1)
    a, b = ab // nn, ab % nn
    rel = jnp.take_along_axis(diff.reshape(n, n - 1, nn * nn, 3), ab[..., None, None], axis=2)[:, :, 0] / length
    pos = jnp.stack([a, b], axis=-1).astype(x.dtype) / (nn - 1)
    return jnp.concatenate([rel, pos], axis=-1).reshape(n, -1)


def global_size(n_arms: int, n_targets: int, n_nodes: int, obs_nodes: int, n_obstacles: int, aware: bool) -> int:
    """Length of the global state vector (``n_obstacles``: sphere slots of the layout)."""
    k = len(node_indices(n_nodes, obs_nodes))
    size = 6 * k * n_arms + 3 * n_targets + 2 * n_targets + n_arms * (n_targets + 1) + n_arms + 4 * n_obstacles + 2
    return size + (n_arms * (n_arms - 1) // 2 + n_arms + 5 if aware else 0)


def global_state(env, s) -> jax.Array:
    """Global state for centralised critics: all arms' subsampled shapes and velocities, the
    targets, per task its progress fraction and ready flag, the allocation one-hot, the arms'
    held flags, every obstacle slot (world-frame centre / L, radius / L; zeros when
    inactive), time left (0 without ``obs_time_left``), the schedule-phase fraction, and with ``topology.aware`` the upper
    triangle of Lk, all Wr, |Br|, TP and status."""
    p, cfg = env.p, env.cfg
    from tamarl_jax.envs import tasks as T

    L = p.length
    idx = node_indices(p.n_nodes, cfg.obs_nodes)
    shape = (s.rod.x[:, idx] - s.rod.base.position[:, None]).reshape(-1) / L
    vel = s.rod.v[:, idx].reshape(-1) / p.v_max
    targets = s.layout.targets.reshape(-1) / L
    prog = T.progress(s.tasks, env.spec)
    ready = T.ready_mask(s.tasks, env.spec).astype(jnp.float32)
    alloc = jax.nn.one_hot(s.tasks.assignment + 1, cfg.n_targets + 1).reshape(-1)
    left = (1.0 - s.tasks.t / cfg.schedule.time_window) if cfg.obs_time_left else jnp.zeros(())
    phase = schedule_phase(env, s)
    ob = s.layout.obstacles
    obst = jnp.where(ob.active[:, None], jnp.concatenate([ob.center, ob.radius[:, None]], -1) / L, 0.0)
    parts = [shape, vel, targets, prog, ready, alloc, s.held.astype(jnp.float32), obst,
             jnp.asarray(left)[None], jnp.asarray(phase)[None]]
    if cfg.topology.aware:
        iu = np.triu_indices(p.n_arms, 1)
        topo = s.topo
        parts += [topo.lk[iu], topo.wr, jnp.tanh(topo.braid_length / cfg.topology.c1)[None],
                  (topo.tp / (1.0 + topo.tp))[None], jax.nn.one_hot(topo.status, 3)]
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in parts])

