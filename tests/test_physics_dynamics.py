"""Dynamics: conservative forces, energy, resting contact, friction, action = reaction, no strand
passage, many arms under random actions, agreement with a fine reference."""

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics
from tamarl_jax.physics import validate


def test_closed_form_loads_and_hessian_match_finite_differences_float64():
    r = validate.force_check()  # forces/torques vs central differences of the energy; Hessian vs those of the forces
    # the case's bound, 1e-9: measured 1.3e-11, 9.8e-11 and 2.6e-11 (difference step 1e-6)
    assert r["bound"] == 1e-9
    assert max(r["force_err"], r["torque_err"], r["hessian_err"]) < r["bound"], r


def test_undamped_arm_conserves_energy_and_earlier_loads_do_not():
    r = validate.energy_conservation(t_end=4.0)
    assert r["error"] < 1e-4, r  # measured 2.3e-5 of the peak kinetic energy over these 4 s
    old = validate.energy_conservation(t_end=4.0, forces="pyelastica")
    assert old["error"] > 0.01, old  # the PyElastica-style loads gain energy


def test_energy_decays_monotonically_and_rod_comes_to_rest():
    r = validate.energy_decay(steps=140)
    assert r["error"] < 2e-6, r  # measured 3.9e-7 of the released energy (float32 round-off)
    assert r["final_speed"] < 1e-4, r  # measured 1.7e-5 m/s
    assert r["energy_end"] < r["energy_start"]


def test_resting_contact_of_two_arms_comes_to_rest():
    r = validate.resting_contact("pair")
    assert r["bound"] == 3e-3  # largest node speed in the 5th second: measured 0.85 mm/s
    assert r["error"] < r["bound"], r
    assert r["pass_gap"], r


def test_arm_resting_against_a_sphere_comes_to_rest():
    r = validate.resting_contact("sphere")
    assert r["bound"] == 5e-4  # measured 0.09 mm/s
    assert r["error"] < r["bound"], r
    assert r["pass_gap"], r


def test_friction_sticks_below_the_cone_and_slides_above():
    stick = validate.friction(0.5)
    assert stick["error"] < 1e-3, stick  # measured 0.7 mm over 2 s
    slide = validate.friction(2.0)
    assert slide["slip_m"] > 0.01, slide


def test_arm_arm_contact_impulses_are_equal_and_opposite():
    r = validate.action_reaction()
    assert r["active_contacts"] > 5, r
    assert r["bound"] == 3e-8 and r["error"] < r["bound"], r  # measured 3.3e-9 (seed 0)


def test_arms_driven_into_each_other_do_not_pass_through():
    r = validate.arm_collision()
    assert r["bound"] == 0.03 and r["min_gap_over_r"] > -r["bound"], r  # measured -0.011
    assert r["max_lk_jump"] < 0.5, r
    assert r["command_limited_arm_substeps"] > 0  # the rate limit acted, the guard did not
    assert r["guard_node_substeps"] == 0


def test_without_contact_the_same_arms_pass_through():
    r = validate.arm_collision(contact=False)
    assert r["min_gap_over_r"] < -1.0, r
    assert r["max_lk_jump"] > 0.5, r


def test_arm_driven_into_sphere_does_not_pass_through():
    r = validate.sphere_collision()
    assert r["bound"] == 0.015 and r["min_gap_over_r"] > -r["bound"], r  # measured -0.0039
    assert r["max_contact_force_N"] > 0.1


def test_ten_arms_random_actions_no_nan_deterministic():
    r = validate.random_arms(n_arms=10, steps=40)
    assert r["error"] == 0, r
    assert r["deterministic"]
    assert r["guard_fraction"] < 0.01, r
    m = r["metrics"]
    assert m["c2_max_speed_after"] <= 0.3 * (1 + 1e-5)
    assert all(np.isfinite(v) for k, v in m.items() if k != "min_obstacle_gap")


def test_trajectories_match_the_fine_reference():
    r = validate.trajectories(n_arms=2, t_end=1.5, seeds=(0,))
    assert r["error"] < 0.005, r  # measured 0.20 % of L (these 2 arms, 1.5 s, seed 0)


def test_metrics_count_constraint_violations():
    p = physics.RodParams(n_arms=1)
    base = physics.hanging_bases(jnp.zeros((1, 3)))
    s = physics.init_state(p, base)
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.0, -0.25], [0.0, 0.0, -0.1]]),
                             radius=jnp.array([0.01, 0.01]), active=jnp.array([True, False]))
    ws = physics.Workspace(lo=jnp.array([-1.0, -1.0, -0.3]), hi=jnp.array([1.0, 1.0, 0.01]))
    _, m = physics.step(p, s, jnp.zeros((1, p.action_size)), obst, ws)
    assert int(m.c1_obstacle_violations) >= 1       # node(s) inside the active sphere only
    assert int(m.c1_workspace_violations) >= 3      # nodes below z = -0.3 (pushed back by the wall)
    assert int(m.c1_violations) == int(m.c1_obstacle_violations) + int(m.c1_workspace_violations)
    assert float(m.min_obstacle_gap) < 0
    bent = s.replace(rest=s.rest.at[..., 0].set(2 * p.kappa_max))
    _, m2 = physics.advance(p, bent, bent.rest, physics.Obstacles.empty(1),
                            physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5), p.n_substeps * 10)
    assert int(m2.c3_curvature_violations) > 0 and float(m2.c3_max_curvature) > p.kappa_max


def test_violation_counts_are_exact_on_a_constructed_state():
    """``measure`` on hand-made inputs: a straight 0.5 m arm of 21 nodes (2.5 cm apart) hanging
    through an active sphere at z = -0.25 (radius 1 cm; with the 2 cm arm radius the nodes at
    -0.225, -0.25, -0.275 violate: 3), an inactive sphere on the arm (0), a floor at z = -0.3
    (nodes -0.325 ... -0.5: 8), curvature above kappa_max at 3 Voronoi points, torsion above
    tau_max at 2, and a second arm 0.65 m long (> length_max 0.6: 1)."""
    from tamarl_jax.physics.metrics import measure

    p = physics.RodParams(n_arms=2)
    m_nodes = 21
    z = -np.linspace(0.0, 0.5, m_nodes)
    x = np.zeros((2, m_nodes, 3))
    x[:, :, 2] = z
    x[1, :, 0] = 1.0
    obst = physics.Obstacles(center=jnp.array([[0.0, 0.0, -0.25], [0.0, 0.0, -0.1]]), radius=jnp.array([0.01, 0.01]),
                             active=jnp.array([True, False]))
    ws = physics.Workspace(lo=jnp.array([-5.0, -5.0, -0.3]), hi=jnp.array([5.0, 5.0, 0.01]))
    kappa = np.zeros((2, m_nodes - 1, 3))
    kappa[0, [3, 7, 11], 0] = 1.5 * p.kappa_max
    kappa[0, 5, 0] = 0.99 * p.kappa_max
    kappa[1, [2, 4], 2] = -1.2 * p.tau_max
    lengths = np.full((2, m_nodes - 1), 0.025)
    lengths[1] = 0.65 / (m_nodes - 1)
    sub = {k: jnp.zeros(()) for k in ("max_speed", "limited_count", "limited_amount", "command_limited",
                                      "min_arm_gap", "min_obstacle_gap", "max_contact_force", "overflow")}
    m = measure(p, jnp.asarray(x), jnp.zeros((2, m_nodes, 3)), jnp.asarray(kappa), jnp.asarray(lengths),
                jnp.asarray(x[:, 0]), obst, ws, sub)
    assert int(m.c1_obstacle_violations) == 3
    assert int(m.c1_workspace_violations) == 2 * 8
    assert int(m.c1_violations) == 3 + 16
    assert int(m.c3_curvature_violations) == 3 and abs(float(m.c3_max_curvature) - 1.5 * p.kappa_max) < 1e-4
    assert int(m.c3_torsion_violations) == 2 and abs(float(m.c3_max_torsion) - 1.2 * p.tau_max) < 1e-4
    assert int(m.c3_length_violations) == 1 and abs(float(m.c3_max_arc_length) - 0.65) < 1e-5
    assert not bool(m.nan) and not bool(m.blowup)
