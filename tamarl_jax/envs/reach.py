"""Reachable tip positions of one arm: a table of static equilibria under held commands.

Every section gets the same command: bend magnitude b (fraction of kappa_max) towards one
horizontal direction and extension e in [-1, 1]. Gravity makes the shape far from a circular
arc, so the table is measured on the rod model itself: each command is held for ``settle_s``
simulated seconds from the straight hanging arm (contact-free) and the tip position is averaged
over the last 20% of that time, which removes the residual sway. By the axial symmetry of a
hanging arm, bending towards azimuth phi rotates the tip about the vertical axis through the
mount, so a table over (b, e) gives the whole reachable set: radial offset r(b, e) and depth
d(b, e) below the mount, in m.

Settling the table compiles and runs the rod model (about half a minute on a 2-core CPU), once
per arm model and process. The settled shapes are also kept on disk, in ``TAMARL_CACHE_DIR``
(default ``$XDG_CACHE_HOME/tamarl_jax`` or ``~/.cache/tamarl_jax``; an empty value turns the disk
cache off), under a key of the arm model, the settling time, the command grid, the float width,
the backend, the JAX and jaxlib versions, ``XLA_FLAGS`` (less the host device count) and the
source of the rod model and of this module, so a change to any of them computes the table
afresh. A file is written whole and renamed into place; one that cannot be read, or holds a
table of the wrong shape, is recomputed and replaced.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import pathlib
import tempfile
import warnings
import zipfile

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
from flax import struct

from tamarl_jax import physics as P

BENDS = (0.15, 0.3, 0.45, 0.6, 0.75)
EXTENSIONS = (-1.0, -0.5, 0.0, 0.5, 1.0)


@struct.dataclass
class ReachTable:
    """``bend`` (R,), ``extension`` (R,) commands; ``radial`` (R,) and ``depth`` (R,) tip offsets [m];
    ``shape`` (R, M, 3) the settled centreline relative to the mount [m], bent towards +x."""

    bend: jax.Array
    extension: jax.Array
    radial: jax.Array
    depth: jax.Array
    shape: jax.Array


def disk_to_square(u: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Inverse of the elliptical grid map used by physics.action_to_command: the action pair
    (a_x, a_y) in [-1, 1]^2 whose normalised curvature is the disk point (u, v), u^2 + v^2 <= 1."""
    s2 = 2.0 * np.sqrt(2.0)
    t = 2.0 + u * u - v * v
    w = 2.0 - u * u + v * v
    ax = 0.5 * jnp.sqrt(jnp.maximum(t + s2 * u, 0.0)) - 0.5 * jnp.sqrt(jnp.maximum(t - s2 * u, 0.0))
    ay = 0.5 * jnp.sqrt(jnp.maximum(w + s2 * v, 0.0)) - 0.5 * jnp.sqrt(jnp.maximum(w - s2 * v, 0.0))
    return ax, ay


def bend_action(p: P.RodParams, bend, extension, azimuth) -> jax.Array:
    """(action_size,) action bending every section by ``bend`` towards world azimuth ``azimuth``
    (rad, from +x) with extension ``extension``, for an arm hanging from ``hanging_bases``
    (whose curvature kappa_x bends the tip towards +y and kappa_y towards +x)."""
    u, v = bend * jnp.sin(azimuth), bend * jnp.cos(azimuth)
    ax, ay = disk_to_square(u, v)
    sec = jnp.stack([ax, ay, jnp.zeros_like(ax), jnp.asarray(extension, ax.dtype)])
    return jnp.tile(sec, p.n_sections)


def reach_table(p: P.RodParams, settle_s: float = 4.0) -> ReachTable:
    """The reachable-set table of one arm of ``p`` (computed once per arm model, on the host)."""
    return _single_arm_table(dataclasses.replace(p, n_arms=1), settle_s)


def cache_dir() -> pathlib.Path | None:
    """The reach tables' disk cache: ``TAMARL_CACHE_DIR``, default ``~/.cache/tamarl_jax``; None
    when the variable is set to an empty string. Without the variable: ``$XDG_CACHE_HOME/tamarl_jax``
    where that is set, else ``~/.cache/tamarl_jax``, and None where no home directory is known."""
    d = os.environ.get("TAMARL_CACHE_DIR")
    if d is None:
        root = os.environ.get("XDG_CACHE_HOME")
        if not root:
            home = os.path.expanduser("~")
            if home == "~":
                return None
            root = os.path.join(home, ".cache")
        d = os.path.join(root, "tamarl_jax")
    return pathlib.Path(d) if d else None


def _cache_key(q: P.RodParams, settle_s: float) -> str:
    """Digest of everything the settled shapes depend on (see the module docstring)."""
    h = hashlib.sha256()
    # the compiled settle's rounding depends on the backend, the compiler and its flags; the
    # number of host devices does not change it (the settle runs on one device)
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if not f.startswith("--xla_force_host_platform_device_count"))
    compiler = (jax.default_backend(), jax.__version__, jaxlib.__version__, flags)
    h.update(repr((q, float(settle_s), BENDS, EXTENSIONS, bool(jax.config.jax_enable_x64), compiler)).encode())
    sources = sorted(pathlib.Path(P.__file__).parent.glob("*.py")) + [pathlib.Path(__file__)]
    for f in sources:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:32]


def _load(path: pathlib.Path) -> np.ndarray | None:
    """The shapes stored at ``path``, or None for a file that is not a whole, readable table."""
    try:
        with np.load(path) as f:
            return np.array(f["shapes"])
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


_WARNED = []


def _store(path: pathlib.Path, shapes: np.ndarray) -> None:
    """Write ``shapes`` to ``path`` atomically (a temporary file renamed into place, mode 0644). A
    cache that cannot be written costs only the next process's settle: it is reported once per
    process as a warning and otherwise left alone."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, shapes=shapes)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        if not _WARNED:
            _WARNED.append(path.parent)
            warnings.warn(f"reach-table cache {path.parent} could not be written ({e}); set TAMARL_CACHE_DIR to a "
                          "writable directory, or to an empty value to turn the cache off", stacklevel=3)
    finally:
        if tmp is not None:  # the write failed part-way: drop the partial file if it is still there
            with contextlib.suppress(OSError):
                os.remove(tmp)


@functools.lru_cache(maxsize=None)
def _single_arm_table(q: P.RodParams, settle_s: float) -> ReachTable:
    where = cache_dir()
    path = where / f"reach-{_cache_key(q, settle_s)}.npz" if where is not None else None
    shapes = _load(path) if path is not None and path.exists() else None
    if shapes is None or shapes.shape != (len(BENDS) * len(EXTENSIONS), q.n_nodes, 3):
        shapes = _settle_shapes(q, settle_s)
        if path is not None:
            _store(path, shapes)
    b, e = np.meshgrid(np.asarray(BENDS), np.asarray(EXTENSIONS), indexing="ij")
    tips = shapes[:, -1]
    return ReachTable(bend=jnp.asarray(b.ravel(), jnp.float32), extension=jnp.asarray(e.ravel(), jnp.float32),
                      radial=jnp.asarray(np.hypot(tips[:, 0], tips[:, 1]), jnp.float32),
                      depth=jnp.asarray(-tips[:, 2], jnp.float32), shape=jnp.asarray(shapes, jnp.float32))


def _settle_shapes(q: P.RodParams, settle_s: float) -> np.ndarray:
    """(R, M, 3) settled centrelines [m] relative to the mount, one per (bend, extension) command
    of the grid (bend outer), each the mean over the last 20 % of ``settle_s`` simulated seconds."""
    base = P.hanging_bases(jnp.zeros((1, 3)))
    ws = P.Workspace(lo=jnp.full((3,), -1e3), hi=jnp.full((3,), 1e3))
    obst = P.Obstacles.empty(1)
    s0 = P.init_state(q, base)
    n_steps = max(5, int(round(settle_s / P.control_dt(q))))
    tail = max(1, n_steps // 5)
    b, e = np.meshgrid(np.asarray(BENDS), np.asarray(EXTENSIONS), indexing="ij")
    b, e = b.ravel(), e.ravel()
    actions = jax.vmap(lambda bb, ee: bend_action(q, bb, ee, 0.0))(jnp.asarray(b, jnp.float32), jnp.asarray(e, jnp.float32))

    def settle(a):
        def body(s, _):
            s, _ = P.step(q, s, a[None], obst, ws)
            return s, s.x[0]

        _, xs = jax.lax.scan(body, s0, None, length=n_steps)
        return jnp.mean(xs[-tail:], axis=0)

    return np.asarray(jax.jit(jax.vmap(settle))(actions))


def inverse(table: ReachTable, radial, depth) -> tuple[jax.Array, jax.Array]:
    """(bend, extension) of the table entry whose tip is nearest to (radial, depth) m."""
    d = (table.radial - radial[..., None]) ** 2 + (table.depth - depth[..., None]) ** 2
    i = jnp.argmin(d, axis=-1)
    return table.bend[i], table.extension[i]


def predicted_shape(table: ReachTable, mount: jax.Array, target: jax.Array) -> jax.Array:
    """(M, 3) static centreline [m] of an arm mounted at ``mount`` (3,) holding the table command
    nearest ``target`` (3,) (the command ``scripted.reach_policy`` starts from), turned to the
    target's azimuth."""
    rel = target - mount
    d = (table.radial - jnp.hypot(rel[0], rel[1])) ** 2 + (table.depth + rel[2]) ** 2
    x = table.shape[jnp.argmin(d)]
    tip = x[-1]
    phi = jnp.arctan2(rel[1], rel[0]) - jnp.arctan2(tip[1], tip[0])
    c, s = jnp.cos(phi), jnp.sin(phi)
    xy = jnp.stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1]], -1)
    return mount + jnp.concatenate([xy, x[:, 2:]], -1)


def reach_error(table: ReachTable, mounts: jax.Array, points: jax.Array) -> jax.Array:
    """(K, N) distance [m] in the (radial, depth) plane from each point (K, 3) to the nearest
    table tip of each arm mounted at ``mounts`` (N, 3): how far the point lies off the arm's
    reachable set (0 for a table tip)."""
    rel = points[:, None, :] - mounts[None, :, :]
    radial = jnp.hypot(rel[..., 0], rel[..., 1])
    d = (table.radial - radial[..., None]) ** 2 + (table.depth + rel[..., 2:3]) ** 2
    return jnp.sqrt(jnp.min(d, axis=-1))
