"""The maintenance environment: determinism, C4/C5, progress only at the target, feasibility,
entanglement metric, reward signs, wrappers, layouts, rendering and config errors."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tamarl_jax
from tamarl_jax.envs import ArmsEnv, ConfigError, eval_layouts, load, make_env
from tamarl_jax.envs import tasks as T
from tamarl_jax.envs.arms_env import _layout_sampler
from tamarl_jax.envs.reach import reach_error
from tamarl_jax.envs.render import render, save_video
from tamarl_jax.envs.scripted import reach_policy, wrap_policy
from tamarl_jax.envs.wrappers import AutoResetWrapper, VmapWrapper, multi_agent_view


@pytest.fixture(scope="module")
def simple():
    return make_env("simple")


def rollout_fn(env, policy, length, record):
    def run(key):
        s = env.reset(key)

        def body(s, _):
            s2 = env.step(s, policy(s))
            return s2, record(s, s2)

        return jax.lax.scan(body, s, None, length=length)

    return jax.jit(run)


@pytest.fixture(scope="module")
def scripted_runs():
    """Reach-policy episodes on 3 simple layouts spread out as the scenario was before its
    entanglement pressure (mounts 20 cm apart, kappa_max 8 1/m, no neighbour-sector targets),
    where the blind controller does not hook its neighbours, recording what the checks below need."""
    simple = make_env("simple", target_cross=0.0, mount_spacing=0.2, physics={"kappa_max": 8.0})
    pol = reach_policy(simple)

    def record(s, s2):
        ps, ps2 = s.pipeline_state, s2.pipeline_state
        return dict(assign=ps.tasks.assignment, remaining=ps.tasks.remaining, remaining2=ps2.tasks.remaining,
                    dist2=jnp.linalg.norm(ps2.rod.x[:, -1] - ps.layout.targets[jnp.maximum(ps.tasks.assignment, 0)], axis=-1),
                    t2=ps2.t, metrics=s2.metrics, done=s2.done, reward=s2.reward,
                    arm=s2.info["arm_rewards"], arm_eval=s2.info["arm_rewards_eval"])

    run = rollout_fn(simple, lambda s: pol(s.pipeline_state), simple.max_episode_steps, record)
    keys = jax.random.split(jax.random.PRNGKey(7), 3)
    return jax.vmap(run)(keys)


def test_scripted_controller_completes_the_simple_scenario(scripted_runs):
    final, rec = scripted_runs
    completion = np.asarray(rec["metrics"]["completion_rate"])[:, -1]
    np.testing.assert_allclose(completion, 1.0)
    assert np.all(np.asarray(rec["done"]).max(axis=1) == 1.0)
    assert np.all(np.asarray(rec["metrics"]["nan"]) == 0)


def test_process_advances_only_while_its_arm_holds_the_target(scripted_runs, simple):
    """Whenever a task's remaining work drops, the arm assigned to it was within tolerance at
    every control step of that schedule step; and this happened (the check is not vacuous)."""
    _, rec = scripted_runs
    cs, tol = simple.cfg.schedule.control_steps, simple.cfg.target_tolerance
    assign, rem, rem2 = (np.asarray(rec[k]) for k in ("assign", "remaining", "remaining2"))
    dist, t2 = np.asarray(rec["dist2"]), np.asarray(rec["t2"])
    advanced = 0
    for e in range(assign.shape[0]):
        for i in range(assign.shape[1]):
            dropped = np.nonzero((rem[e, i] - rem2[e, i]).sum(axis=1) > 0)[0]
            if dropped.size == 0:
                continue
            assert t2[e, i] % cs == 0
            for k in dropped:
                arms = np.nonzero(assign[e, i] == k)[0]
                assert arms.size == 1
                window = slice(i - cs + 1, i + 1)
                assert np.all(assign[e, window, arms[0]] == k)
                assert np.all(dist[e, window, arms[0]] <= tol)
                advanced += 1
    assert advanced > 20


def test_reward_terms_have_documented_signs(scripted_runs):
    _, rec = scripted_runs
    m = {k: np.asarray(v) for k, v in rec["metrics"].items()}
    assert np.all((m["r_precision"] >= 0) & (m["r_precision"] <= 1))
    assert np.all(m["r_safety"] <= 0) and np.all(m["r_balance"] <= 0)
    for k in ("r_collab", "r_process_bonus", "r_topo_local", "r_task", "r_throughput", "r_topo"):
        assert np.all(m[k] >= 0), k
    assert m["r_task"].sum() > 0 and m["r_precision"].max() > 0.5
    np.testing.assert_allclose(np.asarray(rec["reward"]), np.asarray(rec["arm"]).mean(-1), rtol=1e-5, atol=1e-6)


def test_topological_penalty_dead_zone_and_process_bonus():
    """Constructed step: |Lk| below lk_safe is not charged, above it the penalty rises from 0 with
    slope 1, an entangled pair adds a3; an arm completing its process gets the bonus."""
    from tamarl_jax.envs import rewards as R
    from tamarl_jax.envs.config import RewardConfig

    n = 3
    lk = jnp.array([[0.0, 0.2, 0.0], [0.2, 0.0, 0.4], [0.0, 0.4, 0.0]])
    pairs = jnp.zeros((n, n), bool).at[1, 2].set(True).at[2, 1].set(True)
    z = jnp.zeros((n,))
    w = RewardConfig()
    kw = dict(topology_reward=True, a3=5.0, lk_safe=0.25, tol=0.05, n_arms=n, assigned=jnp.zeros((n,), bool),
              d_prev=z, d_now=z, work_done_arm=jnp.zeros((n,), bool), unsafe_frac=z, n_proc_done=jnp.int32(0),
              n_task_done=jnp.int32(0), work_total=jnp.int32(0), tp=jnp.float32(0.0), idle=jnp.zeros((n,), bool))
    t = R.compute(w, finished_arm=jnp.array([False, False, True]), lk=lk, pairs=pairs, **kw)
    np.testing.assert_allclose(np.asarray(t.topo_local), [0.0, 0.15 + 5.0, 0.15 + 5.0], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(t.local), 0.0)
    np.testing.assert_array_equal(np.asarray(t.process_bonus), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.asarray(t.arm_eval), [0.0, -0.5 * 5.15, w.process_bonus - 0.5 * 5.15], rtol=1e-6)
    calm = R.compute(w, finished_arm=jnp.zeros((n,), bool), lk=0.6 * lk, pairs=jnp.zeros((n, n), bool), **kw)
    np.testing.assert_array_equal(np.asarray(calm.topo_local), 0.0)  # |Lk| <= 0.24 everywhere


def test_same_seed_same_rollout_and_vmapped_envs_independent(simple):
    n, a = simple.n_arms, simple.action_size

    def policy_for(seed):
        return lambda s: jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(seed), s.pipeline_state.t), (n, a), minval=-1, maxval=1)

    # the unbatched step as conftest's ``simple_reach_states`` compiles it (one program in the
    # suite's shared XLA cache)
    one_step = jax.jit(simple.step)

    def run_a(key):
        s, obs = simple.reset(key), []
        for _ in range(12):
            s = one_step(s, policy_for(1)(s))
            obs.append(np.asarray(s.obs))
        return np.stack(obs)

    k0, k1 = jax.random.PRNGKey(0), jax.random.PRNGKey(1)
    obs0 = run_a(k0)
    np.testing.assert_array_equal(obs0, run_a(k0))
    assert not np.allclose(obs0, run_a(k1))
    venv = VmapWrapper(simple)
    keys = jnp.stack([k0, k1])
    step = jax.jit(venv.step)
    s = jax.jit(venv.reset)(keys)
    s_other = s
    for t in range(12):
        act0 = policy_for(1)(jax.tree.map(lambda x: x[0], s))
        act1 = policy_for(1)(jax.tree.map(lambda x: x[1], s))
        s = step(s, jnp.stack([act0, act1]))
        s_other = step(s_other, jnp.stack([act0, jnp.zeros_like(act1)]))
        # float32 rounding of batched vs unbatched kernels, carried through the implicit solve
        # and the contact iterations (largest measured difference 1.3e-5 over 12 steps)
        np.testing.assert_allclose(np.asarray(s.obs[0]), np.asarray(obs0[t]), rtol=1e-4, atol=3e-5)
        np.testing.assert_array_equal(np.asarray(s.obs[0]), np.asarray(s_other.obs[0]))
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_random_scheduler_actions_never_violate_c4_or_c5():
    env = make_env("simple", schedule={"control_steps": 1, "time_window": 40})
    n, k = env.n_arms, env.cfg.n_targets
    key0 = jax.random.PRNGKey(3)

    def run(key):
        s = env.reset(key)

        def body(s, i):
            sched = jax.random.randint(jax.random.fold_in(key0, i), (k,), 0, n + 1)
            s2 = env.step_scheduled(s, jnp.zeros((n, env.action_size)), sched)
            return s2, (s2.pipeline_state.tasks.assignment, T.ready_mask(s.pipeline_state.tasks, env.spec), sched)

        return jax.lax.scan(body, s, jnp.arange(40))

    final, (assign, ready, sched) = jax.jit(run)(jax.random.PRNGKey(0))
    assign = np.asarray(assign)
    for a in assign:
        busy = a[a >= 0]
        assert len(busy) == len(set(busy.tolist()))
    ts = final.pipeline_state.tasks
    t_start, t_end = np.asarray(ts.t_start), np.asarray(ts.t_end)
    for kk in range(k):
        for m in range(1, env.spec.n_processes[kk]):
            if t_start[kk, m] >= 0:
                assert t_end[kk, m - 1] >= 0 and t_start[kk, m] >= t_end[kk, m - 1] + env.cfg.schedule.latency
    assert float(final.metrics["scheduler_rejected"]) > 0


def _two_arm_env(**kw):
    return make_env("simple", n_arms=2, n_targets=1, mount_spacing=0.1, obstacles={"count": 0}, **kw)


@pytest.fixture(scope="module")
def wrap_runs():
    """(blind env, records of the wrap, of the swing motion and of the wrap through the safety
    layer's backup stage): 300 control steps of two arms 10 cm apart driven to wind around each
    other (one turn per 10 s: the commanded motion is rate limited to about 0.1 m/s at the tips)
    or to swing without winding, on the environment with topology neither observed nor rewarded
    (the dynamics and topology metrics are those of the default one: the policy reads the rod
    state, not the observation). The third run passes the wrap's actions through the layer with
    constraint "none" and backup_tau 0.3 (``BACKUP_TAU``). One program: the motions are a
    vmapped index."""
    from tamarl_jax.safety import SafetyConfig, make_layer

    blind = _two_arm_env(topology={"aware": False, "reward": False})
    wrap, swing = wrap_policy(blind, period_steps=200), wrap_policy(blind, period_steps=200, swing=True)
    layer = make_layer(blind, SafetyConfig(mode="active", constraint="none", backup_tau=BACKUP_TAU))

    def run(which):
        def body(s, _):
            ps = s.pipeline_state
            a = jnp.where(which == 1, swing(ps), wrap(ps))
            a = jnp.where(which == 2, layer(a, ps)[0], a)
            s2 = blind.step(s, a)
            return s2, (s2.metrics, s2.info["arm_rewards"], s2.info["arm_rewards_eval"])

        return jax.lax.scan(body, blind.reset(jax.random.PRNGKey(0)), None, 300)[1]

    rec = jax.device_get(jax.jit(jax.vmap(run))(jnp.arange(3)))
    return blind, *(jax.tree.map(lambda x, i=i: x[i], rec) for i in range(3))


BACKUP_TAU = 0.3


def test_wrapping_two_arms_raises_an_entanglement_event(wrap_runs):
    _, (wrap, _, _), (swing, _, _), _ = wrap_runs
    env = _two_arm_env()
    assert float(np.max(wrap["max_abs_lk"])) > 0.5  # past the entanglement threshold
    assert float(wrap["episode_entangle_events"][-1]) >= 1 and float(wrap["episode_entangled"][-1]) == 1.0
    assert float(wrap["episode_entangled_steps"][-1]) == float(np.sum(wrap["entangled"]))
    assert float(np.max(wrap["r_topo_local"])) > 1.0
    assert float(np.max(swing["max_abs_lk"])) < 0.5 and float(swing["episode_entangle_events"][-1]) == 0
    assert float(np.min(wrap["min_arm_gap"])) > -0.05 * env.p.radius


def test_safety_backup_stage_stops_the_wrap(wrap_runs):
    """The wrap through the layer's backup stage: both arms retract whenever the pair's |Lk|
    reaches BACKUP_TAU, so it never reaches the entanglement threshold. Measured max |Lk| 0.356
    (2-core CPU, float32): 0.056 of overshoot after the stage acts, bounded here by 0.1."""
    _, (wrap, _, _), _, (safe, _, _) = wrap_runs
    assert float(np.max(wrap["max_abs_lk"])) > 0.5
    assert BACKUP_TAU < float(np.max(safe["max_abs_lk"])) < BACKUP_TAU + 0.1
    assert float(safe["episode_entangle_events"][-1]) == 0 and float(np.sum(safe["entangled"])) == 0


def test_topology_flags_change_observations_and_training_reward(wrap_runs):
    blind, (metrics, arm, arm_eval), _, _ = wrap_runs
    aware = _two_arm_env()
    assert aware.observation_size == blind.observation_size + aware.n_arms + 6
    assert aware.global_state_size > blind.global_state_size
    for env in (aware, blind):
        s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        assert s.obs.shape == (env.n_arms, env.observation_size)
        assert s.info["global_state"].shape == (env.global_state_size,)
    # the wrap winds past the penalty's dead zone within 300 steps: the blind env trains without it
    topo_local = np.asarray(metrics["r_topo_local"])
    gap = np.asarray(arm_eval).mean(-1) - np.asarray(arm).mean(-1)
    np.testing.assert_allclose(gap, -blind.cfg.reward.topo_local * topo_local, rtol=1e-4, atol=1e-5)
    assert np.max(topo_local) > 0


def test_auto_reset_draws_a_new_layout_keeps_episode_metrics_and_batches_like_the_per_env_one():
    """An env whose window ends restarts (t = 0) on a new layout and keeps the ended episode's
    metrics; AutoResetWrapper outside the batch (fresh episodes computed only when some env is
    done) gives the same states as the per-env wrapper under vmap, with episodes ending on
    different steps."""
    env = make_env("simple", schedule={"control_steps": 1, "time_window": 3})
    outer = AutoResetWrapper(VmapWrapper(env))
    inner = VmapWrapper(AutoResetWrapper(env))
    s = outer.reset(jax.random.split(jax.random.PRNGKey(0), 3))
    # stagger the episodes: env i is i schedule steps into its window
    ps = s.pipeline_state
    s = s.replace(pipeline_state=ps.replace(tasks=ps.tasks.replace(t=jnp.arange(3, dtype=ps.tasks.t.dtype))))
    a = jnp.zeros((3, env.n_arms, env.action_size))
    so, si = s, s
    step_o, step_i = jax.jit(outer.step), jax.jit(inner.step)
    first = np.asarray(s.pipeline_state.layout.targets[0])
    dones = []
    for i in range(4):
        so, si = step_o(so, a), step_i(si, a)
        dones.append(np.asarray(so.done))
        if i == 2:  # env 0 started at t = 0 of a 3-schedule-step window: it has just ended
            s0 = jax.tree.map(lambda x: x[0], so)
            assert float(s0.done) == 1.0 and float(s0.info["episode_done"]) == 1.0
            assert int(s0.pipeline_state.t) == 0
            assert not np.allclose(np.asarray(s0.pipeline_state.layout.targets), first)
            assert float(s0.info["episode_metrics"]["completion_rate"]) == float(s0.metrics["completion_rate"])
            obs, rew, ds = multi_agent_view(s0)
            assert set(obs) == {f"arm_{j}" for j in range(env.n_arms)} and bool(ds["__all__"])
        for x, y in zip(jax.tree.leaves((so.pipeline_state, so.obs, so.info)), jax.tree.leaves((si.pipeline_state, si.obs, si.info))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    dones = np.array(dones)
    assert dones.sum() >= 3 and not np.all(dones == dones[:, :1])  # resets on different steps


def test_reset_pool_restarts_done_envs_from_its_entries_in_order():
    """With a pool of 2 fresh episodes per env, a done env restarts from entry 0, then 1, then 0
    again (the reuse the index counts); the transition's reward and done are kept; envs not done
    are untouched."""
    env = make_env("simple", schedule={"control_steps": 1, "time_window": 2})
    venv = VmapWrapper(env)
    auto = AutoResetWrapper(venv)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    s = auto.reset(keys)
    ps = s.pipeline_state  # env 1 starts one step into its window: it finishes one step earlier
    s = s.replace(pipeline_state=ps.replace(tasks=ps.tasks.replace(t=jnp.array([0, 1], ps.tasks.t.dtype))))
    pool = auto.reset_pool(jax.random.split(jax.random.PRNGKey(9), 2), 2)
    assert pool.obs.shape[:2] == (2, 2)
    idx = jnp.zeros((2,), jnp.int32)
    a = jnp.zeros((2, env.n_arms, env.action_size))

    @jax.jit
    def step(s, idx):
        em = s.info["episode_metrics"]
        nxt = venv.step(s, a)
        out, idx = auto.reset_done(nxt, em, pool=pool, pool_index=idx)
        return nxt, out, idx

    used = []
    for _ in range(6):
        nxt, s, new_idx = step(s, idx)
        done = np.asarray(nxt.done) > 0
        for e in range(2):
            if done[e]:
                slot = int(idx[e]) % 2
                np.testing.assert_array_equal(np.asarray(s.obs[e]), np.asarray(pool.obs[slot, e]))
                np.testing.assert_array_equal(np.asarray(s.pipeline_state.layout.targets[e]),
                                              np.asarray(pool.pipeline_state.layout.targets[slot, e]))
                used.append((e, slot))
            else:
                np.testing.assert_array_equal(np.asarray(s.obs[e]), np.asarray(nxt.obs[e]))
        np.testing.assert_array_equal(np.asarray(s.done), np.asarray(nxt.done))
        np.testing.assert_array_equal(np.asarray(s.info["arm_rewards"]), np.asarray(nxt.info["arm_rewards"]))
        np.testing.assert_array_equal(np.asarray(new_idx), np.asarray(idx) + done)
        idx = new_idx
    assert [u for u in used if u[0] == 0] == [(0, 0), (0, 1), (0, 0)]
    assert int(idx[1]) == 3


def test_eval_layouts_are_reproducible_and_valid(simple):
    a = eval_layouts(simple, 6, seed=3)
    compiled = _layout_sampler(simple)._cache_size()
    b = eval_layouts("simple", 6, seed=3)
    np.testing.assert_array_equal(np.asarray(a.targets), np.asarray(b.targets))
    c = eval_layouts(simple, 6, seed=4)
    assert not np.allclose(np.asarray(a.targets), np.asarray(c.targets))
    # the fixture is the env the name resolves to, and the later calls reuse the first call's
    # compiled sampler (a fresh jax.jit per call traced and compiled it every time)
    assert simple is make_env("simple")
    assert compiled >= 1 and _layout_sampler(simple)._cache_size() == compiled
    p, cfg = simple.p, simple.cfg
    for i in range(6):
        mounts, targets = np.asarray(a.mounts[i]), np.asarray(a.targets[i])
        err = np.asarray(reach_error(simple.reach, jnp.asarray(mounts), jnp.asarray(targets)))
        assert np.all(err.min(axis=1) <= np.sqrt(3) * cfg.target_jitter + 1e-6)
        ob = a.obstacles
        for c_, r_, act in zip(np.asarray(ob.center[i]), np.asarray(ob.radius[i]), np.asarray(ob.active[i])):
            if not act:
                continue
            horiz = np.linalg.norm(c_[None, :2] - mounts[:, :2], axis=-1)
            above = c_[2] >= -p.length
            assert np.all(~above | (horiz >= r_ + p.radius)), "obstacle on a hanging arm"
            assert np.all(np.linalg.norm(targets - c_, axis=-1) >= r_ + cfg.target_tolerance)
        assert int(a.n_dropped[i]) + int(np.sum(np.asarray(ob.active[i]))) == cfg.obstacles.count


def test_gif_frames_follow_the_motion():
    """With the arms moving only in the first 20 of 100 states, the frames are spread over those
    20 (plus the last state); without motion they are spread over time."""
    from types import SimpleNamespace

    from tamarl_jax.envs.render import motion_frames

    def states(moving):
        x = np.zeros((101, 2, 5, 3))
        x[1:moving + 1, :, :, 0] = np.arange(1, moving + 1)[:, None, None] * 0.01
        x[moving + 1:, :, :, 0] = moving * 0.01
        return [SimpleNamespace(rod=SimpleNamespace(x=xi)) for xi in x]

    f = motion_frames(states(20), 10)
    assert len(f) == 10 and f == sorted(set(f)) and f[0] == 0 and f[-1] == 100
    assert all(i <= 20 for i in f[:-1])
    assert max(np.diff(f[:-1])) - min(np.diff(f[:-1])) <= 1  # even in accumulated motion
    assert motion_frames(states(0), 5) == [0, 25, 50, 75, 100]
    assert motion_frames(states(20)[:4], 10) == [0, 1, 2, 3]


def test_render_and_video(simple, tmp_path):
    s = simple.reset(jax.random.PRNGKey(0))
    frame = render(simple, s)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    path = save_video([frame, frame], str(tmp_path / "roll.gif"))
    assert os.path.getsize(path) > 0


@pytest.mark.parametrize(
    "overrides, message",
    [({"n_arms": 0}, "'n_arms' must be in"), ({"n_targets": 9}, "'n_targets' must be in"),
     ({"schedule": {"time_window": -1}}, "'schedule.time_window'"), ({"speed": 1}, "unknown config field 'speed'"),
     ({"reward": {"precison": 1.0}}, "unknown config field 'reward.precison'"),
     ({"topology": {"aware": 1}}, "'topology.aware' must be true or false"),
     ({"physics": {"radius": -1.0}}, "RodParams.radius"), ({"target_tolerance": 0}, "'target_tolerance'"),
     ({"target_cross": 1.5}, "'target_cross' must be in"),
     ({"schedule": {"rule": "fastest"}}, "'schedule.rule' must be one of"),
     ({"topology": {"lk_release": 0.7}}, "'topology.lk_release' must be in (0.0, 0.5]")],
)
def test_config_errors_name_the_field(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        tamarl_jax.envs.load("simple", **overrides)


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ConfigError, match="known scenarios: .*complex.*medium.*simple"):
        make_env("tiny")


def test_cross_targets_lie_beside_or_behind_a_neighbour():
    """With target_cross = 1 every target is a reach-table tip of some arm i (up to the jitter),
    turned towards an adjacent mount j within target_cross_spread, and reaching at least
    mount_spacing from mount i, i.e. beside or past mount j."""
    env = make_env("simple", target_cross=1.0)
    cfg = env.cfg
    lay = eval_layouts(env, 8, seed=5)
    m = np.asarray(lay.mounts[0])
    from tamarl_jax.envs.layout import neighbours

    adj = neighbours(cfg)
    tab_r, tab_d = np.asarray(env.reach.radial), np.asarray(env.reach.depth)
    jit = np.sqrt(3) * cfg.target_jitter
    for tg in np.asarray(lay.targets).reshape(-1, 3):
        ok = False
        for i in range(cfg.n_arms):
            rel = tg - m[i]
            r = np.hypot(rel[0], rel[1])
            on_table = np.min(np.hypot(tab_r - r, tab_d + rel[2])) <= jit + 1e-6
            for j in np.nonzero(adj[i])[0]:
                u = m[j] - m[i]
                dang = np.angle(np.exp(1j * (np.arctan2(rel[1], rel[0]) - np.arctan2(u[1], u[0]))))
                ok |= on_table and r >= cfg.mount_spacing - jit and abs(dang) <= cfg.target_cross_spread + jit / r
        assert ok, tg


def test_no_cross_rule_keeps_arms_from_crossing_a_busy_arm():
    """Arm 1 is busy at a target to its right; a new target past arm 1's path is nearest to arm
    0's tip, but sending arm 0 there crosses arm 1: the nearest rule sends arm 0, no_cross sends
    arm 2 (whose path is clear), and waits when only crossing arms are free."""
    from tamarl_jax.envs.rules import segment_gap_2d

    # fresh instances, not make_env's shared ones: the test replaces their reach tables below
    near = ArmsEnv(load("simple", n_arms=3, n_targets=2, obstacles={"count": 0}))
    rule = ArmsEnv(load("simple", n_arms=3, n_targets=2, obstacles={"count": 0}, schedule={"rule": "no_cross"}))
    lay = near.sample_layout(jax.random.PRNGKey(0))
    mounts = jnp.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0], [0.15, 0.3, 0.0]])
    targets = jnp.array([[0.25, 0.0, -0.4], [0.2, 0.06, -0.4]])
    lay = lay.replace(mounts=mounts, targets=targets)
    tasks = T.init_state(near.spec, 3).replace(assignment=jnp.array([-1, 0, -1]))
    tips = jnp.array([[0.12, 0.0, -0.4], [0.25, 0.0, -0.4], [0.15, 0.3, -0.4]])
    for env in (near, rule):  # both arms 0 and 2 can reach target 1 from the table
        env._reach = env.reach.replace(radial=jnp.linspace(0.01, 0.3, 25), depth=jnp.full((25,), 0.4))
    pick_near = jax.jit(lambda t: near.greedy(t, lay, tips, None)[1])  # one program each, not op by op
    pick_rule = jax.jit(lambda t: rule.greedy(t, lay, tips, None)[1])
    assert int(pick_near(tasks)) == 1  # arm 0
    assert int(pick_rule(tasks)) == 3  # arm 2
    blocked = tasks.replace(assignment=jnp.array([-1, 0, 1]))
    assert int(pick_rule(blocked)) == 0  # only arm 0 free: wait
    # the 2-D segment gap against dense sampling
    rng = np.random.default_rng(0)
    gap = jax.jit(segment_gap_2d)
    for _ in range(20):
        p0, p1, q0, q1 = rng.uniform(-1, 1, (4, 2))
        s = np.linspace(0, 1, 401)[:, None]
        a, b = p0 + s * (p1 - p0), q0 + s * (q1 - q0)
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))
        got = float(gap(*(jnp.asarray(v) for v in (p0, p1, q0, q1))))
        assert abs(got - brute) < 5e-3 or (brute < 5e-3 and got == 0.0)


def test_shape_check_rule_flags_static_shapes_that_touch_or_link():
    """``predicted_shape`` puts the table tip on a table target at any azimuth; ``shape_conflicts``
    flags sending arm 0 past a hanging arm 1 (its static shape passes within the clearance) and
    not sending it the other way; with clearance 0 only the |Lk| bound decides."""
    from tamarl_jax.envs.rules import shape_conflicts
    from tamarl_jax.envs.reach import predicted_shape

    env = make_env("simple", n_arms=2, n_targets=2, obstacles={"count": 0})
    tab = env.reach
    r = int(np.argmax(np.asarray(tab.radial)))
    rad, dep = float(tab.radial[r]), float(tab.depth[r])
    mount0 = jnp.array([0.0, 0.0, 0.0])
    for phi in (0.3, 2.0, -2.5):
        tgt = mount0 + jnp.array([rad * np.cos(phi), rad * np.sin(phi), -dep])
        np.testing.assert_allclose(np.asarray(predicted_shape(tab, mount0, tgt)[-1]), np.asarray(tgt), atol=1e-5)
    lay = env.sample_layout(jax.random.PRNGKey(0))
    mounts = jnp.array([[0.0, 0.0, 0.0], [0.15, 0.03, 0.0]])
    targets = jnp.array([[rad, 0.0, -dep], [-rad, 0.0, -dep]])  # past arm 1 / away from it
    lay = lay.replace(mounts=mounts, targets=targets)
    x = jnp.asarray(np.stack([np.linspace([0, 0, 0], [0, 0, -0.4], env.p.n_nodes),
                              np.linspace([0.15, 0.03, 0], [0.15, 0.03, -0.4], env.p.n_nodes)]), jnp.float32)
    tasks = T.init_state(env.spec, 2)
    c = np.asarray(shape_conflicts(tab, tasks, lay, x, 0.06, 10.0))
    assert c[0, 0] and not c[1, 0]
    none = np.asarray(shape_conflicts(tab, tasks, lay, x, 0.0, 10.0))
    assert not none.any()
    lk = abs(float(jax.jit(lambda a, b: __import__("tamarl_jax").topology.linking_number(a, b))(
        predicted_shape(tab, mounts[0], targets[0]), x[1])))
    assert bool(shape_conflicts(tab, tasks, lay, x, 0.0, 0.5 * lk)[0, 0]) and lk > 1e-3
