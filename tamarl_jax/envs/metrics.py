"""Per-step and per-episode metrics of the environment: the entanglement, completion and idle
measures of the paper's evaluation ("Topology-Driven Anti-Entanglement Control for Soft Robots",
Section 5.3) and the counts of its constraints C1-C3 (Section 3.3, eqs. 11-15).

Entanglement: a step is entangled when I_entangled = 1 (some pair with |Lk| >= lk_entangled);
an entanglement event is a step that is entangled while the previous one was not. Idle: an arm
with no assigned process while some process is ready and unassigned. C1 counts (node, sphere)
clearance violations plus nodes outside the workspace, C2 node-substeps whose speed was limited
to v_max, C3 curvature, torsion and arc-length violations, all summed over control steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.envs import tasks as T


@struct.dataclass
class EpisodeStats:
    """Accumulators since the last reset (counts are int32, returns float32)."""

    steps: jax.Array
    entangled_steps: jax.Array
    entangle_events: jax.Array
    prev_entangled: jax.Array
    idle_arm_steps: jax.Array
    c1: jax.Array
    c2: jax.Array
    c3: jax.Array
    contact_overflow: jax.Array
    nan: jax.Array
    rejected: jax.Array
    arm_return: jax.Array
    arm_return_eval: jax.Array
    scheduler_return: jax.Array
    completed: jax.Array

    @staticmethod
    def zeros() -> "EpisodeStats":
        i = jnp.zeros((), jnp.int32)
        f = jnp.zeros((), jnp.float32)
        b = jnp.zeros((), bool)
        return EpisodeStats(steps=i, entangled_steps=i, entangle_events=i, prev_entangled=b, idle_arm_steps=i,
                            c1=i, c2=i, c3=i, contact_overflow=i, nan=b, rejected=i, arm_return=f,
                            arm_return_eval=f, scheduler_return=f, completed=b)


def update_stats(st: EpisodeStats, env, feats, pm, terms, idle, tasks, rejected, all_done) -> EpisodeStats:
    ent = feats.entangled
    c3 = pm.c3_curvature_violations + pm.c3_torsion_violations + pm.c3_length_violations
    return st.replace(
        steps=st.steps + 1,
        entangled_steps=st.entangled_steps + ent.astype(jnp.int32),
        entangle_events=st.entangle_events + (ent & ~st.prev_entangled).astype(jnp.int32),
        prev_entangled=ent,
        idle_arm_steps=st.idle_arm_steps + jnp.sum(idle).astype(jnp.int32),
        c1=st.c1 + pm.c1_violations,
        c2=st.c2 + pm.c2_limited_count,
        c3=st.c3 + c3,
        contact_overflow=st.contact_overflow + pm.contact_overflow,
        nan=st.nan | pm.nan,
        rejected=st.rejected + jnp.asarray(rejected, jnp.int32),
        arm_return=st.arm_return + jnp.mean(terms.arm),
        arm_return_eval=st.arm_return_eval + jnp.mean(terms.arm_eval),
        scheduler_return=st.scheduler_return + terms.scheduler,
        completed=st.completed | all_done,
    )


def step_metrics(env, s, pm, terms) -> dict:
    """Scalar metrics of the current step and episode so far (the brax ``State.metrics``)."""
    st = s.stats
    n = env.n_arms
    steps = jnp.maximum(st.steps, 1)
    f = jnp.float32
    out = {
        "entangled": s.topo.entangled.astype(f),
        "tp": s.topo.tp,
        "max_abs_lk": jnp.max(jnp.abs(s.topo.lk)),
        "braid_length": s.braid.length.astype(f),
        "braid_overflow": s.braid.overflow.astype(f),
        "completion_rate": T.completion_rate(s.tasks, env.spec),
        "episode_entangled": (st.entangled_steps > 0).astype(f),
        "episode_entangled_steps": st.entangled_steps.astype(f),
        "episode_entangle_events": st.entangle_events.astype(f),
        "idle_rate": st.idle_arm_steps / (steps * n),
        "c1_violations": st.c1.astype(f),
        "c2_limited": st.c2.astype(f),
        "c3_violations": st.c3.astype(f),
        "contact_overflow": st.contact_overflow.astype(f),
        "nan": st.nan.astype(f),
        "scheduler_rejected": st.rejected.astype(f),
        "episode_return": st.arm_return,
        "episode_return_eval": st.arm_return_eval,
        "scheduler_return": st.scheduler_return,
        "obstacles_dropped": s.layout.n_dropped.astype(f),
    }
    names = ("local", "process_bonus", "precision", "safety", "collab", "topo_local", "task", "throughput", "topo", "balance")
    for k in names:
        out[f"r_{k}"] = jnp.zeros((), f) if terms is None else jnp.mean(getattr(terms, k))
    out["min_arm_gap"] = jnp.zeros((), f) if pm is None else pm.min_arm_gap.astype(f)
    out["min_obstacle_gap"] = jnp.zeros((), f) if pm is None else jnp.minimum(pm.min_obstacle_gap, 1e3).astype(f)
    return out


def entangle_onsets(entangled, prev: bool = False):
    """(T,) bool: the steps of a sequence of I_entangled values (T,) that are entanglement events
    (entangled while the step before was not; ``prev`` is the value before the first step), the
    definition ``update_stats`` counts step by step."""
    ent = jnp.asarray(entangled, bool)
    before = jnp.concatenate([jnp.asarray([prev], bool), ent[:-1]])
    return ent & ~before
