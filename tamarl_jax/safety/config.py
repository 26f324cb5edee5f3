"""Static configuration of the safety layer (validated at construction)."""

from __future__ import annotations

import dataclasses
from typing import Optional

from tamarl_jax.checks import Checker, is_num

MODES = ("off", "monitor", "active")
CONSTRAINTS = ("tp", "pairs", "none")


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """The safety layer's settings.

    mode: "off" (no layer: nothing computed), "monitor" (the projection is computed and its
    would-be change recorded, the proposed action is executed unchanged) or "active" (the
    projected action is executed). constraint: "tp", one constraint on the action-dependent part
    of the risk score, a1 max_jk |Lk_jk(s')| <= tau, projected in closed form (the pair of largest
    predicted |Lk| defines the half-space); or "pairs", one constraint per arm pair,
    a1 |Lk_jk(s')| <= tau, projected by a QP. tau: the bound (dimensionless, in units of TP;
    with a1 = 1 a linking number), in (0, 10). epsilon: an agent-step counts as an intervention
    when the layer moves that arm's action by more than epsilon (max-norm, action units), in
    [0, 1). horizon: control steps of the lookahead that predicts s' (the action held), 1 to 8.
    barrier_rate: gamma of the discrete-time control-barrier condition h(s') >= (1 - gamma) h(s)
    on h = tau - r per pair, i.e. the bound on the predicted risk is r(s) + gamma (tau - r(s))
    with r(s) the pair's current a1 |Lk|: a pair may approach tau by at most the fraction gamma
    of its remaining margin per step (and must recede by that fraction of its excess when above
    tau); gamma = 1 is the plain bound r(s') <= tau. In (0, 1].
    backup_tau: the backup (recovery) stage, None (off) or a bound in (0, 10), default 0.4 (the
    release threshold of |Lk|; chosen on the blind controller, docs/safety.md): after the
    projection, both arms of every pair whose current risk a1 |Lk_jk(s)| is at or above
    backup_tau execute the backup action instead, straight at their shortest rest length (the
    idle pose), which the rate-limited command reaches within a few control steps and under
    which two hanging arms separate; the other arms keep the projected action. It acts on the
    measured state, so it still holds a pair whose drift the one-step linearisation can no
    longer stop.
    lookahead_contact: the lookahead includes arm and obstacle contact (as the environment
    does) or not (cheaper, arms pass through each other in the prediction). eval_monitor: with
    mode "off", evaluations still run the layer in monitor mode, so that every evaluation reports
    the intervention rate the layer would have had (baselines comparable with safe runs).
    """

    mode: str = "off"
    constraint: str = "tp"
    tau: float = 0.35
    epsilon: float = 1e-3
    horizon: int = 1
    barrier_rate: float = 1.0
    lookahead_contact: bool = True
    eval_monitor: bool = True
    backup_tau: Optional[float] = 0.4

    def __post_init__(self):
        need, num = Checker("safety", self).need, is_num

        need(self.mode in MODES, "mode", f"one of {list(MODES)}")
        need(self.constraint in CONSTRAINTS, "constraint", f"one of {list(CONSTRAINTS)}")
        need(num(self.tau) and 0 < self.tau < 10, "tau", "a number in (0, 10)")
        need(num(self.epsilon) and 0 <= self.epsilon < 1, "epsilon", "a number in [0, 1)")
        need(isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and 1 <= self.horizon <= 8,
             "horizon", "an integer in [1, 8]")
        need(num(self.barrier_rate) and 0 < self.barrier_rate <= 1, "barrier_rate", "a number in (0, 1]")
        need(isinstance(self.lookahead_contact, bool), "lookahead_contact", "true or false")
        need(isinstance(self.eval_monitor, bool), "eval_monitor", "true or false")
        need(self.backup_tau is None or (num(self.backup_tau) and 0 < self.backup_tau < 10), "backup_tau",
             "null (off) or a number in (0, 10)")
        need(self.constraint != "none" or self.backup_tau is not None, "backup_tau",
             'set (a number in (0, 10)) with constraint "none", which has no other stage')

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    @property
    def projects(self) -> bool:
        """The layer runs the lookahead and the projection ("tp" or "pairs")."""
        return self.constraint != "none"

    def for_evaluation(self) -> "SafetyConfig":
        """The config evaluations run: this one, or monitor mode where mode is off and
        ``eval_monitor`` is set."""
        if self.mode == "off" and self.eval_monitor:
            return dataclasses.replace(self, mode="monitor")
        return self
