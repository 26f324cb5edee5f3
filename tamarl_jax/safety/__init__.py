"""The safety layer (the safe action replacement of the paper "Topology-Driven Anti-Entanglement
Control for Soft Robots", Section 4.2, acting on its risk score TP of eq. 21): a differentiable
projection of the arms' proposed joint action onto a linearised topological-risk constraint and
the action box, with its risk gradient from the rod dynamics and the Gauss integrals.

``SafetyConfig`` (modes off / monitor / active), ``make_layer(env, cfg)``, the projections
(``project_halfspace``, ``project_qp``) and the risk model (``risk.linearise``).
"""

from tamarl_jax.safety.config import CONSTRAINTS, MODES, SafetyConfig
from tamarl_jax.safety.layer import SafetyInfo, make_layer, safety_metrics
from tamarl_jax.safety.project import Projection, project_halfspace, project_qp

__all__ = ["CONSTRAINTS", "MODES", "Projection", "SafetyConfig", "SafetyInfo", "make_layer",
           "project_halfspace", "project_qp", "safety_metrics"]
