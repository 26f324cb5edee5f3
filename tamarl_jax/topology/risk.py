"""Topological risk score TP (eq. 21), status, dynamic discount (eq. 28), concurrency (eq. 27).

TP(s) = a1 * max_jk |Lk_jk| + a2 * tanh(|Br| / c1) + a3 * I_entangled(s)

with Lk the open-chain linking matrix of the arms, |Br| the simplified braid length and
I_entangled = 1 when at least one pair is entangled. A pair (j, k) is entangled when
|Lk_jk| >= ``lk_entangled`` (default 0.5: wrapped by at least half a turn), or, if
``br_entangled`` is set, when the whole braid has |Br| >= br_entangled. With ``lk_release``
set and the previous step's entangled pairs given, a pair stays entangled until its |Lk| falls
below lk_release (hysteresis: a wrap hovering at the threshold is one event, not many). The
status is ENTANGLED when I_entangled = 1, else WARNING when TP >= ``tp_warning``, else SAFE.
"""

from __future__ import annotations

import math
from typing import Optional

import chex
import jax
import jax.numpy as jnp
from flax import struct

SAFE, WARNING, ENTANGLED = 0, 1, 2
STATUS_NAMES = ("SAFE", "WARNING", "ENTANGLED")


def _require(cond: bool, field: str, allowed: str, value) -> None:
    if not cond:
        raise ValueError(f"TopoConfig.{field} must be {allowed}, got {value!r}")


@struct.dataclass
class TopoConfig:
    """Static parameters of the risk score (Table 3 defaults) and of the status thresholds.

    a1, a2, a3: weights alpha_1..alpha_3 of eq. 21. c1: braid-length scale of eq. 21 (letters).
    lk_entangled: |Lk| at or above which a pair counts as entangled. lk_release: optional |Lk|
    below which an entangled pair is released (None: no hysteresis). tp_warning: TP at or above
    which the status is WARNING. br_entangled: optional |Br| at or above which the state counts
    as entangled (None: braid length never decides entanglement). gammas: discounts for SAFE,
    WARNING, ENTANGLED (eq. 28). n_min, n_max, alpha: parameters of eq. 27.
    """

    a1: float = struct.field(pytree_node=False, default=1.0)
    a2: float = struct.field(pytree_node=False, default=1.0)
    a3: float = struct.field(pytree_node=False, default=5.0)
    c1: float = struct.field(pytree_node=False, default=10.0)
    lk_entangled: float = struct.field(pytree_node=False, default=0.5)
    lk_release: Optional[float] = struct.field(pytree_node=False, default=None)
    tp_warning: float = struct.field(pytree_node=False, default=0.3)
    br_entangled: Optional[int] = struct.field(pytree_node=False, default=None)
    gammas: tuple = struct.field(pytree_node=False, default=(0.99, 0.95, 0.90))
    n_min: int = struct.field(pytree_node=False, default=1)
    n_max: int = struct.field(pytree_node=False, default=4)
    alpha: float = struct.field(pytree_node=False, default=0.1)

    def __post_init__(self):
        for f in ("a1", "a2", "a3"):
            v = getattr(self, f)
            _require(isinstance(v, (int, float)) and v >= 0 and math.isfinite(v), f, ">= 0", v)
        _require(self.c1 > 0 and math.isfinite(self.c1), "c1", "> 0", self.c1)
        _require(0 < self.lk_entangled < 10, "lk_entangled", "in (0, 10)", self.lk_entangled)
        _require(self.lk_release is None or 0 < self.lk_release <= self.lk_entangled, "lk_release",
                 f"None or in (0, lk_entangled = {self.lk_entangled}]", self.lk_release)
        _require(self.tp_warning > 0, "tp_warning", "> 0", self.tp_warning)
        _require(
            self.br_entangled is None or (isinstance(self.br_entangled, int) and self.br_entangled >= 1),
            "br_entangled",
            "None or an int >= 1",
            self.br_entangled,
        )
        _require(
            len(self.gammas) == 3 and all(0 < g <= 1 for g in self.gammas),
            "gammas",
            "three discounts in (0, 1] for SAFE, WARNING, ENTANGLED",
            self.gammas,
        )
        _require(isinstance(self.n_min, int) and self.n_min >= 0, "n_min", "an int >= 0", self.n_min)
        _require(
            isinstance(self.n_max, int) and self.n_max >= max(self.n_min, 1),
            "n_max",
            f"an int >= max(n_min, 1) = {max(self.n_min, 1)}",
            self.n_max,
        )
        _require(self.alpha >= 0 and math.isfinite(self.alpha), "alpha", ">= 0", self.alpha)


def entangled_pairs(lk: jax.Array, cfg: TopoConfig = TopoConfig(), prev_pairs: Optional[jax.Array] = None) -> jax.Array:
    """(N, N) bool, pairs with |Lk_jk| >= lk_entangled (diagonal False); with ``lk_release`` and
    the previous step's pairs ``prev_pairs`` (N, N), also the pairs entangled before whose |Lk|
    is still >= lk_release."""
    chex.assert_rank(lk, 2)
    n = lk.shape[0]
    ent = jnp.abs(lk) >= cfg.lk_entangled
    if cfg.lk_release is not None and prev_pairs is not None:
        chex.assert_shape(prev_pairs, lk.shape)
        ent = ent | (prev_pairs & (jnp.abs(lk) >= cfg.lk_release))
    return ent & ~jnp.eye(n, dtype=bool)


def is_entangled(lk: jax.Array, braid_length: jax.Array, cfg: TopoConfig = TopoConfig(),
                 prev_pairs: Optional[jax.Array] = None) -> jax.Array:
    """() bool, I_entangled: any pair entangled by Lk (with hysteresis, see ``entangled_pairs``),
    or |Br| >= br_entangled when set."""
    ent = jnp.any(entangled_pairs(lk, cfg, prev_pairs))
    if cfg.br_entangled is not None:
        ent = ent | (braid_length >= cfg.br_entangled)
    return ent


def topo_risk(lk: jax.Array, braid_length: jax.Array, cfg: TopoConfig = TopoConfig(),
              prev_pairs: Optional[jax.Array] = None) -> jax.Array:
    """TP of eq. 21 from the linking matrix (N, N) and |Br| (scalar); dimensionless, >= 0."""
    chex.assert_rank(lk, 2)
    max_lk = jnp.max(jnp.abs(lk))
    br = jnp.asarray(braid_length, lk.dtype)
    ent = is_entangled(lk, braid_length, cfg, prev_pairs).astype(lk.dtype)
    return cfg.a1 * max_lk + cfg.a2 * jnp.tanh(br / cfg.c1) + cfg.a3 * ent


def topo_status(
    lk: jax.Array, braid_length: jax.Array, cfg: TopoConfig = TopoConfig(), prev_pairs: Optional[jax.Array] = None
) -> jax.Array:
    """() int32 status: SAFE (0), WARNING (1) or ENTANGLED (2)."""
    tp = topo_risk(lk, braid_length, cfg, prev_pairs)
    ent = is_entangled(lk, braid_length, cfg, prev_pairs)
    return jnp.where(ent, ENTANGLED, jnp.where(tp >= cfg.tp_warning, WARNING, SAFE)).astype(
        jnp.int32
    )


def dynamic_discount(status: jax.Array, cfg: TopoConfig = TopoConfig()) -> jax.Array:
    """gamma of eq. 28 for a status (any shape of int): 0.99 / 0.95 / 0.90 by default."""
    return jnp.asarray(cfg.gammas, jnp.float32)[jnp.clip(status, SAFE, ENTANGLED)]


def n_concurrent(braid_length: jax.Array, cfg: TopoConfig = TopoConfig()) -> jax.Array:
    """Arms allowed to work at once, eq. 27: max(N_min, floor(N_max / (1 + alpha |Br|)))."""
    br = jnp.asarray(braid_length, jnp.float32)
    n = jnp.floor(cfg.n_max / (1.0 + cfg.alpha * br)).astype(jnp.int32)
    return jnp.maximum(cfg.n_min, n)
