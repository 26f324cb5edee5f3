"""Task chains, scheduler masking / conflict resolution (C4, C5), greedy rule, progress."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tamarl_jax.envs import tasks as T

SETTINGS = settings(max_examples=20, deadline=None, derandomize=True, database=None)
TABLE1 = [
    [6, 6, 1], [3, 2, 4, 13, 6], [5, 3], [2, 7, 5, 4],
    [1, 10, 8, 3], [6, 5, 6, 6, 7, 5], [2, 5, 4], [7, 3, 4],
]


def step(state, spec, action, at_target):
    state, rejected = T.apply_schedule(state, spec, action)
    state, info = T.advance(state, spec, at_target)
    return state, rejected, info


@partial(jax.jit, static_argnums=(0, 1, 2))
def greedy_episode(spec, n_arms, n_steps):
    """Greedy scheduler, every arm always at its target; returns final state, all_done per step."""
    tips = jnp.zeros((n_arms, 3))
    targets = jnp.zeros((spec.n_tasks, 3))

    def body(s, _):
        a = T.greedy_schedule(s, spec, tips, targets)
        s, _, info = step(s, spec, a, jnp.ones((n_arms,), bool))
        return s, info.all_done

    return jax.lax.scan(body, T.init_state(spec, n_arms), None, length=n_steps)


@partial(jax.jit, static_argnums=(0,))
def random_episode(spec, actions, at_target):
    """Random scheduler actions (T, K) and at-target patterns (T, N); returns per-step traces."""

    def body(s, xs):
        a, at = xs
        mask = T.scheduler_mask(s, spec)
        s1, rejected = T.apply_schedule(s, spec, a)
        s2, _ = T.advance(s1, spec, at)
        trace = dict(
            mask=mask, ready=T.ready_mask(s, spec), rejected=rejected,
            before=s.remaining, assigned=s1.assignment, alloc=T.allocation_tensor(s1, spec),
            current=s1.current, after=s2.remaining,
        )
        return s2, trace

    return jax.lax.scan(body, T.init_state(spec, at_target.shape[1]), (actions, at_target))


def test_table1_encoded_exactly():
    assert [list(c) for c in T.TASK_DURATIONS] == TABLE1
    spec = T.make_task_spec(8)
    assert spec.n_processes == (3, 5, 2, 4, 4, 6, 3, 3)
    assert spec.duration_array.shape == (8, 6)
    for k, chain in enumerate(TABLE1):
        np.testing.assert_array_equal(spec.duration_array[k, : len(chain)], chain)
        assert spec.duration_array[k, len(chain):].sum() == 0
        assert spec.valid[k].sum() == len(chain)
    spec4 = T.make_task_spec(4)
    assert spec4.total_work == 13 + 28 + 8 + 18
    assert spec4.p_max == 5 and spec4.latency == 1


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_single_arm_single_task_known_makespan(latency):
    spec = T.make_task_spec(1, latency=latency)
    final, done = greedy_episode(spec, 1, 24)
    expect = 13 + latency * 2
    assert int(np.argmax(np.asarray(done))) + 1 == expect
    assert int(final.t_end[0, 2]) == expect
    np.testing.assert_array_equal(np.asarray(final.t_start[0]), [0, 6 + latency, 12 + 2 * latency])
    assert float(T.completion_rate(final, spec)) == 1.0
    np.testing.assert_allclose(np.asarray(T.progress(final, spec)), [1.0])


def test_each_task_finishes_at_its_chain_length_with_enough_arms():
    latency = 2
    spec = T.make_task_spec(8, latency=latency)
    final, done = greedy_episode(spec, 8, 50)
    expect = [sum(c) + latency * (len(c) - 1) for c in TABLE1]
    last = np.asarray(final.t_end)[np.arange(8), np.asarray(spec.n_processes) - 1]
    np.testing.assert_array_equal(last, expect)
    assert int(np.argmax(np.asarray(done))) + 1 == max(expect)
    assert np.all(np.asarray(final.assignment) == -1)


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1), latency=st.sampled_from([0, 2]), p_at=st.sampled_from([0.3, 0.8])
)
def test_random_schedules_respect_c4_c5_and_at_target(seed, latency, p_at):
    spec, n_arms, n_steps = T.make_task_spec(4, latency=latency), 3, 40
    rng = np.random.default_rng(seed)
    actions = rng.integers(-1, n_arms + 2, size=(n_steps, 4)).astype(np.int32)
    at_target = rng.random((n_steps, n_arms)) < p_at
    final, tr = random_episode(spec, jnp.asarray(actions), jnp.asarray(at_target))
    tr = jax.tree.map(np.asarray, tr)
    p_idx = np.arange(spec.p_max)

    for t in range(n_steps):
        a, mask, assigned = actions[t], tr["mask"][t], tr["assigned"][t]
        legal = np.array([0 <= x <= n_arms and mask[k, x] for k, x in enumerate(a)])
        n_illegal = int(np.sum((a != 0) & ~legal))
        assert tr["rejected"][t] >= n_illegal
        if n_illegal:
            assert tr["rejected"][t] > 0
        busy = assigned[assigned >= 0]
        assert len(busy) == len(set(busy.tolist()))
        alloc = tr["alloc"][t]
        assert np.all((alloc > 0).sum(axis=0) <= 1) and np.all((alloc > 0).sum(axis=1) <= 1)
        assert np.all(tr["ready"][t][busy])
        cur = tr["current"][t]
        delta = tr["before"][t] - tr["after"][t]
        worked = np.zeros(4, bool)
        for arm, k in enumerate(assigned):
            if k >= 0 and at_target[t, arm]:
                worked[k] = True
        expect = (p_idx[None, :] == cur[:, None]) & worked[:, None]
        np.testing.assert_array_equal(delta, expect.astype(np.int32))
    assert int(final.n_rejected) == int(tr["rejected"].sum())
    assert int(tr["rejected"].sum()) > 0

    ts, te = np.asarray(final.t_start), np.asarray(final.t_end)
    for k in range(4):
        for m in range(1, spec.n_processes[k]):
            if ts[k, m] >= 0:
                assert te[k, m - 1] >= 0 and ts[k, m] >= te[k, m - 1] + latency
    ended = te >= 0
    assert np.all(ts[ended] >= 0) and np.all(te[ended] > ts[ended])
    np.testing.assert_array_equal(np.asarray(final.done), te >= 0)


def test_conflicts_resolved_lower_task_wins():
    spec = T.make_task_spec(3)
    s = T.init_state(spec, 2)
    s, rejected = T.apply_schedule(s, spec, jnp.array([2, 2, 1]))
    np.testing.assert_array_equal(np.asarray(s.assignment), [2, 0])
    assert int(rejected) == 1
    s, rejected = T.apply_schedule(s, spec, jnp.array([1, 0, 2]))
    assert int(rejected) == 2
    np.testing.assert_array_equal(np.asarray(s.assignment), [2, 0])
    assert int(s.n_rejected) == 3
    mask = np.asarray(T.scheduler_mask(s, spec, 2))
    np.testing.assert_array_equal(mask, [[1, 0, 0], [1, 0, 0], [1, 0, 0]])


def test_apply_schedule_concurrency_cap_and_arm_free():
    spec = T.make_task_spec(4)
    s = T.init_state(spec, 4)
    s2, rejected = T.apply_schedule(s, spec, jnp.array([1, 2, 3, 4]), n_concurrent=2)
    np.testing.assert_array_equal(np.asarray(s2.assignment), [0, 1, -1, -1])
    assert int(rejected) == 2
    free = jnp.array([True, False, True, True])
    s3, rejected = T.apply_schedule(s, spec, jnp.array([2, 1, 0, 0]), arm_free=free)
    np.testing.assert_array_equal(np.asarray(s3.assignment), [1, -1, -1, -1])
    assert int(rejected) == 1


def test_greedy_picks_nearest_free_arm_and_respects_concurrency():
    spec = T.make_task_spec(3)
    tips = jnp.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    targets = jnp.array([[2.9, 0, 0], [2.8, 0, 0], [0.2, 0, 0]])
    s = T.init_state(spec, 4)
    np.testing.assert_array_equal(np.asarray(T.greedy_schedule(s, spec, tips, targets)), [4, 3, 1])
    np.testing.assert_array_equal(
        np.asarray(T.greedy_schedule(s, spec, tips, targets, n_concurrent=2)), [4, 3, 0]
    )
    s, _ = T.apply_schedule(s, spec, jnp.array([0, 0, 4]))
    np.testing.assert_array_equal(
        np.asarray(T.greedy_schedule(s, spec, tips, targets, n_concurrent=2)), [3, 0, 0]
    )
    a = T.greedy_schedule(s, spec, tips, targets, n_concurrent=jnp.int32(1))
    np.testing.assert_array_equal(np.asarray(a), [0, 0, 0])
    s, rejected = T.apply_schedule(s, spec, T.greedy_schedule(s, spec, tips, targets))
    assert int(rejected) == 0
    np.testing.assert_array_equal(np.asarray(s.assignment), [-1, 1, 0, 2])


def test_greedy_finishes_all_tasks_with_few_arms():
    spec = T.make_task_spec(8)
    final, done = greedy_episode(spec, 4, 60)
    assert bool(done[-1])
    assert float(T.completion_rate(final, spec)) == 1.0
    assert int(final.n_rejected) == 0
    np.testing.assert_allclose(np.asarray(T.progress(final, spec)), np.ones(8))


def test_advance_info_idle_and_allocation():
    spec = T.make_task_spec(2, latency=1)
    s = T.init_state(spec, 3)
    s, _ = T.apply_schedule(s, spec, jnp.array([3, 0]))
    np.testing.assert_array_equal(np.asarray(T.idle_arms(s, spec, 3)), [True, True, False])
    alloc = np.asarray(T.allocation_tensor(s, spec, 3))
    np.testing.assert_array_equal(alloc, [[0, 0], [0, 0], [1, 0]])
    for _ in range(5):
        s, info = T.advance(s, spec, jnp.array([False, False, True]))
        assert int(info.work) == 1 and int(info.n_processes_done) == 0
    s, info = T.advance(s, spec, jnp.array([False, False, True]))
    assert int(info.n_processes_done) == 1 and int(info.n_tasks_done) == 0
    assert not bool(info.all_done)
    np.testing.assert_array_equal(np.asarray(s.assignment), [-1, -1, -1])
    assert not bool(T.ready_mask(s, spec)[0]) and int(s.countdown[0]) == 1
    np.testing.assert_allclose(float(T.completion_rate(s, spec)), 1 / 8)
    with pytest.raises(ValueError, match="n_arms"):
        T.idle_arms(s, spec, 4)


def test_jit_and_vmap_keep_batch_independent():
    spec = T.make_task_spec(2, latency=0)
    one = T.init_state(spec, 2)
    one, _ = T.apply_schedule(one, spec, jnp.array([1, 2]))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 3), one)
    at = jnp.array([[True, True], [False, True], [False, False]])
    fn = jax.jit(jax.vmap(lambda s, a: T.advance(s, spec, a)))
    out, info = fn(batch, at)
    for b in range(3):
        ref, ref_info = T.advance(one, spec, at[b])
        for x, y in zip(jax.tree.leaves((out, info)), jax.tree.leaves((ref, ref_info))):
            np.testing.assert_array_equal(np.asarray(x)[b], np.asarray(y))
    np.testing.assert_array_equal(np.asarray(info.work), [2, 1, 0])
    masks = jax.vmap(lambda s: T.scheduler_mask(s, spec))(out)
    assert masks.shape == (3, 2, 3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(n_tasks=0), "n_tasks"), (dict(n_tasks=9), "n_tasks"), (dict(n_tasks=2.0), "n_tasks"),
        (dict(n_tasks=True), "n_tasks"), (dict(n_tasks=3, latency=-1), "latency"),
        (dict(n_tasks=3, latency=0.5), "latency"),
    ],
)
def test_config_errors_name_field_and_range(kwargs, field):
    allowed = "1..8" if field == "n_tasks" else ">= 0"
    with pytest.raises(ValueError, match=rf"TaskSpec\.{field} must be .*{allowed}"):
        T.make_task_spec(**kwargs)
    with pytest.raises(ValueError, match="n_arms must be an int >= 1"):
        T.init_state(T.make_task_spec(1), 0)
