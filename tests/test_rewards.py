"""Rewards (eq. 26 per arm, eq. 25 for the scheduler): exact values on hand-set inputs, the
weights, the topology switch, and the sign of the progress term, in the function and in the env."""

import math

import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings, strategies as st

from tamarl_jax.envs.config import RewardConfig
from tamarl_jax.envs.rewards import compute

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


def _inputs(**over):
    """Three arms: arm 0 approaches its target (10 -> 6 cm), arm 1 drifts away (8 -> 9 cm) but
    does a schedule step of work and finishes its process (which also ends its task), arm 2 is
    idle; arms 1 and 2 are wrapped (|Lk| 0.6), arm 0 stays inside the dead zone (0.2, 0.1)."""
    lk = np.array([[0.0, 0.2, 0.1], [0.2, 0.0, 0.6], [0.1, 0.6, 0.0]], np.float32)
    kw = dict(topology_reward=True, a3=5.0, lk_safe=0.25, tol=0.05, n_arms=3,
              assigned=jnp.array([True, True, False]), d_prev=jnp.array([0.10, 0.08, 0.0]),
              d_now=jnp.array([0.06, 0.09, 0.0]), work_done_arm=jnp.array([False, True, False]),
              finished_arm=jnp.array([False, True, False]), unsafe_frac=jnp.array([0.0, 0.25, 0.1]),
              n_proc_done=jnp.array(1), n_task_done=jnp.array(1), work_total=jnp.array(2),
              lk=jnp.asarray(lk), pairs=jnp.asarray(np.abs(lk) >= 0.5), tp=jnp.array(1.7),
              idle=jnp.array([False, False, True]))
    kw.update(over)
    return kw


def test_every_term_has_its_hand_computed_value():
    w = RewardConfig()
    r = compute(w, **_inputs())
    np.testing.assert_allclose(r.local, [0.8, 0.8, 0.0], atol=1e-6)  # (d_prev - d_now) / tol (+ 1 work)
    np.testing.assert_allclose(r.process_bonus, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(r.precision, [math.exp(-1.44), math.exp(-3.24), 0.0], rtol=1e-6)
    np.testing.assert_allclose(r.safety, [0.0, -0.25, -0.1])
    np.testing.assert_allclose(r.collab, [1 / 3] * 3, rtol=1e-6)
    np.testing.assert_allclose(r.topo_local, [0.0, 5.35, 5.35], rtol=1e-6)  # dead zone 0.25, a3 = 5
    np.testing.assert_allclose([r.task, r.throughput, r.topo, r.balance], [2.0, 2 / 3, 1.7, -1 / 3], rtol=1e-6)
    base = np.array([0.8 + 0.5 * math.exp(-1.44) + 0.2 / 3,
                     0.8 + 2.0 + 0.5 * math.exp(-3.24) - 0.125 + 0.2 / 3,
                     -0.05 + 0.2 / 3])
    np.testing.assert_allclose(r.arm_eval, base - 0.5 * np.array([0.0, 5.35, 5.35]), rtol=1e-5)
    np.testing.assert_allclose(r.arm, r.arm_eval)
    sched = 2.0 + 0.1 * 2 / 3 + 0.1 * (-1 / 3) - 0.5 * 1.7
    np.testing.assert_allclose([r.scheduler, r.scheduler_eval], [sched, sched], rtol=1e-5)


def test_weights_scale_their_terms_and_the_topology_switch_drops_only_the_penalties():
    w = RewardConfig(local=2.0, process_bonus=0.0, precision=0.0, safety=1.0, collab=0.0, topo_local=1.0,
                     task=0.0, throughput=1.0, topo=2.0, balance=0.0)
    r = compute(w, **_inputs())
    np.testing.assert_allclose(r.arm_eval, 2 * r.local + r.safety - r.topo_local, rtol=1e-6)
    np.testing.assert_allclose(r.scheduler_eval, r.throughput - 2 * 1.7, rtol=1e-6)
    off = compute(w, **_inputs(topology_reward=False))
    np.testing.assert_allclose(off.arm, 2 * r.local + r.safety, rtol=1e-6)
    np.testing.assert_allclose(off.arm_eval, r.arm_eval)  # evaluation keeps the penalties
    np.testing.assert_allclose(off.scheduler, r.throughput, rtol=1e-6)
    np.testing.assert_allclose(off.scheduler_eval, r.scheduler_eval)


@SETTINGS
@given(d_prev=st.floats(0.0, 0.5), step=st.floats(1e-4, 0.2))
def test_approaching_the_target_is_rewarded_and_moving_away_is_not(d_prev, step):
    closer = compute(RewardConfig(), **_inputs(d_prev=jnp.full(3, d_prev + step), d_now=jnp.full(3, d_prev),
                                               work_done_arm=jnp.zeros(3, bool)))
    away = compute(RewardConfig(), **_inputs(d_prev=jnp.full(3, d_prev), d_now=jnp.full(3, d_prev + step),
                                             work_done_arm=jnp.zeros(3, bool)))
    assert float(closer.local[0]) > 0 and float(away.local[0]) < 0
    np.testing.assert_allclose(float(closer.local[0]), step / 0.05, rtol=1e-4, atol=5e-6)  # float32 distances
    assert float(closer.local[2]) == 0.0  # unassigned arm


def test_env_progress_reward_is_the_measured_approach(simple_reach_states):
    """In the environment, off schedule boundaries, each assigned arm's R_local equals its
    measured tip-target approach over the step divided by the tolerance, and the reach
    controller's first steps towards the targets earn a positive total."""
    env, states, _ = simple_reach_states
    tol = env.cfg.target_tolerance
    total, checked = 0.0, 0
    for s, s2 in zip(states[:-1], states[1:]):
        ps, ps2 = s.pipeline_state, s2.pipeline_state
        if int(ps2.t) % env.cfg.schedule.control_steps:
            assign = np.asarray(ps.tasks.assignment)
            tgt = np.asarray(ps.layout.targets)[np.maximum(assign, 0)]
            d_now = np.linalg.norm(np.asarray(ps2.rod.x[:, -1]) - tgt, axis=-1)
            expect = np.where(assign >= 0, (np.asarray(ps.dist) - d_now) / tol, 0.0)
            np.testing.assert_allclose(float(s2.metrics["r_local"]), expect.mean(), rtol=1e-4, atol=1e-5)
            total += float(expect.sum())
            checked += 1
    assert checked >= 4 and total > 0
