"""The safety layer: the proposed joint action projected onto the linearised safe set.

For one environment state s and a proposed joint action a0 (N, A) in [-1, 1]:

1. the risk model (``safety.risk``) predicts r(a0), the pair risks a1 |Lk_jk| after the next
   ``horizon`` control steps, and their Jacobian J = dr/da, through the rod dynamics;
2. the action is projected onto {-1 <= a <= 1, r(a0) + J (a - a0) <= b} (``safety.project``:
   closed form for the single "tp" constraint, a QP for "pairs"), with the bound
   b = r(s) + gamma (tau - r(s)) of the discrete-time control-barrier condition on
   h = tau - r, where r(s) is the pair's current risk and gamma ``barrier_rate`` (gamma = 1: b =
   tau);
3. the backup stage (``backup_tau``, default 0.4; None turns it off): both arms of every pair whose current
   risk a1 |Lk_jk(s)| is at or above backup_tau take the backup action, straight at the
   shortest rest length (the idle pose), instead of the projected one. This is a simplex-style
   recovery controller on the measured state: it acts where the linearisation of one control
   step cannot stop a pair's drift any more (the pair is already close to tau and the box
   cannot meet the bound). Its output does not depend on the proposal, so the gradient of a
   backed-up arm's executed action with respect to the proposal is zero; the other arms keep
   the projection's gradient. With constraint "none" only this stage runs (no lookahead);
4. in "active" mode the executed action is returned, in "monitor" mode a0 is, and
   ``SafetyInfo`` records per arm whether it was (or would have been) moved by more than
   epsilon and by how much, and whether the backup acted.

``make_layer(env, cfg)`` -> layer(action (N, A), env_state) -> (action, SafetyInfo); jit- and
vmap-able (vmap it over a batch of environments), and differentiable in the action.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.safety.config import SafetyConfig
from tamarl_jax.safety.project import Projection, project_halfspace, project_qp
from tamarl_jax.physics.actuation import retract_action
from tamarl_jax.safety.risk import linearise, linearise_max, lookahead_params, pair_index, pair_linking


@struct.dataclass
class SafetyInfo:
    """What the layer did at one step of one environment.

    moved (N,) bool: the arm's action was (active) or would have been (monitor) changed by more
    than epsilon in max-norm. correction (N,) [action units]: Euclidean norm of that change per
    arm. risk (): the largest predicted pair risk a1 |Lk| at the proposal (with constraint
    "none", which predicts nothing: the largest current one). risk_projected (): its
    linearised value at the projected action. violation (): the linearised excess over the bound left
    after projecting (> 0 only when the box cannot satisfy the constraint). fallback () bool: the
    QP of "pairs" returned a non-finite action (its interior-point iteration failed) and the
    closed-form projection of the largest pair was used instead. backup (N,) bool: the arm
    executes (active) or would execute (monitor) the backup action.
    """

    moved: jax.Array
    correction: jax.Array
    risk: jax.Array
    risk_projected: jax.Array
    violation: jax.Array
    fallback: jax.Array
    backup: jax.Array

    @staticmethod
    def zeros(n_arms: int, dtype=jnp.float32) -> "SafetyInfo":
        z = jnp.zeros((), dtype)
        return SafetyInfo(moved=jnp.zeros((n_arms,), bool), correction=jnp.zeros((n_arms,), dtype), risk=z,
                          risk_projected=z, violation=z, fallback=jnp.zeros((), bool),
                          backup=jnp.zeros((n_arms,), bool))


def safety_metrics(info: SafetyInfo, live=None) -> dict:
    """Scalar summaries (means over every leading axis, or with ``live``, a bool array of the
    leading axes of ``info.violation``, over the steps where it is true; the others, e.g. steps
    of an episode that has ended, are left out even where their values are not finite):
    ``safety_intervention_rate`` (fraction of agent-steps moved), ``safety_correction`` (mean
    per-arm correction norm), ``safety_violation_steps`` (fraction of steps whose linearised
    constraint could not be met), ``safety_qp_fallbacks`` (fraction of steps on which the QP
    failed and the one-constraint projection stood in), ``safety_backup_rate`` (fraction of
    agent-steps under the backup action)."""
    def mean(x):
        x = x.astype(jnp.float32)
        if live is None:
            return jnp.mean(x)
        w = jnp.broadcast_to(jnp.reshape(live, live.shape + (1,) * (x.ndim - live.ndim)), x.shape)
        return jnp.sum(jnp.where(w, x, 0.0)) / jnp.maximum(jnp.sum(w), 1)

    return {"safety_intervention_rate": mean(info.moved),
            "safety_correction": mean(info.correction),
            "safety_violation_steps": mean(info.violation > 1e-6),
            "safety_qp_fallbacks": mean(info.fallback),
            "safety_backup_rate": mean(info.backup)}


def make_layer(env, cfg: SafetyConfig, qp=project_qp, risk_model=None):
    """layer(action (N, A), env_state) -> (executed action (N, A), SafetyInfo) for ``env`` (an
    ``ArmsEnv``; ``env_state`` its ``EnvState``, the brax state's ``pipeline_state``). With mode
    "off" the action passes through untouched and the info is zeros (nothing is computed).
    ``qp``: the multi-constraint projection of "pairs" (``project_qp``'s signature).
    ``risk_model``: the risk model, (a0 (N, A), env_state) -> (r0 (P,), J (P, N * A), lk0 (P,)),
    every arm pair's predicted risk at a0, its Jacobian and the signed Lk behind it (the "tp"
    constraint takes the largest pair's row); default the lookahead through the rod dynamics
    (``risk.linearise``, and for "tp" ``risk.linearise_max``, one backward pass). A surrogate,
    e.g. a learned model, plugs in here."""
    n, a_size = env.n_arms, env.action_size
    a1 = float(env.topo_cfg.a1)
    p = lookahead_params(env.p, cfg.lookahead_contact)
    tau, gamma = float(cfg.tau), float(cfg.barrier_rate)

    def bound(x, rows):
        """The bound b (P,) of each constraint row: tau, or with gamma < 1 the barrier condition's
        r(s) + gamma (tau - r(s)) from the pairs' current risk r(s) = a1 |Lk(x)| (``rows``: the
        pair index of each row)."""
        if gamma == 1.0:
            return jnp.full(rows.shape, tau, x.dtype)
        r_now = a1 * jnp.abs(pair_linking(x))[rows]
        return r_now + gamma * (tau - r_now)

    def project(action, es, a_in, dtype):
        """The projected action (N, A) and its SafetyInfo (moved/correction/backup filled in by
        the caller)."""
        a0 = jax.lax.stop_gradient(action).astype(dtype)
        ob, ws = es.layout.obstacles, es.layout.workspace
        flat = a0.reshape(-1)
        lo, hi = -jnp.ones_like(flat), jnp.ones_like(flat)
        if risk_model is not None:
            r0, J, lk0 = risk_model(a0, es)
            rows = jnp.arange(lk0.shape[0])
            if cfg.constraint == "tp":
                rows = jnp.argmax(r0)[None]
                r0, J = r0[rows], J[rows]
        elif cfg.constraint == "tp":
            r0, J, lk0 = linearise_max(p, es.rod, a0, ob, ws, cfg.horizon, a1)
            rows = jnp.argmax(jnp.abs(lk0))[None]
        else:
            r0, J, lk0 = linearise(p, es.rod, a0, ob, ws, cfg.horizon, a1)
            rows = jnp.arange(lk0.shape[0])
        r0, J = jax.lax.stop_gradient(r0), jax.lax.stop_gradient(J)
        b = jax.lax.stop_gradient(bound(es.rod.x, rows))
        fallback = jnp.zeros((), bool)
        if cfg.constraint == "tp":
            proj = project_halfspace(a_in, J[0], r0[0], b[0], lo, hi)
        else:
            proj = qp(a_in, J, r0, b, lo, hi)
            # an interior-point failure (non-finite iterate) is counted and replaced by the exact
            # projection for the largest pair, never executed
            fallback = ~jnp.all(jnp.isfinite(proj.action)) | ~jnp.isfinite(proj.violation)
            i = jnp.argmax(r0)
            one = project_halfspace(a_in, J[i], r0[i], b[i], lo, hi)
            proj = Projection(
                action=jnp.where(fallback, one.action, proj.action),
                multiplier=jnp.where(fallback, 0.0, proj.multiplier),
                violation=jnp.where(fallback, one.violation, proj.violation))
        a_safe = proj.action.reshape(n, a_size).astype(action.dtype)
        info = SafetyInfo.zeros(n, action.dtype).replace(
            risk=jnp.max(r0), risk_projected=jax.lax.stop_gradient(jnp.max(r0 + J @ (proj.action - a_in))),
            violation=jax.lax.stop_gradient(proj.violation), fallback=fallback)
        return a_safe, info

    def layer(action: jax.Array, es):
        chex.assert_shape(action, (n, a_size))
        if not cfg.enabled:
            return action, SafetyInfo.zeros(n, action.dtype)
        dtype = es.rod.x.dtype
        a_in = action.reshape(-1).astype(dtype)
        # the pairs' measured risk a1 |Lk(s)|, where the backup stage or constraint "none" reads it
        r_pairs = None if cfg.projects and cfg.backup_tau is None else a1 * jnp.abs(pair_linking(es.rod.x))
        if cfg.projects:
            a_safe, info = project(action, es, a_in, dtype)
        else:
            r_now = jnp.max(r_pairs)
            a_safe, info = action, SafetyInfo.zeros(n, action.dtype).replace(risk=r_now, risk_projected=r_now)
        hot = jnp.zeros((n,), bool)
        if cfg.backup_tau is not None:
            # both arms of every pair at or above backup_tau now: the backup action
            pj, pk = pair_index(n)
            over = r_pairs >= cfg.backup_tau
            hot = jnp.zeros((n,), bool).at[pj].max(over).at[pk].max(over)
            a_safe = jnp.where(hot[:, None], retract_action(env.p, action.dtype)[None], a_safe)
        delta = jax.lax.stop_gradient(a_safe - action)
        info = info.replace(moved=jnp.max(jnp.abs(delta), -1) > cfg.epsilon,
                            correction=jnp.linalg.norm(delta, axis=-1), backup=hot)
        out = a_safe if cfg.mode == "active" else action
        return out, info

    return layer
