"""tamarl-jax: topology-aware multi-agent RL of soft continuum arms, in pure JAX.

Notation from the paper (Topology-Driven Anti-Entanglement Control for Soft Robots):

- Lk_jk: Gauss linking number between the centrelines of arms j and k (open chains: real-valued).
- Wr_j: writhe of arm j's centreline (Gauss self-linking integral, adjacent segments excluded).
- |Br|: length of the braid word of the arms' reference-point motion after simplification.
- TP: the topological risk score of eq. 21 (not the task progress vector, which the code calls
  ``progress``).
"""

import contextlib
import io

__version__ = "0.1.0"


def _import_brax_env_base() -> None:
    """Import brax's ``Env`` base once, dropping the two lines mujoco-mjx prints to stdout when
    its optional NVIDIA Warp backend is not installed (this package never uses it); anything
    else printed during the import is passed on."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        import brax.envs.base  # noqa: F401
    rest = [line for line in buf.getvalue().splitlines()
            if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:"))]
    if rest:
        print("\n".join(rest))


_import_brax_env_base()


def make_env(name: str = "simple", **overrides):
    """The maintenance environment of scenario ``name``; see ``tamarl_jax.envs.make_env``."""
    from tamarl_jax.envs import make_env as _make_env

    return _make_env(name, **overrides)
