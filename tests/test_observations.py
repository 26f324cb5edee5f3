"""Observation and global-state content (not only sizes), laid out independently from the
documented order and compared with the quantities they must carry."""

import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax import topology as topo
from tamarl_jax.envs import make_env
from tamarl_jax.envs.observations import node_indices


@pytest.fixture(scope="module")
def stepped(simple_reach_states):
    env, states, _ = simple_reach_states
    return env, states[6]


def _split(vec, sizes):
    out, i = [], 0
    for n in sizes:
        out.append(vec[..., i:i + n])
        i += n
    assert i == vec.shape[-1]
    return out


def test_local_observation_carries_target_held_neighbours_id_and_s_topo(stepped):
    env, s = stepped
    ps, p, cfg = s.pipeline_state, env.p, env.cfg
    n, L, k = env.n_arms, p.length, len(node_indices(p.n_nodes, cfg.obs_nodes))
    obs = np.asarray(s.obs)
    (shape, vel, rest, rel_t, assigned, held, rem, phase, obst, nbr, onehot, lk, wr, br, tp, status) = _split(
        obs, [3 * k, 3 * k, 4 * p.n_sections, 3, 1, 1, 1, 1, 4 * cfg.obs_obstacles, 3 * (n - 1), n, n, 1, 1, 1, 3])
    x, tip = np.asarray(ps.rod.x), np.asarray(ps.rod.x[:, -1])
    assign = np.asarray(ps.tasks.assignment)
    tgt = np.asarray(ps.layout.targets)[np.maximum(assign, 0)]
    assert (assign >= 0).any()
    np.testing.assert_allclose(rel_t, np.where((assign >= 0)[:, None], (tgt - tip) / L, 0.0), atol=1e-6)
    np.testing.assert_array_equal(assigned[:, 0], assign >= 0)
    np.testing.assert_array_equal(held[:, 0], np.asarray(ps.held))
    np.testing.assert_allclose(phase[:, 0], (int(ps.t) % cfg.schedule.control_steps) / cfg.schedule.control_steps)
    np.testing.assert_allclose(shape[:, -3:], (tip - np.asarray(ps.rod.base.position)) / L, atol=1e-6)
    for j in range(n):
        others = [(j + d) % n for d in range(1, n)]
        np.testing.assert_allclose(nbr[j].reshape(-1, 3), (tip[others] - tip[j]) / L, atol=1e-6)
    np.testing.assert_array_equal(onehot, np.eye(n))
    ref = topo.topo_features(jnp.asarray(x), ps.braid.length, env.topo_cfg)  # recomputed from the shapes
    np.testing.assert_allclose(lk, np.asarray(ref.lk), atol=1e-6)
    np.testing.assert_allclose(wr[:, 0], np.asarray(ref.wr), atol=1e-6)
    np.testing.assert_allclose(br[:, 0], np.tanh(int(ps.braid.length) / cfg.topology.c1), atol=1e-6)
    np.testing.assert_allclose(tp[:, 0], float(ps.topo.tp) / (1 + float(ps.topo.tp)), atol=1e-6)
    np.testing.assert_array_equal(status, np.tile(np.eye(3)[int(ps.topo.status)], (n, 1)))
    blind = make_env("simple", topology={"aware": False})
    assert blind.observation_size == env.observation_size - (n + 6)


def test_global_state_carries_targets_allocation_held_and_topology(stepped):
    env, s = stepped
    ps, p, cfg = s.pipeline_state, env.p, env.cfg
    n, K, L, k = env.n_arms, cfg.n_targets, p.length, len(node_indices(p.n_nodes, cfg.obs_nodes))
    n_obs = ps.layout.obstacles.radius.shape[0]
    g = np.asarray(s.info["global_state"])
    (shape, vel, targets, prog, ready, alloc, held, obst, left, phase, lk_u, wr, br, tp, status) = _split(
        g, [3 * k * n, 3 * k * n, 3 * K, K, K, n * (K + 1), n, 4 * n_obs, 1, 1, n * (n - 1) // 2, n, 1, 1, 3])
    np.testing.assert_allclose(targets, np.asarray(ps.layout.targets).reshape(-1) / L, atol=1e-6)
    alloc = alloc.reshape(n, K + 1)
    assign = np.asarray(ps.tasks.assignment)
    np.testing.assert_array_equal(alloc.argmax(1), assign + 1)
    np.testing.assert_array_equal(held, np.asarray(ps.held))
    np.testing.assert_allclose(left, 1.0 - int(ps.tasks.t) / cfg.schedule.time_window, atol=1e-6)
    ref = topo.topo_features(ps.rod.x, ps.braid.length, env.topo_cfg)
    np.testing.assert_allclose(lk_u, np.asarray(ref.lk)[np.triu_indices(n, 1)], atol=1e-6)
    np.testing.assert_allclose(wr, np.asarray(ref.wr), atol=1e-6)
    np.testing.assert_array_equal(status, np.eye(3)[int(ps.topo.status)])
    ob = ps.layout.obstacles
    obst = obst.reshape(n_obs, 4)
    act = np.asarray(ob.active)
    np.testing.assert_allclose(obst[act, :3], np.asarray(ob.center)[act] / L, atol=1e-6)
    np.testing.assert_array_equal(obst[~act], 0.0)


def test_closest_nodes_of_constructed_arms():
    """Arm 0 hangs straight down from the origin, arm 1 leans from 15 cm away until its tip is
    2 cm from arm 0's tip, arm 2 hangs straight 50 cm away (every node pair at its depth is
    equally far: the tie goes to the base nodes)."""
    from tamarl_jax.envs.observations import closest_nodes

    z = -0.05 * np.arange(11)
    arm0 = np.stack([np.zeros(11), np.zeros(11), z], -1)
    arm1 = np.stack([0.15 - 0.013 * np.arange(11), np.zeros(11), z], -1)
    arm2 = np.stack([np.full(11, 0.5), np.zeros(11), z], -1)
    x = jnp.asarray(np.stack([arm0, arm1, arm2]))
    roll = (np.arange(3)[:, None] + np.arange(1, 3)[None, :]) % 3
    out = np.asarray(closest_nodes(x, roll, 0.5)).reshape(3, 2, 5)
    np.testing.assert_allclose(out[0, 0], [0.04, 0.0, 0.0, 1.0, 1.0], atol=1e-6)  # arm 0 -> arm 1: tips
    np.testing.assert_allclose(out[1, 1], [-0.04, 0.0, 0.0, 1.0, 1.0], atol=1e-6)  # arm 1 -> arm 0
    np.testing.assert_allclose(out[0, 1], [1.0, 0.0, 0.0, 0.0, 0.0], atol=1e-6)  # arm 0 -> arm 2: tie, bases
    # arm 1 -> arm 2: the nearest pair is arm 1's base and arm 2's base (35 cm apart)
    np.testing.assert_allclose(out[1, 0], [0.7, 0.0, 0.0, 0.0, 0.0], atol=1e-6)


def test_neighbour_closest_block_matches_a_brute_force_search(stepped):
    env, s = stepped
    ps = s.pipeline_state
    env_c = make_env("simple", obs_neighbour_closest=True)
    n, L = env.n_arms, env.p.length
    assert env_c.observation_size == env.observation_size + 5 * (n - 1)
    from tamarl_jax.envs.observations import local_observations

    obs_c = np.asarray(local_observations(env_c, ps))
    assert obs_c.shape == (n, env_c.observation_size)
    i = env.observation_size - n - (n + 6)  # the new block follows the neighbours' tips
    np.testing.assert_array_equal(obs_c[:, :i], np.asarray(s.obs)[:, :i])
    np.testing.assert_array_equal(obs_c[:, i + 5 * (n - 1):], np.asarray(s.obs)[:, i:])
    x = np.asarray(ps.rod.x, np.float64)
    nn = x.shape[1]
    for j in range(n):
        for c, m in enumerate([(j + d) % n for d in range(1, n)]):
            pairs = [(a, b) for a in range(nn) for b in range(nn)]
            a, b = min(pairs, key=lambda ab: np.sum((x[m, ab[1]] - x[j, ab[0]]) ** 2))
            got = obs_c[j, i + 5 * c: i + 5 * c + 5]
            np.testing.assert_allclose(got[:3], (x[m, b] - x[j, a]) / L, atol=1e-6)
            np.testing.assert_allclose(got[3:], [a / (nn - 1), b / (nn - 1)], atol=1e-6)
