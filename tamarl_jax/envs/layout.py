"""Per-episode layouts: arm mounts, target points and spherical obstacles, sampled in JAX.

Mounts sit on a regular grid (spacing ``mount_spacing`` m) on the top face z = 0 of the
workspace box, arms hanging down. Each target is a static equilibrium tip position of a randomly
chosen arm (an entry of the reach table, envs/reach.py, turned to a random azimuth about the
mount) moved by a uniform jitter of at most ``target_jitter`` m per axis, so every target is
reachable by construction. A fraction ``target_cross`` of them is turned towards a neighbour's
mount instead of a uniform azimuth and drawn from the table entries that reach past that mount
(work points beside or behind another arm) (the scripted-controller test checks it in the full dynamics). Obstacles are placed by vectorised rejection
sampling: each takes the first of ``_CANDIDATES`` uniform candidates in the box that keeps its
clearance from every straight hanging arm, every target and every obstacle placed before it. An
obstacle with no valid candidate is left inactive and counted in ``n_dropped``, never silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tamarl_jax.envs.config import EnvConfig
from tamarl_jax.envs.reach import ReachTable
from tamarl_jax.physics import Obstacles, Workspace

_CANDIDATES = 64


@struct.dataclass
class Layout:
    """One episode's geometry: ``mounts`` (N, 3) m, ``targets`` (K, 3) m, ``obstacles`` (spheres),
    ``workspace`` box, and ``n_dropped`` () int32 obstacles that found no valid place."""

    mounts: jax.Array
    targets: jax.Array
    obstacles: Obstacles
    workspace: Workspace
    n_dropped: jax.Array


def mount_positions(cfg: EnvConfig) -> np.ndarray:
    """(N, 3) mount positions on a centred grid of ceil(sqrt(N)) columns on z = 0 (m)."""
    n = cfg.n_arms
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    xs = (np.arange(cols) - (cols - 1) / 2) * cfg.mount_spacing
    ys = (np.arange(rows) - (rows - 1) / 2) * cfg.mount_spacing
    return np.array([[x, y, 0.0] for y in ys for x in xs])[:n]


def workspace_box(cfg: EnvConfig, arm_length_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the workspace: the mount grid plus a margin of 0.7 arm lengths around it, from
    the top face z = 0 down to 1.3 maximal arm lengths (m)."""
    m = mount_positions(cfg)
    margin = 0.7 * arm_length_max
    lo = np.array([m[:, 0].min() - margin, m[:, 1].min() - margin, -1.3 * arm_length_max])
    hi = np.array([m[:, 0].max() + margin, m[:, 1].max() + margin, 0.0])
    return lo, hi


def _segment_distance(points, top, bottom_z):
    """Distance (m) from points (..., 3) to vertical segments from ``top`` (N, 3) down to z = bottom_z."""
    z = jnp.clip(points[..., None, 2], bottom_z, top[:, 2])
    d = points[..., None, :] - jnp.concatenate([top[:, :2], jnp.zeros_like(top[:, :1])], -1)
    d = d.at[..., 2].set(points[..., None, 2] - z)
    return jnp.sqrt(jnp.sum(d * d, -1))


def n_obstacle_slots(cfg) -> int:
    """Sphere slots of a layout: ``obstacles.count`` (at least ``obs_obstacles`` and 1), of which
    the placed ones are ``active``."""
    return max(cfg.obstacles.count, cfg.obs_obstacles, 1)


def neighbours(cfg: EnvConfig) -> np.ndarray:
    """(N, N) bool: mounts within 1.5 ``mount_spacing`` of each other (diagonal False)."""
    m = mount_positions(cfg)
    d = np.linalg.norm(m[:, None] - m[None], axis=-1)
    return (d <= 1.5 * cfg.mount_spacing) & ~np.eye(cfg.n_arms, dtype=bool)


def _cross_targets(cfg, key, mounts, which, ang, entry, table):
    """Azimuths and table entries with a fraction ``target_cross`` of the targets turned towards a
    random neighbour of their arm (+- ``target_cross_spread`` rad) and reaching past its mount."""
    adj = jnp.asarray(neighbours(cfg))
    k = which.shape[0]
    ka, kb, kc, kd = jax.random.split(key, 4)
    nb = jax.random.categorical(ka, jnp.where(adj[which], 0.0, -jnp.inf))
    u = mounts[nb] - mounts[which]
    cross_ang = jnp.arctan2(u[:, 1], u[:, 0]) + jax.random.uniform(
        kb, (k,), minval=-cfg.target_cross_spread, maxval=cfg.target_cross_spread)
    far = table.radial >= cfg.mount_spacing
    far = jnp.where(jnp.any(far), far, jnp.ones_like(far))
    cross_entry = jax.random.choice(kc, table.radial.shape[0], (k,), p=far / jnp.sum(far))
    cross = (jax.random.uniform(kd, (k,)) < cfg.target_cross) & jnp.any(adj[which], axis=-1)
    return jnp.where(cross, cross_ang, ang), jnp.where(cross, cross_entry, entry)


def sample_layout(cfg: EnvConfig, key: jax.Array, table: ReachTable, arm_radius: float, arm_length: float,
                  arm_length_max: float) -> Layout:
    """Random layout for one episode (jit / vmap over ``key``)."""
    mounts = jnp.asarray(mount_positions(cfg), jnp.float32)
    lo, hi = (jnp.asarray(v, jnp.float32) for v in workspace_box(cfg, arm_length_max))
    k_t, k_o = jax.random.split(key)
    kk = jax.random.split(k_t, 4)
    n, k = cfg.n_arms, cfg.n_targets
    which = jax.random.choice(kk[0], n, (k,), replace=k > n)
    ang = jax.random.uniform(kk[1], (k,), minval=0.0, maxval=2 * jnp.pi)
    entry = jax.random.randint(kk[2], (k,), 0, table.radial.shape[0])
    if cfg.target_cross > 0:
        ang, entry = _cross_targets(cfg, jax.random.fold_in(k_t, 1), mounts, which, ang, entry, table)
    rad, depth = table.radial[entry], table.depth[entry]
    jitter = jax.random.uniform(kk[3], (k, 3), minval=-cfg.target_jitter, maxval=cfg.target_jitter)
    targets = mounts[which] + jnp.stack([rad * jnp.cos(ang), rad * jnp.sin(ang), -depth], -1) + jitter

    o = cfg.obstacles
    n_obs = n_obstacle_slots(cfg)
    keys = jax.random.split(k_o, n_obs)

    def place(placed, inp):
        i, kc = inp
        ka, kb = jax.random.split(kc)
        cand = jax.random.uniform(ka, (_CANDIDATES, 3), minval=lo, maxval=hi)
        r = jax.random.uniform(kb, (_CANDIDATES,), minval=o.radius_min, maxval=o.radius_max)
        centers, radii, active = placed
        d_arm = jnp.min(_segment_distance(cand, mounts, -arm_length), axis=-1)
        d_tgt = jnp.min(jnp.linalg.norm(cand[:, None] - targets[None], axis=-1), axis=-1)
        d_obs = jnp.linalg.norm(cand[:, None] - centers[None], axis=-1) - radii[None]
        d_obs = jnp.min(jnp.where(active[None], d_obs, jnp.inf), axis=-1)
        inside = jnp.all((cand - r[:, None] >= lo) & (cand + r[:, None] <= hi), axis=-1)
        ok = inside & (d_arm >= r + arm_radius + o.clearance)
        ok &= (d_tgt >= r + o.clearance + cfg.target_tolerance) & (d_obs >= r + o.clearance)
        ok &= i < o.count
        first = jnp.argmax(ok)
        found = ok[first]
        centers = centers.at[i].set(jnp.where(found, cand[first], 0.0))
        radii = radii.at[i].set(jnp.where(found, r[first], 0.0))
        active = active.at[i].set(found)
        return (centers, radii, active), (i < o.count) & ~found

    init = (jnp.zeros((n_obs, 3)), jnp.zeros((n_obs,)), jnp.zeros((n_obs,), bool))
    (centers, radii, active), dropped = jax.lax.scan(place, init, (jnp.arange(n_obs), keys))
    return Layout(
        mounts=mounts,
        targets=targets,
        obstacles=Obstacles(center=centers, radius=radii, active=active),
        workspace=Workspace(lo=lo, hi=hi),
        n_dropped=jnp.sum(dropped).astype(jnp.int32),
    )
