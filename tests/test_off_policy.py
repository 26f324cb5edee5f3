"""The off-policy algorithms: replay and the dual pool against reference bookkeeping, TD targets
and the quantile Huber loss against hand computation, the mixer's monotonicity and the attention
critic's symmetry by autodiff and permutation, learning on the point-mass task, exact resume."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tamarl_jax.algos import critics, facmac, maac, maddpg, masac, qddpg
from tamarl_jax.algos import off_policy as OP
from tamarl_jax.algos.registry import config_for, make_train
from tamarl_jax.checks import ConfigError
from tamarl_jax.algos.masac import soft_target
from tamarl_jax.algos.maddpg import td_target
from tamarl_jax.algos.qddpg import quantile_huber_loss
from tamarl_jax.algos.replay import Replay, mixed_counts, sample_mixed
from tamarl_jax.envs.point_mass import PointMassEnv
from tamarl_jax.topology import dynamic_discount

# The learning tests' programs run 200 updates, which at the suite's LLVM level 0 (tests/conftest.py)
# would run several times slower; at level 1 the whole test takes less than at level 3 (2-core CPU,
# alone: MAAC 49 against 61 s, QDDPG 24 against 36 s; compile and run not timed apart here, see
# tests/test_learning.py for that split on the arms task); with XLA's fusion emitters, as
# measured (the rest of the suite turns them off).
FAMILIES = {"maddpg": maddpg, "masac": masac, "qddpg": qddpg, "maac": maac, "facmac": facmac}
COMPILE_OPTIONS = {"xla_backend_optimization_level": 1, "xla_cpu_use_fusion_emitters": True}


# ---------------------------------------------------------------- replay and the dual pool

@settings(max_examples=25, deadline=None)
@given(st.integers(1, 7), st.lists(st.lists(st.booleans(), min_size=4, max_size=4), min_size=1, max_size=9))
def test_ring_buffer_holds_the_last_capacity_masked_rows_in_order(capacity, masks):
    """After any sequence of masked adds of 4-row batches (capacity >= 4), the buffer holds
    exactly the last ``capacity`` rows whose mask was True, row r at position r % capacity
    (a Python list as the reference)."""
    capacity = max(capacity, 4)
    buf = Replay.init({"x": jnp.zeros((2,), jnp.float32)}, capacity)
    add = jax.jit(lambda b, x, m: b.add({"x": x}, m))
    kept, counter = [], 0
    for m in masks:
        rows = np.arange(counter, counter + 4, dtype=np.float32)
        counter += 4
        x = np.stack([rows, -rows], 1)
        buf = add(buf, x, np.array(m))
        kept += [r for r, keep in zip(rows, m) if keep]
    assert int(buf.added) == len(kept)
    assert int(buf.size) == min(len(kept), capacity)
    assert int(buf.ptr) == len(kept) % capacity
    for i, r in enumerate(kept[-capacity:]):
        pos = (len(kept) - len(kept[-capacity:]) + i) % capacity
        np.testing.assert_array_equal(np.asarray(buf.data["x"][pos]), [r, -r])


def test_dual_pool_batches_take_the_configured_share_and_never_read_an_empty_pool():
    n = 50
    normal = Replay.init({"x": jnp.zeros(())}, 64).add({"x": jnp.arange(10, dtype=jnp.float32)})
    empty = Replay.init({"x": jnp.zeros(())}, 64)
    # an empty pool's rows hold garbage (NaN here): no sample may contain any of it
    garbage = empty.replace(data={"x": jnp.full((64,), jnp.nan)})
    risky = garbage.add({"x": 100 + jnp.arange(3, dtype=jnp.float32)})
    draw = jax.jit(lambda a, b, k: sample_mixed(a, b, k, n, 0.7))
    keys = jax.random.split(jax.random.PRNGKey(0), 400)
    xs, counts = jax.vmap(lambda k: draw(normal, risky, k))(keys)
    xs = np.asarray(xs["x"])
    # round(0.7 * 50) = 35 from the normal pool in every batch, and only from the rows it holds
    assert np.all(np.asarray(counts) == 15)
    assert np.all((xs[:, :35] >= 0) & (xs[:, :35] <= 9)) and np.all(np.isin(xs[:, 35:], [100, 101, 102]))
    # uniform over the rows held: each of the 10 normal rows about 1/10 of 400 * 35 draws
    freq = np.bincount(xs[:, :35].astype(int).ravel(), minlength=10) / xs[:, :35].size
    np.testing.assert_allclose(freq, 0.1, atol=0.012)  # 4 binomial standard deviations
    # an empty risky pool: the whole batch from the normal pool, no NaN read
    xs, counts = jax.vmap(lambda k: draw(normal, garbage, k))(keys[:20])
    assert np.all(np.asarray(counts) == 0) and np.all(np.isfinite(np.asarray(xs["x"])))
    # only the risky pool holds data (before any safe transition): all from it
    nan_normal = garbage
    xs, counts = draw(nan_normal, risky, keys[0])
    assert int(counts) == n and np.all(np.isin(np.asarray(xs["x"]), [100, 101, 102]))
    assert int(mixed_counts(normal, risky, 128, 0.7)) == 90


# ---------------------------------------------------------------- targets and losses

def test_td_targets_against_hand_computed_values():
    r = jnp.array([[1.0, -2.0], [0.5, 0.0]])
    d = jnp.array([0.9, 0.0])  # the second transition is terminal
    q2 = jnp.array([[10.0, 20.0], [30.0, 40.0]])
    np.testing.assert_allclose(td_target(r, d, q2), [[10.0, 16.0], [0.5, 0.0]], rtol=1e-6)
    # SAC: the minimum of the twins minus alpha log pi of the next action
    twins = jnp.stack([q2, q2 - jnp.array([[1.0, -1.0], [0.0, 0.0]])])  # twin 2 lower for arm 0, higher for arm 1
    logp = jnp.array([[-1.0, 2.0], [0.0, 0.0]])
    # arm 0: 1 + 0.9 (min(10, 9) - 0.2 (-1)) = 1 + 0.9 * 9.2; arm 1: -2 + 0.9 (20 - 0.4)
    np.testing.assert_allclose(soft_target(r, d, twins, logp, 0.2), [[1 + 0.9 * 9.2, -2 + 0.9 * 19.6], [0.5, 0.0]],
                               rtol=1e-6)


def test_quantile_huber_loss_against_a_direct_evaluation():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(3, 2, 5)).astype(np.float32)
    target = (rng.normal(size=(3, 2, 4)) * 2).astype(np.float32)
    kappa = 0.7
    total = 0.0
    for b in range(3):
        for a in range(2):
            s = 0.0
            for i in range(5):
                tau = (2 * i + 1) / 10
                for j in range(4):
                    u = target[b, a, j] - pred[b, a, i]
                    h = 0.5 * u * u if abs(u) <= kappa else kappa * (abs(u) - 0.5 * kappa)
                    s += abs(tau - (u < 0)) * h / kappa / 4
            total += s
    np.testing.assert_allclose(float(quantile_huber_loss(jnp.asarray(pred), jnp.asarray(target), kappa)), total / 6,
                               rtol=1e-5)


def test_polyak_update_and_own_action_rows():
    t = {"w": jnp.array([1.0, 2.0])}
    o = {"w": jnp.array([3.0, -2.0])}
    np.testing.assert_allclose(OP.polyak(t, o, 0.25)["w"], [1.5, 1.0])
    own = jnp.array([[[1.0], [2.0], [3.0]]])  # (B=1, N=3, A=1)
    stored = jnp.array([[[-1.0], [-2.0], [-3.0]]])
    joint = OP.with_own_action(own, stored)[0, ..., 0]
    np.testing.assert_array_equal(joint, [[1, -2, -3], [-1, 2, -3], [-1, -2, 3]])


@pytest.mark.parametrize("make", [lambda per_arm: critics.CentralQ((8,), 2, per_arm=per_arm),
                                  lambda per_arm: critics.AttentionQ(8, 2, (8,), per_arm=per_arm)])
def test_per_arm_critic_is_each_arms_critic_at_its_own_joint_action(make):
    """The ``per_arm`` form (one joint action per arm, as the policy gradients use it) gives arm
    j's value at row j's joint action: the plain critic evaluated at that joint action, arm j's
    output, for every j in turn."""
    n, b = 3, 5
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    gs, obs = jax.random.normal(k[0], (b, 4)), jax.random.normal(k[1], (b, n, 6))
    joint = OP.with_own_action(jax.random.normal(k[2], (b, n, 2)), jax.random.normal(k[3], (b, n, 2)))
    plain, per_arm = make(False), make(True)
    p = plain.init(jax.random.PRNGKey(1), gs, obs, joint[:, 0])
    got = np.asarray(per_arm.apply(p, gs, obs, joint))
    want = np.stack([np.asarray(plain.apply(p, gs, obs, joint[:, j]))[:, j] for j in range(n)], 1)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("algo", ["maddpg", "masac"])
def test_critic_loss_bootstraps_the_target_networks_with_the_stored_discount(algo):
    """The critic loss on a constructed batch equals its TD error recomputed from the networks:
    target critic and (MADDPG) target actor at s', times the stored discount per transition (a
    terminal transition, d = 0, regresses on its reward alone); the online networks' parameters
    differ from the targets', so swapping them would show."""
    cfg = config_for(algo, hidden=(8,), critic_hidden=(8,))
    L = FAMILIES[algo.removeprefix("ta_")].make(cfg, 2)
    b, n, o, g = 6, 3, 5, 4
    k = jax.random.split(jax.random.PRNGKey(0), 8)
    smp = OP.Sample(obs=jax.random.normal(k[0], (b, n, o)), global_state=jax.random.normal(k[1], (b, g)),
                    action=jnp.tanh(jax.random.normal(k[2], (b, n, 2))), reward=jax.random.normal(k[3], (b, n)),
                    next_obs=jax.random.normal(k[4], (b, n, o)), next_global_state=jax.random.normal(k[5], (b, g)),
                    discount=jnp.array([0.99, 0.5, 0.0, 0.9, 0.0, 0.3]))
    init = lambda s: {"actor": L.actor.init(jax.random.PRNGKey(s), smp.obs[:, 0]),
                      "critic": L.critic_init(jax.random.PRNGKey(s + 1), smp.global_state, smp.obs, smp.action)}
    params, target = {**init(10), "log_alpha": jnp.log(0.2)}, init(20)
    key = jax.random.PRNGKey(3)
    loss, _ = L.critic_loss(params["critic"], params, target, smp, key)
    q = lambda p, s, ob, a: np.asarray(L.critic.apply(p, s, ob, a)[..., 0])
    if algo == "maddpg":
        a2 = np.tanh(np.asarray(L.actor.apply(target["actor"], smp.next_obs)))
        y = np.asarray(smp.reward) + np.asarray(smp.discount)[:, None] * q(target["critic"], smp.next_global_state,
                                                                           smp.next_obs, a2)
        want = np.mean((q(params["critic"], smp.global_state, smp.obs, smp.action) - y) ** 2)
    else:
        a2, logp2 = OP.policy_sample(L.actor, True, params["actor"], smp.next_obs, key)  # SAC: the online actor
        q2 = q(target["critic"], smp.next_global_state, smp.next_obs, a2).min(0)
        y = np.asarray(smp.reward) + np.asarray(smp.discount)[:, None] * (q2 - 0.2 * np.asarray(logp2))
        want = np.sum(np.mean((q(params["critic"], smp.global_state, smp.obs, smp.action) - y[None]) ** 2, axis=(1, 2)))
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)


def test_transitions_store_the_dynamic_discount_and_cut_it_at_terminal_steps():
    env = PointMassEnv(horizon=3)
    cfg = config_for("ta_maddpg", num_envs=4, rollout_len=6, buffer_size=64, risky_buffer_size=64,
                                      learning_starts=10_000, hidden=(8,), critic_hidden=(8,))
    tr = make_train(cfg, env)
    normal, risky = jax.jit(lambda ts: tr.collect(ts)[0])(tr.init(jax.random.PRNGKey(1)))
    for pool in (normal, risky):
        k = int(pool.size)
        status = np.asarray(pool.data["status"][:k])
        disc = np.asarray(pool.data["discount"][:k])
        done = np.isclose(np.asarray(pool.data["global_state"][:k, -1]), 1 / 3)  # the step before the window end
        want = np.asarray(dynamic_discount(jnp.asarray(status), env.topo_cfg)) * (~done)
        np.testing.assert_allclose(disc, want, rtol=1e-6)
    assert int(normal.size) + int(risky.size) == 24


# ---------------------------------------------------------------- critics

def test_mixer_is_monotone_in_every_utility():
    mixer = critics.MonotonicMixer(embed=8, hyper_hidden=16)
    gs = jax.random.normal(jax.random.PRNGKey(0), (64, 5))
    q = 3 * jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    for seed in range(3):
        p = mixer.init(jax.random.PRNGKey(seed), q[:1], gs[:1])
        jac = jax.vmap(jax.grad(lambda qi, g: mixer.apply(p, qi, g)))(q, gs)
        assert np.all(np.asarray(jac) >= 0) and np.any(np.asarray(jac) > 0)


def test_attention_critic_is_invariant_to_the_order_of_the_other_arms():
    n, o, a = 4, 6, 3
    net = critics.AttentionQ(embed=16, heads=4, hidden=(16,))
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    gs, obs, act = jax.random.normal(k[0], (2, 5)), jax.random.normal(k[1], (2, n, o)), jax.random.normal(k[2], (2, n, a))
    p = net.init(jax.random.PRNGKey(3), gs, obs, act)
    q = np.asarray(net.apply(p, gs, obs, act)[..., 0])
    perm = np.array([0, 3, 1, 2])  # arm 0 kept, the others reordered
    qp = np.asarray(net.apply(p, gs, obs[:, perm], act[:, perm])[..., 0])
    np.testing.assert_allclose(qp[:, 0], q[:, 0], rtol=1e-5, atol=1e-6)
    # and equivariant: every arm's value moves with it
    np.testing.assert_allclose(qp, q[:, perm], rtol=1e-5, atol=1e-6)
    # the others do matter
    act2 = act.at[:, 2].add(1.0)
    assert np.max(np.abs(np.asarray(net.apply(p, gs, obs, act2)[..., 0])[:, 0] - q[:, 0])) > 1e-4


# ---------------------------------------------------------------- configuration

@pytest.mark.parametrize("field,value,match", [
    ("alpha_mix", 1.0, r"offpolicy.alpha_mix must be in \(0, 1\)"),
    ("buffer_size", 4, r"offpolicy.buffer_size must be an integer in \[num_envs = 16"),
    ("tau", 0.0, r"offpolicy.tau must be in \(0, 1\]"),
    ("attention_embed", 30, "offpolicy.attention_embed must be a multiple of attention_heads = 4"),
    ("risky_tp", -1.0, "offpolicy.risky_tp must be null or > 0"),
])
def test_bad_off_policy_fields_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        config_for("ta_masac", **{field: value})


def test_shipped_config_serves_off_policy_algorithms_and_round_trips():
    from tamarl_jax.algos.scheduler import SchedulerConfig
    from tamarl_jax.train.config import TrainConfigError, from_dict, load_config, to_dict

    mcfg, rcfg = load_config("simple", algo="ta_masac")
    assert isinstance(mcfg, OP.OffPolicyConfig) and mcfg.dual_pool and mcfg.dynamic_discount
    assert from_dict(to_dict(mcfg, rcfg)) == (mcfg, rcfg)
    plain, _ = load_config("simple", algo="maddpg")
    assert not (plain.dual_pool or plain.topology_state or plain.topology_reward or plain.dynamic_discount)
    with pytest.raises(TrainConfigError, match="unknown field offpolicy.epochs"):
        from_dict({"algo": "masac", "offpolicy": {"epochs": 3}})
    with pytest.raises(TrainConfigError, match="offpolicy.scheduler must be the greedy rule"):
        from_dict({"algo": "masac", "scheduler": {"mode": "learned"}})
    assert SchedulerConfig().mode == "greedy"


# ---------------------------------------------------------------- learning and resume

def _evaluator(tr, env, n=64, seed=5):
    """params -> mean episode return of the deterministic policy on n fixed point-mass episodes
    (one compiled program for every set of parameters)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)

    @jax.jit
    def mean_return(params):
        def episode(k):
            s = env.reset(k)
            s, _ = jax.lax.scan(lambda s, _: (env.step(s, tr.act(params, s.obs)), None), s, None, env.horizon)
            return s.metrics["episode_return"]

        return jnp.mean(jax.vmap(episode)(keys))

    return lambda params: float(mean_return(params))


@pytest.mark.parametrize("algo", ["ta_maddpg", "ta_masac", "qddpg", "maac", "facmac"])
def test_each_algorithm_learns_the_point_mass_task_and_resumes_exactly(tmp_path, algo):
    """200 updates (8,000 env steps, 1,000 gradient steps) from a seed. Measured (2-core CPU),
    mean return of 64 deterministic episodes: untrained -21.0 (the arms stay put), uniform
    random actions -29.8; trained, as compiled here (level 1), TA-MADDPG -7.1, TA-MASAC -6.7,
    QDDPG -5.9, MAAC -7.2, FACMAC -17.6 (at level 3: QDDPG -5.9, MAAC -7.2, FACMAC -15.4; the
    trained return depends on the program's rounding, which training amplifies)."""
    from tamarl_jax.train import checkpoint as ckpt

    env = PointMassEnv()
    cfg = config_for(algo, num_envs=8, rollout_len=5, grad_steps=5, batch_size=64, buffer_size=5000,
                                      risky_buffer_size=1000, learning_starts=400, actor_lr=1e-3, critic_lr=1e-3,
                                      hidden=(64, 64), critic_hidden=(64, 64), attention_embed=32, tau=0.01)
    tr = make_train(cfg, env)
    ts0 = jax.jit(tr.init, compiler_options=COMPILE_OPTIONS)(jax.random.PRNGKey(0))
    evaluate = _evaluator(tr, env)
    before = evaluate(ts0.params)
    chunk = jax.jit(lambda t: tr.train_chunk(t, 100), compiler_options=COMPILE_OPTIONS)
    ts1, m1 = chunk(ts0)
    ts2, m2 = chunk(ts1)
    after = evaluate(ts2.params)
    print(f"{algo}: untrained {before:.2f}, trained {after:.2f}")
    # learning starts in the update whose rollout reaches learning_starts = 400 env steps (the 10th)
    assert int(ts2.grad_steps) == 5 * (200 - 9)
    assert np.all(np.isfinite(np.asarray(m2["critic_loss"])))
    assert before < -20.0
    assert after > (-12.0 if algo != "facmac" else -18.0), after
    # the checkpoint after 100 updates, replay buffers included, restored and trained on: the
    # uninterrupted run's state bit for bit
    ckpt.save(ckpt.manager(str(tmp_path / "ck")), 100, ts1, {"update": 100})
    restored, _, _ = ckpt.restore(str(tmp_path / "ck"), jax.eval_shape(tr.init, jax.random.PRNGKey(0)))
    for x, y in zip(jax.tree.leaves(ts2), jax.tree.leaves(chunk(restored)[0])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_off_policy_run_through_the_cli_trains_evaluates_and_writes_its_metrics(tmp_path):
    """`tamarl train --algo ta_maddpg` on a tiny arms config (the shared config file with an
    ``offpolicy:`` section): the driver trains, evaluates and writes its files with the
    off-policy metrics. With a warning cost (SAC-Lagrangian; a WARNING threshold so low that
    most steps cost 1, J_c mostly above the budget of 2): the state carries the cost critic, its target
    and the multiplier, each update's multiplier is the dual step of the previous one on its
    logged expected cost, max(0, lambda + lr (J_c - budget)), rising above the budget and falling
    below, and the cost critic's loss is logged once learning starts."""
    import json

    from tamarl_jax.cli import main

    import yaml
    from tests.test_train_cli import TINY

    with open(TINY) as f:
        data = yaml.safe_load(f)
    data["env"]["schedule"] = {"time_window": 3}
    data["offpolicy"] = {"num_envs": 2, "rollout_len": 4, "num_updates": 4, "grad_steps": 2, "batch_size": 8,
                         "buffer_size": 64, "risky_buffer_size": 16, "learning_starts": 8, "hidden": [16],
                         "critic_hidden": [16]}
    data["env"]["topology"] = {"tp_warning": 0.001}
    data["cost"] = {"kind": "warning", "budget": 2.0, "multiplier": "dual", "lr": 0.25, "init": 1.0}
    data["offpolicy"]["learning_starts"] = 16  # learning starts in the second update
    data["run"].update(seeds=1, eval_every=0, gif=False)
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    assert main(["train", "--config", str(path), "--algo", "ta_masac", "--out", str(out), "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["algo"] == "ta_masac" and "offpolicy" in res["config"] and res["updates"] == 4
    assert "completion_rate" in res["final_eval"]
    import csv

    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {"critic_loss", "actor_loss", "replay_size", "risky_size", "risky_share", "alpha"} <= set(rows[0])
    col = lambda k: np.array([float(r[k]) for r in rows])
    lam, jc, closs = col("lagrange_multiplier"), col("cost_episode"), col("cost_value_loss")
    assert lam[0] == 1.0 and np.any(jc[:-1] > 2.0)
    np.testing.assert_allclose(lam[1:], np.maximum(0.0, lam[:-1] + 0.25 * (jc[:-1] - 2.0)), rtol=1e-5)
    # above the budget the multiplier rises, below it falls (measured J_c 3, 9, 12, 0)
    np.testing.assert_array_equal(np.sign(np.diff(lam)), np.sign(jc[:-1] - 2.0))
    assert np.isnan(closs[0]) and np.all(np.isfinite(closs[1:]))
    from tamarl_jax.train import build, load_config
    from tamarl_jax.train.runner import seed_keys

    mcfg, rcfg = load_config(str(path), algo="ta_masac")
    shape = jax.eval_shape(build(mcfg).init, seed_keys(rcfg))
    assert set(shape.target) == {"actor", "critic", "cost_critic"} and shape.cost.value.shape == (1,)
