"""Dynamics: energy decay, contact without pass-through, many arms under random actions."""

import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics
from tamarl_jax.physics import validate


def test_energy_decays_monotonically_and_rod_comes_to_rest():
    r = validate.energy_decay(n_nodes=11, steps=140)
    assert r["error"] < 1e-3, r
    assert r["final_speed"] < 1e-3, r
    assert r["energy_end"] < r["energy_start"]


def test_arms_driven_into_each_other_do_not_pass_through():
    r = validate.arm_collision(steps=30)
    assert r["min_gap_over_r"] > -0.05, r
    assert r["max_lk_jump"] < 0.5, r
    assert r["speed_limited_node_substeps"] > 0  # driven at the speed limit


def test_without_contact_the_same_arms_pass_through():
    r = validate.arm_collision(steps=30, contact=False)
    assert r["min_gap_over_r"] < -1.0, r
    assert r["max_lk_jump"] > 0.5, r


def test_arm_driven_into_sphere_does_not_pass_through():
    r = validate.sphere_collision(steps=30)
    assert r["min_gap_over_r"] > -0.05, r
    assert r["max_contact_force_N"] > 0.1


def test_ten_arms_random_actions_no_nan_deterministic():
    r = validate.random_arms(n_arms=10, n_nodes=21, steps=30)
    assert r["error"] == 0, r
    assert r["deterministic"]
    m = r["metrics"]
    assert m["c2_max_speed_after"] <= 0.3 * (1 + 1e-5)
    assert m["c2_limited_count"] > 0 and m["c2_limited_amount"] > 0
    assert all(np.isfinite(v) for k, v in m.items() if k != "min_obstacle_gap")


def test_metrics_count_constraint_violations():
    p = physics.RodParams(n_arms=1, n_nodes=11)
    base = physics.hanging_bases(jnp.zeros((1, 3)))
    s = physics.init_state(p, base)
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.0, -0.25], [0.0, 0.0, -0.1]]),
                             radius=jnp.array([0.01, 0.01]), active=jnp.array([True, False]))
    ws = physics.Workspace(lo=jnp.array([-1.0, -1.0, -0.3]), hi=jnp.array([1.0, 1.0, 0.01]))
    _, m = physics.step(p, s, jnp.zeros((1, p.action_size)), obst, ws)
    assert int(m.c1_obstacle_violations) >= 1       # node(s) inside the active sphere only
    assert int(m.c1_workspace_violations) >= 4      # nodes below z = -0.3 after one step
    assert int(m.c1_violations) == int(m.c1_obstacle_violations) + int(m.c1_workspace_violations)
    assert float(m.min_obstacle_gap) < 0
    bent = s.replace(rest=s.rest.at[..., 0].set(2 * p.kappa_max))
    _, m2 = physics.advance(p, bent, bent.rest, physics.Obstacles.empty(1),
                            physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5), p.n_substeps * 10)
    assert int(m2.c3_curvature_violations) > 0 and float(m2.c3_max_curvature) > p.kappa_max
