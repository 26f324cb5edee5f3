"""The safety layer (SPEC section 5): a differentiable projection of the arms' proposed joint
action onto a linearised topological-risk constraint and the action box, with its risk gradient
from the rod dynamics and the Gauss integrals.

``SafetyConfig`` (modes off / monitor / active), ``make_layer(env, cfg)``, the projections
(``project_halfspace``, ``project_qp``) and the risk model (``risk.linearise``).
"""

from tamarl_jax.safety.config import CONSTRAINTS, MODES, SafetyConfig, SafetyConfigError
from tamarl_jax.safety.layer import SafetyInfo, make_layer, safety_metrics
from tamarl_jax.safety.project import Projection, project_halfspace, project_qp

__all__ = ["CONSTRAINTS", "MODES", "Projection", "SafetyConfig", "SafetyConfigError", "SafetyInfo", "make_layer",
           "project_halfspace", "project_qp", "safety_metrics"]
