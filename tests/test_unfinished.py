"""bench/unfinished.py's sorting of unfinished processes, on constructed episodes whose kinds,
speeds, gaps and neighbour sectors are known by construction (straight vertical arms)."""

from types import SimpleNamespace

import numpy as np

from bench.unfinished import classify

E, T, N, K, M = 4, 10, 3, 4, 10  # episodes, control steps, arms, tasks (one process each), nodes
MOUNTS = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.3, 0.0, 0.0]])


def episodes():
    env = SimpleNamespace(spec=SimpleNamespace(n_processes=np.ones(K, np.int32)),
                          cfg=SimpleNamespace(target_tolerance=0.05), p=SimpleNamespace(radius=0.02))
    # arms hang straight down from their mounts, nodes 5 cm apart
    x = MOUNTS[:, None] + np.array([0.0, 0.0, -0.05])[None, None] * np.arange(M)[None, :, None]
    x = np.broadcast_to(x, (E, T, N, M, 3)).copy()
    v = np.zeros_like(x)
    v[3, :, 1, -1] = [0.1, 0.0, 0.0]  # arm 1's tip moves at 100 mm/s in episode 3
    current = np.ones((E, T, K), np.int32)  # every process done ...
    assignment = np.full((E, T, N), -1, np.int32)
    dist = np.full((E, T, N), 0.5)
    # episode 0: complete; episode 1: task 1 unfinished but the episode tangled (both skipped)
    current[1, :, 1] = 0
    # episode 3: task 1 worked by arm 0 (within tolerance on 2 of the last 4 steps), task 2 by
    # arm 1 that stays 8 cm away (near), task 3 without an arm (waiting)
    current[3, :, 1:] = 0
    assignment[3, :, 0], assignment[3, :, 1] = 1, 2
    dist[3, :, 0] = 0.08
    dist[3, -2:, 0] = 0.03
    dist[3, :, 1] = 0.08
    # episode 2: task 0 by arm 2, 30 cm away (far)
    current[2, :, 0] = 0
    assignment[2, :, 2] = 0
    dist[2, :, 2] = 0.3
    targets = np.zeros((E, K, 3))
    targets[3, 2] = [0.02, 0.05, -0.4]  # arm 1's target, horizontally nearest arm 0's mount
    targets[2, 0] = [0.3, 0.05, -0.4]  # arm 2's target, in its own sector
    obstacles = SimpleNamespace(center=np.broadcast_to(np.array([[0.1, 0.2, -0.1], [0.1, 0.0, -0.1]]), (E, 2, 3)),
                                radius=np.full((E, 2), 0.05), active=np.broadcast_to([True, False], (E, 2)))
    layouts = SimpleNamespace(mounts=np.broadcast_to(MOUNTS, (E, N, 3)), targets=targets, obstacles=obstacles)
    metrics = {"completion_rate": np.array([1.0, 0.75, 0.75, 0.25]), "episode_entangled": np.array([0.0, 1.0, 0.0, 0.0])}
    steps = dict(current=current, assignment=assignment, dist=dist, x=x, v=v)
    return env, layouts, metrics, steps


def test_unfinished_processes_are_sorted_by_kind_with_known_gaps_and_speeds():
    recs = classify(*episodes(), last=4)
    assert [(r["episode"], r["task"], r["kind"]) for r in recs] == [
        (2, 0, "far"), (3, 1, "working"), (3, 2, "near"), (3, 3, "waiting")]
    far, working, near = recs[0], recs[1], recs[2]
    assert working["arm"] == 0 and "tip_speed_mm_s" not in working
    # arm 1: 10 cm from arm 0's axis, less two radii; the inactive sphere beside it is ignored,
    # the active one is 20 cm from its node at z = -0.1 m, less its radius and the arm's
    np.testing.assert_allclose([near["gap_to_arm_mm"], near["gap_to_obstacle_mm"], near["tip_speed_mm_s"]],
                               [60.0, 130.0, 100.0], rtol=1e-9)
    assert near["arm"] == 1 and near["neighbour_sector"] and near["tip_distance_m"] == 0.08
    # arm 2: 20 cm from arm 1, its target in its own sector; the active sphere's nearest node is
    # at z = -0.1 m, sqrt(0.2^2 + 0.2^2) m away
    np.testing.assert_allclose([far["gap_to_arm_mm"], far["gap_to_obstacle_mm"], far["tip_speed_mm_s"]],
                               [160.0, 1000 * (np.hypot(0.2, 0.2) - 0.07), 0.0], rtol=1e-9)
    assert far["arm"] == 2 and not far["neighbour_sector"]


def test_a_tip_held_on_a_tenth_of_the_steps_or_less_is_not_worked():
    env, layouts, metrics, steps = episodes()
    steps["dist"][3, -2:, 0] = 0.08
    steps["dist"][3, -1, 0] = 0.03  # 1 of the last 10 steps within tolerance
    kinds = {(r["episode"], r["task"]): r["kind"] for r in classify(env, layouts, metrics, steps, last=10)}
    assert kinds[(3, 1)] == "near"
