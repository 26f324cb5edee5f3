"""bench/tangles.py's sorting of entanglement events by the phases of the tangled pair's arms,
on constructed episodes whose events, pairs and phases are known by construction."""

from types import SimpleNamespace

import numpy as np

from bench.tangles import arm_phase, events, summarise

E, T, N = 2, 12, 3
TOL = 0.05


def episodes():
    env = SimpleNamespace(cfg=SimpleNamespace(target_tolerance=TOL))
    entangled = np.zeros((E, T), bool)
    lk = np.zeros((E, T, N, N))
    assignment = np.full((E, T, N), -1, np.int32)
    dist = np.full((E, T, N), 0.5)
    # episode 0: arms 0 and 2 tangle at step 4 (arm 0 approaching its target, arm 2 idle all along),
    # stay tangled to step 6, and tangle again at step 9 (arm 0 now holding, arm 2 released at step 7)
    entangled[0, 4:7] = True
    entangled[0, 9:] = True
    lk[0, :, 0, 2] = lk[0, :, 2, 0] = 0.6
    lk[0, :, 0, 1] = lk[0, :, 1, 0] = 0.2
    assignment[0, :, 0] = 1
    dist[0, 9:, 0] = 0.01
    assignment[0, 5:7, 2] = 0
    # episode 1: no event
    return env, {"episode_entangled": np.array([1.0, 0.0])}, dict(
        entangled=entangled, lk=lk, assignment=assignment, dist=dist, tip_v=np.zeros((E, T, N, 3)))


def test_events_and_phases():
    env, metrics, steps = episodes()
    recs = events(env, metrics, steps, window=3)
    assert [(r["episode"], r["step"], r["pair"]) for r in recs] == [(0, 4, [0, 2]), (0, 9, [0, 2])]
    assert recs[0]["phases"] == ["approach", "idle"] and recs[0]["pair_phase"] == "approach+idle"
    assert recs[1]["phases"] == ["holding", "released"] and recs[1]["abs_lk"] == 0.6
    s = summarise(recs)
    assert s["events"] == 2 and s["arm_phase"] == {"approach": 1, "holding": 1, "released": 1, "idle": 1}


def test_release_window_direction():
    """An arm whose process ended 2 steps ago is 'released' with a window of 3 and 'idle' with a
    window of 1 (the window's direction)."""
    assignment = np.full((5, 1), -1)
    assignment[1:3, 0] = 0
    dist = np.ones((5, 1))
    assert arm_phase(assignment, dist, TOL, 4, 0, window=3) == "released"
    assert arm_phase(assignment, dist, TOL, 4, 0, window=1) == "idle"
    assignment[4, 0] = 0
    assert arm_phase(assignment, dist, TOL, 4, 0, window=1) == "approach"
    dist[4, 0] = TOL  # at the tolerance: held
    assert arm_phase(assignment, dist, TOL, 4, 0, window=1) == "holding"
