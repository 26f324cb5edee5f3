"""tamarl-jax: topology-aware multi-agent RL of soft continuum arms, in pure JAX.

Notation from the paper (Topology-Driven Anti-Entanglement Control for Soft Robots):

- Lk_jk: Gauss linking number between the centrelines of arms j and k (open chains: real-valued).
- Wr_j: writhe of arm j's centreline (Gauss self-linking integral, adjacent segments excluded).
- |Br|: length of the braid word of the arms' reference-point motion after simplification.
- TP: the topological risk score of eq. 21 (not the task progress vector, which the code calls
  ``progress``).
"""

__version__ = "0.1.0"


def make_env(name: str = "simple", **overrides):
    """The maintenance environment of scenario ``name``; see ``tamarl_jax.envs.make_env``."""
    from tamarl_jax.envs import make_env as _make_env

    return _make_env(name, **overrides)
