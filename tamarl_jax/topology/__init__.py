"""Topology of arm centrelines: Gauss linking number Lk, writhe Wr, braid words |Br|, risk TP.

Pure JAX, jit / vmap / grad safe, float32 by default. ``braid_reference`` holds the exact (plain
Python) Garside normal form used to check the jitted braid scanner.
"""

from tamarl_jax.topology.braid import (
    BraidState,
    braid_init,
    generic_angle,
    braid_update,
    projection_axes,
    push_letter,
    scan_braid,
    word,
)
from tamarl_jax.topology.features import TopoFeatures, topo_features
from tamarl_jax.topology.gauss import (
    linking_and_writhe,
    linking_matrix,
    linking_number,
    writhe,
    writhes,
)
from tamarl_jax.topology.risk import (
    ENTANGLED,
    SAFE,
    STATUS_NAMES,
    WARNING,
    TopoConfig,
    dynamic_discount,
    entangled_pairs,
    is_entangled,
    n_concurrent,
    topo_risk,
    topo_status,
)

__all__ = [
    "BraidState", "braid_init", "braid_update", "generic_angle", "projection_axes", "push_letter", "scan_braid",
    "word", "TopoFeatures", "topo_features", "linking_and_writhe", "linking_matrix",
    "linking_number", "writhe", "writhes", "ENTANGLED", "SAFE", "STATUS_NAMES", "WARNING",
    "TopoConfig", "dynamic_discount", "entangled_pairs", "is_entangled", "n_concurrent",
    "topo_risk", "topo_status",
]
