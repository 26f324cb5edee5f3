"""The learned scheduler (``algos.scheduler``): its task-by-task masked distribution against an
enumeration of every joint action, the semi-MDP GAE against a loop written here and against the
plain GAE on the decisions, eq. 27's budget against hand-computed values, the mask over random
rollouts (never a busy arm, an unready or taken process, an unreachable target, or more arms
than eq. 27 allows), the LSTM carry (reset at episode starts, held between decisions, replayed
exactly for the update), its PPO update learning a constructed assignment problem, and one
training update of the whole program."""

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax.algos import scheduler as S
from tamarl_jax.algos.core import make_env_for
from tamarl_jax.algos.gae import gae
from tamarl_jax.algos.registry import make_train
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.checks import ConfigError
from tamarl_jax.envs import make_env
from tamarl_jax.envs import tasks as T
from tamarl_jax.topology import TopoConfig, n_concurrent
from tamarl_jax.train.config import TrainConfigError, from_dict, load_config


def _legal(action, mask, budget):
    """Whether a joint action is one the scheduler can take (written out independently)."""
    taken = set()
    for k, a in enumerate(action):
        if a == 0:
            continue
        if not mask[k, a] or (a - 1) in taken or len(taken) >= budget:
            return False
        taken.add(a - 1)
    return True


@pytest.mark.parametrize("budget", [1, 2, 3])
def test_sequential_choice_is_a_distribution_over_the_legal_joint_actions(budget):
    """Enumerating all (N + 1)^K joint actions: the probabilities of the legal ones sum to 1, the
    illegal ones have probability 0, and 4000 draws are legal with frequencies matching them."""
    rng = np.random.default_rng(budget)
    k, n = 3, 3
    logits = jnp.asarray(rng.normal(size=(k, n + 1)) * 1.5, jnp.float32)
    mask = np.ones((k, n + 1), bool)
    mask[0, 2] = mask[1, 1] = mask[2, 3] = False
    actions = np.array(list(itertools.product(range(n + 1), repeat=k)), np.int32)
    lp = jax.vmap(lambda a: S.sequential_choice(logits, jnp.asarray(mask), budget, action=a)[1])(actions)
    p = np.exp(np.asarray(lp, np.float64))
    legal = np.array([_legal(a, mask, budget) for a in actions])
    assert abs(p[legal].sum() - 1.0) < 1e-5
    assert p[~legal].max() < 1e-30
    draws, _, _ = jax.vmap(lambda key: S.sequential_choice(logits, jnp.asarray(mask), budget, key))(
        jax.random.split(jax.random.PRNGKey(0), 4000))
    draws = np.asarray(draws)
    assert all(_legal(a, mask, budget) for a in draws)
    index = {tuple(a): i for i, a in enumerate(actions)}
    freq = np.bincount([index[tuple(a)] for a in draws], minlength=len(actions)) / len(draws)
    # binomial standard error of each frequency is at most 0.008 at 4000 draws
    np.testing.assert_allclose(freq, p, atol=0.03)
    # the greedy choice is the most likely choice of each task along its own path
    g, _, _ = S.sequential_choice(logits, jnp.asarray(mask), budget, greedy=True)
    assert _legal(np.asarray(g), mask, budget)


def test_sequential_choice_entropy_of_uniform_choices():
    """All logits equal, every choice legal, budget N: task 0 chooses among N + 1, task 1 among N
    (or N + 1 after wait) ...: for K = 1 the entropy is log(N + 1) exactly."""
    n = 4
    _, lp, ent = S.sequential_choice(jnp.zeros((1, n + 1)), jnp.ones((1, n + 1), bool), n, action=jnp.array([2]))
    assert float(ent) == pytest.approx(math.log(n + 1), rel=1e-6)
    assert float(lp) == pytest.approx(-math.log(n + 1), rel=1e-6)


def _gae_loop(decide, reward, done, value, gamma, last, lam):
    """Semi-MDP GAE written as a forward pass over explicit decision segments (one env)."""
    t_len = len(reward)
    dec = [t for t in range(t_len) if decide[t]]
    adv = np.zeros(t_len)
    a_next = 0.0
    for i in reversed(range(len(dec))):
        t0 = dec[i]
        t1 = dec[i + 1] if i + 1 < len(dec) else t_len
        r, ended = 0.0, False
        for t in range(t0, t1):
            r += reward[t]
            if done[t]:
                ended = True
                break
        nxt = 0.0 if ended else (value[t1] if i + 1 < len(dec) else last)
        cont = 0.0 if ended else a_next
        adv[t0] = r + gamma[t0] * nxt - value[t0] + gamma[t0] * lam * cont
        a_next = adv[t0]
    return adv


def test_semi_mdp_gae_against_a_loop_and_the_plain_gae():
    rng = np.random.default_rng(0)
    t_len, e = 24, 3
    # irregular decisions (a restart mid-step included) and episode ends
    decide = rng.random((t_len, e)) < 0.35
    decide[0] = True
    done = rng.random((t_len, e)) < 0.1
    reward = rng.normal(size=(t_len, e))
    value = rng.normal(size=(t_len, e))
    gamma = rng.uniform(0.8, 0.99, size=(t_len, e))
    last = rng.normal(size=(e,))
    adv, ret = S.semi_mdp_gae(jnp.asarray(decide), jnp.asarray(reward, jnp.float32), jnp.asarray(done),
                              jnp.asarray(value, jnp.float32), jnp.asarray(gamma, jnp.float32),
                              jnp.asarray(last, jnp.float32), 0.9)
    for j in range(e):
        ref = _gae_loop(decide[:, j], reward[:, j], done[:, j], value[:, j], gamma[:, j], last[j], 0.9)
        np.testing.assert_allclose(np.asarray(adv[:, j]), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), np.where(decide, np.asarray(adv) + value, 0.0), atol=1e-5)
    # aligned decisions every 3 steps, episode ends at boundaries: GAE over the decisions with
    # rewards summed per interval
    cs = 3
    decide = np.zeros((t_len, e), bool)
    decide[::cs] = True
    done = np.zeros((t_len, e), bool)
    done[11, 0] = done[17, 2] = True
    adv, _ = S.semi_mdp_gae(jnp.asarray(decide), jnp.asarray(reward, jnp.float32), jnp.asarray(done),
                            jnp.asarray(value, jnp.float32), jnp.asarray(gamma, jnp.float32),
                            jnp.asarray(last, jnp.float32), 0.9)
    seg = reward.reshape(t_len // cs, cs, e).sum(1)
    ref, _ = gae(jnp.asarray(seg), jnp.asarray(value[::cs]), jnp.asarray(done.reshape(-1, cs, e).any(1)),
                 jnp.asarray(gamma[::cs]), jnp.asarray(last), 0.9)
    np.testing.assert_allclose(np.asarray(adv[::cs]), np.asarray(ref), rtol=1e-5, atol=1e-5)


def test_weighted_value_norm_counts_only_weighted_entries():
    x = jnp.asarray([1.0, 2.0, 100.0, 3.0])
    w = jnp.asarray([1, 1, 0, 1])
    vn = ValueNorm.init(0.5).update(x, w)
    assert float(vn.stats()[0]) == pytest.approx(2.0, rel=1e-6)
    assert float(vn.stats()[1]) == pytest.approx(math.sqrt(2 / 3), rel=1e-5)
    same = vn.update(x, jnp.zeros(4))
    assert float(same.stats()[0]) == float(vn.stats()[0]) and float(same.debias) == float(vn.debias)


@pytest.fixture(scope="module")
def env_ext():
    """The simple scenario with the built-in assignment off, eq. 27 on, 2 control steps per
    schedule step and a 30-step window (one env object: its reset and step compile once)."""
    return make_env("simple", concurrency=True,
                    schedule={"rule": "external", "control_steps": 2, "time_window": 30, "latency": 1})


def test_eq27_budget_hand_values(env_ext):
    """Eq. 27 with N_max = 4, alpha = 0.1, N_min = 1: |Br| 0 -> 4, 5 -> floor(4 / 1.5) = 2,
    10 -> 2, 29 -> floor(4 / 3.9) = 1, 31 -> max(1, 0) = 1; the env's budget is that cap minus
    the busy arms."""
    cfg = TopoConfig(n_min=1, n_max=4, alpha=0.1)
    for br, want in ((0, 4), (5, 2), (10, 2), (29, 1), (31, 1)):
        assert int(n_concurrent(br, cfg)) == want
    env = env_ext
    s = env.reset(jax.random.PRNGKey(0))
    ps = s.pipeline_state
    assert int(env.scheduler_view(ps).budget) == 4
    busy = ps.replace(braid=ps.braid.replace(length=jnp.int32(5)),
                      tasks=ps.tasks.replace(assignment=jnp.array([0, -1, -1, -1], jnp.int32)))
    view = env.scheduler_view(busy)
    assert int(view.budget) == 1
    full = busy.replace(tasks=busy.tasks.replace(assignment=jnp.array([0, 1, -1, -1], jnp.int32)))
    assert int(env.scheduler_view(full).budget) == 0
    assert not bool(np.any(np.asarray(env.scheduler_view(full).mask)[:, 1:]))


def _random_scheduler(env, seed=0, hidden=8):
    sched = S.Scheduler(env, S.SchedulerConfig(mode="learned", hidden=hidden))
    params, _ = sched.init(jax.random.PRNGKey(seed))
    return sched, params


def test_learned_scheduler_respects_c4_c5_reach_and_eq27_over_random_rollouts(env_ext):
    """An untrained scheduler (near-uniform over its legal choices) and random arm actions on 4
    layouts for 60 control steps: every accepted assignment went to a free arm that can reach the
    target, for a ready, unassigned process, within eq. 27's cap, never two processes to one arm;
    the environment's step assigns nothing itself; successive processes of a task start only
    after the latency (C4); nothing is rejected. The LSTM carry restarts from zeros at t = 0 (a
    stale carry gives the same decision), holds between decisions and moves at each decision."""
    env = env_ext
    sched, params = _random_scheduler(env)
    n, k = env.n_arms, env.cfg.n_targets
    ident = lambda g: g

    def run(key):
        s = sched.with_carry(env.reset(key))

        def body(s, i):
            ks, ka = jax.random.split(jax.random.fold_in(key, i))
            before = s.pipeline_state
            s1, rec = sched.decide(params, ident, s, ks)
            stale = s.replace(info={**s.info, S.CARRY_KEY: jax.tree.map(lambda c: c + 3.0, s.info[S.CARRY_KEY])})
            s1_stale, _ = sched.decide(params, ident, stale, ks)
            act = jax.random.uniform(ka, (n, env.action_size), minval=-1, maxval=1)
            s2 = env.step(s1, act)
            cap = env._n_concurrent(before.braid)
            carry = lambda st: st.info[S.CARRY_KEY][1]
            out = (before.tasks.assignment, T.ready_mask(before.tasks, env.spec), env.reachable(before.layout),
                   s1.pipeline_state.tasks.assignment, s2.pipeline_state.tasks.assignment, rec.action, rec.decide,
                   cap, before.t, carry(s), carry(s1), carry(s1_stale))
            return s2, out

        return jax.lax.scan(body, s, jnp.arange(60))

    final, outs = jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(1), 4))
    pre, ready, reach, post, stepped, action, decide, cap, t, c_in, c_out, c_stale = (np.asarray(x) for x in outs)
    n_assigned = 0
    for e in range(pre.shape[0]):
        for i in range(pre.shape[1]):
            # the step itself only releases arms (no built-in assignment with rule "external")
            assert all(stepped[e, i, j] in (-1, post[e, i, j]) for j in range(n))
            if not decide[e, i]:
                assert not action[e, i].any() and (post[e, i] == pre[e, i]).all()
                np.testing.assert_array_equal(c_out[e, i], c_in[e, i])
                continue
            assert not np.array_equal(c_out[e, i], c_in[e, i])
            if t[e, i] == 0:
                # the same decision from the zeroed carry, to float32 rounding: XLA computes the
                # two decisions' LSTM steps separately and may round them differently (1.5e-8 seen)
                np.testing.assert_allclose(c_out[e, i], c_stale[e, i], rtol=0, atol=1e-7)
            else:
                assert not np.allclose(c_out[e, i], c_stale[e, i])
            new = [(j, post[e, i, j]) for j in range(n) if post[e, i, j] != pre[e, i, j]]
            for j, task in new:
                n_assigned += 1
                assert pre[e, i, j] == -1                      # C5: the arm was free
                assert ready[e, i, task] and task not in pre[e, i]  # C4 and one arm per process
                assert reach[e, i][task, j]
            busy = post[e, i][post[e, i] >= 0]
            assert len(busy) == len(set(busy.tolist()))
            if new:
                assert len(busy) <= cap[e, i]
            # the action holds exactly the accepted choices
            np.testing.assert_array_equal(sorted(np.flatnonzero(action[e, i]).tolist()),
                                          sorted(task for _, task in new))
    assert n_assigned >= 8
    assert (t == 0).sum() >= 4 and decide.sum() >= 4 * 30
    assert float(np.max(np.asarray(final.metrics["scheduler_rejected"]))) == 0.0
    ts = final.pipeline_state.tasks
    t_start, t_end = np.asarray(ts.t_start), np.asarray(ts.t_end)
    for e in range(t_start.shape[0]):
        for kk in range(k):
            for m in range(1, env.spec.n_processes[kk]):
                if t_start[e, kk, m] >= 0:
                    assert t_end[e, kk, m - 1] >= 0 and t_start[e, kk, m] >= t_end[e, kk, m - 1] + 1


def test_external_rule_assigns_nothing_at_reset_and_assign_rejects_illegal_choices(env_ext):
    env = env_ext
    s = env.reset(jax.random.PRNGKey(0))
    assign = jax.jit(env.assign)
    assert (np.asarray(s.pipeline_state.tasks.assignment) == -1).all()
    mask = np.asarray(env.scheduler_mask(s.pipeline_state))
    k0, j0 = [(k, j) for k in range(mask.shape[0]) for j in range(1, mask.shape[1]) if mask[k, j]][0]
    a = np.zeros(env.cfg.n_targets, np.int32)
    a[k0] = j0
    # off a decision point (t = 1): rejected and counted
    off = s.replace(pipeline_state=s.pipeline_state.replace(t=jnp.int32(1)))
    s3 = assign(off, jnp.asarray(a))
    assert (np.asarray(s3.pipeline_state.tasks.assignment) == -1).all()
    assert float(s3.metrics["scheduler_rejected"]) == 1.0
    # at the reset state: accepted, and the arm's observation now points at the target
    s4 = assign(s, jnp.asarray(a))
    assert int(s4.pipeline_state.tasks.assignment[j0 - 1]) == k0
    assert float(s4.metrics["scheduler_rejected"]) == 0.0
    assert not np.array_equal(np.asarray(s4.obs[j0 - 1]), np.asarray(s.obs[j0 - 1]))
    # an arm that cannot reach the target is refused, and so is a busy arm
    unreach = np.argwhere(~np.asarray(env.reachable(s.pipeline_state.layout)))
    assert len(unreach) > 0  # the layout has a (target, arm) pair out of reach
    kk, jj = unreach[0]
    b = np.zeros(env.cfg.n_targets, np.int32)
    b[kk] = jj + 1
    assert float(assign(s, jnp.asarray(b)).metrics["scheduler_rejected"]) == 1.0
    other = [k for k in range(env.cfg.n_targets) if k != k0]
    c = np.zeros(env.cfg.n_targets, np.int32)
    c[other[0]] = j0
    assert float(assign(s4, jnp.asarray(c)).metrics["scheduler_rejected"]) == 1.0


def test_ppo_update_learns_a_constructed_assignment():
    """Two tasks, three arms, random pair features; reward 1 per task given to its nearest arm
    (smallest pairs[..., 0]) among those the earlier task left, 0 for another arm or wait. From a near-uniform start (about 1/4 of
    the choices right), 60 updates on rollouts drawn from the current policy bring the greedy
    choice to the nearest arm in >= 90 % of fresh cases."""
    k, n, g, e, t_len = 2, 3, 5, 16, 8

    class _Env:
        spec = T.make_task_spec(k)
        n_arms = n
        global_state_size = g

    sched = S.Scheduler(_Env(), S.SchedulerConfig(mode="learned", hidden=32, lr=3e-3, epochs=4, ent_coef=0.0))
    params, st = sched.init(jax.random.PRNGKey(0))
    mask = jnp.ones((k, n + 1), bool)

    def draw(key, shape):
        kp, kg = jax.random.split(key)
        pairs = jax.random.uniform(kp, shape + (k, n, 3))
        return pairs, jax.random.normal(kg, shape + (g,))

    def score(a, pairs):
        """Tasks served in order, each right when it takes the nearest arm no earlier task took."""
        d = pairs[..., 0]
        taken = jnp.zeros(d.shape[:-2] + (n,), bool)
        right = 0.0
        for kk in range(k):
            near = jnp.argmin(jnp.where(taken, jnp.inf, d[..., kk, :]), axis=-1) + 1
            right = right + (a[..., kk] == near)
            taken = taken | ((a[..., kk] - 1)[..., None] == jnp.arange(n))
        return right.astype(jnp.float32)

    def rollout(params, key):
        pairs, gs = draw(key, (t_len, e))
        carry = S.zero_carry(32, (e,))

        def step(carry, xs):
            p, x, kk = xs
            carry, logits, v = sched.net.apply(params, carry, x, p)
            a, lp, _ = jax.vmap(S.sequential_choice)(logits, jnp.broadcast_to(mask, (e, k, n + 1)),
                                                      jnp.full((e,), n), jax.random.split(kk, e))
            rec = S.Record(decide=jnp.ones((e,), bool), first=jnp.zeros((e,), bool), gs=x, pairs=p,
                           mask=jnp.broadcast_to(mask, (e, k, n + 1)), budget=jnp.full((e,), n), action=a,
                           log_prob=lp, value_raw=v)
            return carry, (rec, score(a, p))

        _, (rec, r) = jax.lax.scan(step, carry, (pairs, gs, jax.random.split(key, t_len)))
        return rec, r

    @jax.jit
    def train_step(params, st, key):
        rec, r = rollout(params, key)
        done = jnp.ones((t_len, e), bool)  # one decision per episode: a contextual bandit
        return sched.update(params, st, lambda x: x, S.zero_carry(32, (e,)), rec, r, done,
                            jnp.full((t_len, e), 0.99), jnp.zeros((e,)), 0.95)

    @jax.jit
    def accuracy(params, key):
        pairs, gs = draw(key, (512,))
        _, logits, _ = sched.net.apply(params, S.zero_carry(32, (512,)), gs, pairs)
        a = jax.vmap(lambda lg: S.sequential_choice(lg, mask, n, greedy=True)[0])(logits)
        return jnp.mean(score(a, pairs) / k)

    before = float(accuracy(params, jax.random.PRNGKey(99)))
    for i in range(60):
        params, st, info = train_step(params, st, jax.random.PRNGKey(i))
    after = float(accuracy(params, jax.random.PRNGKey(99)))
    assert before < 0.5 and after >= 0.9, (before, after)
    assert np.isfinite(float(info["sched_loss"]))


def _learned_cfg(**kw):
    mcfg, _ = from_dict({"algo": "ta_mappo", "scenario": "simple",
                         "env": {"n_arms": 2, "n_targets": 2, "obstacles": {"count": 0},
                                 "schedule": {"time_window": 3, "control_steps": 2}},
                         "mappo": {"num_envs": 2, "rollout_len": 8, "epochs": 1, "minibatch_size": 32,
                                   "hidden": [16], "reset_pool": 1, **kw},
                         "scheduler": {"mode": "learned", "hidden": 16}})
    return mcfg


def test_training_update_with_the_learned_scheduler():
    """One update of the training program (2 envs, 8-step rollout, decisions every 2 control
    steps, 6-step episodes restarting inside the rollout): 8 decisions, nothing rejected, the
    update's replay of the LSTM from the stored carry reproduces the rollout's log-probabilities
    (its first pass runs the rollout's parameters), finite losses, new scheduler parameters, and
    a carry in the environment state that moved."""
    tr = make_train(_learned_cfg())
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
    ts2, m = jax.jit(lambda s: tr.train_chunk(s, 1))(ts)
    for key in S.METRIC_KEYS:
        assert np.isfinite(np.asarray(m[key])).all(), key
    assert float(m["sched_decisions"][0]) == 8.0
    assert float(m["sched_replay_gap"][0]) < 1e-5
    assert float(m["sched_assign_rate"][0]) > 0
    assert float(m["scheduler_rejected"][0]) == 0.0
    delta = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), ts2.params["scheduler"], ts.params["scheduler"])
    assert max(jax.tree.leaves(delta)) > 0
    assert float(jnp.abs(ts2.env_state.info[S.CARRY_KEY][1]).sum()) > 0


def test_scheduler_config_errors():
    with pytest.raises(ConfigError, match=r"scheduler.mode must be one of \['greedy', 'learned'\]"):
        S.SchedulerConfig(mode="lstm")
    with pytest.raises(ConfigError, match=r"scheduler.epochs must be an integer in \[1, 100\]"):
        S.SchedulerConfig(epochs=0)
    with pytest.raises(TrainConfigError, match="scheduler.lr must be a number in"):
        from_dict({"scheduler": {"mode": "learned", "lr": -1.0}})
    with pytest.raises(TrainConfigError, match="unknown field scheduler.cell"):
        from_dict({"scheduler": {"cell": "gru"}})
    with pytest.raises(TrainConfigError, match="mappo.scheduler is set at the top level"):
        from_dict({"mappo": {"scheduler": {"mode": "learned"}}})
    with pytest.raises(ConfigError, match="mappo.rollout_len must be a multiple of schedule.control_steps = 2"):
        make_train(dataclasses.replace(_learned_cfg(), rollout_len=9, minibatch_size=4))
    with pytest.raises(TrainConfigError, match="set mappo.dynamic_concurrency"):
        from_dict({"env": {"concurrency": True}})
    full, _ = load_config("simple_full")  # TA-MAPPO's full configuration
    assert full.scheduler.learned and full.dynamic_concurrency and full.safety.mode == "active"
    assert full.topology_state and full.topology_reward and full.dynamic_discount and full.risk_head_coef == 0.02
    cfg, _ = from_dict({"mappo": {"dynamic_concurrency": True}, "scheduler": {"mode": "learned"}})
    env = make_env_for(cfg)
    assert env.cfg.concurrency and env.cfg.schedule.rule == "external"
