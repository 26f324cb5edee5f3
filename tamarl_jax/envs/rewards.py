"""Rewards: arms per eq. 26, the scheduler per eq. 25, every term returned separately.

Arm j, per control step (weights from ``RewardConfig``; d_j is the tip-target distance in m,
tol the target tolerance, L the arm length):

  R_arm = w_local R_local + w_process_bonus R_bonus + w_precision R_precision
          + w_safety R_safety + w_collab R_collab - w_topo_local Phi_local

  R_local      = (d_j(t-1) - d_j(t)) / tol for an assigned arm (approach progress), plus 1 for
                 each schedule step of process work the arm completes;           (>= 0 when approaching)
  R_bonus      = 1 when the arm completes its process this step (part of the local progress
                 term of eq. 26, weighted separately);                           (in {0, 1})
  R_precision  = exp(-(d_j / tol)^2) for an assigned arm, 0 otherwise;            (in [0, 1])
  R_safety     = -(fraction of the arm's nodes violating C1 clearance or the workspace
                 + fraction whose speed exceeds v_max);                           (<= 0)
  R_collab     = processes completed by the team this step / N;                  (>= 0)
  Phi_local    = max(0, max_k |Lk_jk| - lk_safe) + a3 * [arm j is in an entangled pair]
                 (no charge below the dead zone lk_safe, so reaching past a neighbour is not
                 punished);                                                      (>= 0)

Scheduler, per control step:

  R_sched = w_task R_task + w_throughput R_throughput - w_topo Phi_topo + w_balance R_balance

  R_task       = processes completed + tasks completed this step;                (>= 0)
  R_throughput = schedule steps of process work done this step / N;              (>= 0)
  Phi_topo     = TP (eq. 21);                                                    (>= 0)
  R_balance    = -(idle arms) / N, idle = no process while one is ready.         (<= 0)

With ``topology_reward = False`` the topological penalties are dropped from the training reward;
the evaluation reward always contains them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RewardTerms:
    """Per-arm terms (N,) and scheduler terms (); ``arm`` / ``scheduler`` are the training
    rewards, ``arm_eval`` / ``scheduler_eval`` the full ones."""

    local: jax.Array
    process_bonus: jax.Array
    precision: jax.Array
    safety: jax.Array
    collab: jax.Array
    topo_local: jax.Array
    task: jax.Array
    throughput: jax.Array
    topo: jax.Array
    balance: jax.Array
    arm: jax.Array
    arm_eval: jax.Array
    scheduler: jax.Array
    scheduler_eval: jax.Array


def compute(w, *, topology_reward: bool, a3: float, lk_safe: float, tol: float, n_arms: int, assigned, d_prev,
            d_now, work_done_arm, finished_arm, unsafe_frac, n_proc_done, n_task_done, work_total, lk, pairs, tp,
            idle) -> RewardTerms:
    """All reward terms of one control step; see the module docstring for each definition."""
    f = jnp.float32
    local = jnp.where(assigned, (d_prev - d_now) / tol, 0.0) + work_done_arm.astype(f)
    bonus = finished_arm.astype(f)
    precision = jnp.where(assigned, jnp.exp(-((d_now / tol) ** 2)), 0.0)
    safety = -unsafe_frac
    collab = jnp.full((n_arms,), n_proc_done / n_arms, f)
    topo_local = jnp.maximum(jnp.max(jnp.abs(lk), axis=-1) - lk_safe, 0.0) + a3 * jnp.any(pairs, axis=-1).astype(f)
    base = w.local * local + w.process_bonus * bonus + w.precision * precision + w.safety * safety + w.collab * collab
    arm_eval = base - w.topo_local * topo_local
    task = (n_proc_done + n_task_done).astype(f)
    throughput = work_total.astype(f) / n_arms
    balance = -jnp.sum(idle).astype(f) / n_arms
    sbase = w.task * task + w.throughput * throughput + w.balance * balance
    sched_eval = sbase - w.topo * tp
    return RewardTerms(
        local=local, process_bonus=bonus, precision=precision, safety=safety, collab=collab, topo_local=topo_local,
        task=task, throughput=throughput, topo=tp, balance=balance,
        arm=arm_eval if topology_reward else base, arm_eval=arm_eval,
        scheduler=sched_eval if topology_reward else sbase, scheduler_eval=sched_eval,
    )
