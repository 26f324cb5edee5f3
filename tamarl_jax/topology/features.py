"""S_topo: the topology-aware part of the state, computed from arm centrelines in one call."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.topology.gauss import linking_and_writhe
from tamarl_jax.topology.risk import TopoConfig, entangled_pairs, is_entangled, topo_risk, topo_status


@struct.dataclass
class TopoFeatures:
    """Topology of one environment at one step.

    lk: (N, N) open-chain linking numbers Lk_jk, zero diagonal. wr: (N,) writhes Wr_j.
    braid_length: () int32 |Br|. tp: () risk score TP (eq. 21). status: () int32
    SAFE / WARNING / ENTANGLED. entangled: () bool I_entangled. pairs: (N, N) bool entangled pairs.
    """

    lk: jax.Array
    wr: jax.Array
    braid_length: jax.Array
    tp: jax.Array
    status: jax.Array
    entangled: jax.Array
    pairs: jax.Array


def topo_features(
    arms: jax.Array,
    braid_length: jax.Array,
    cfg: TopoConfig = TopoConfig(),
    *,
    method: str = "exact",
    prev_pairs=None,
) -> TopoFeatures:
    """Lk matrix, writhes, TP, status and entanglement of arms (N, M, 3) given |Br|;
    ``prev_pairs`` (N, N), the previous step's entangled pairs, applies ``cfg.lk_release``."""
    lk, wr = linking_and_writhe(arms, method=method)
    br = jnp.asarray(braid_length, jnp.int32)
    return TopoFeatures(
        lk=lk,
        wr=wr,
        braid_length=br,
        tp=topo_risk(lk, br, cfg, prev_pairs),
        status=topo_status(lk, br, cfg, prev_pairs),
        entangled=is_entangled(lk, br, cfg, prev_pairs),
        pairs=entangled_pairs(lk, cfg, prev_pairs),
    )
