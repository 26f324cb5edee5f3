"""The learned scheduler of the hierarchical control (paper Section 4.4): an LSTM policy that
assigns ready processes to free arms, trained by PPO on the eq. 25 reward as a semi-MDP.

Decisions. The environment's built-in assignment is off (``schedule.rule`` "external"); the
scheduler acts at decision points, states at a schedule-step boundary
(``ArmsEnv.decision_point``: t % control_steps == 0, the reset state included), before the arms
act, through ``ArmsEnv.assign``. Its action is the environment's (K,) scheduler action (per task
k: 0 = wait, j + 1 = arm j), drawn task by task in index order: task k chooses among wait and
the arms legal for it (``SchedulerView.mask``: its process ready and unassigned, C4; the arm
free, C5; eq. 27's cap; the arm able to reach the target) that no task before k took in this
action, while eq. 27's budget of arms lasts. Every drawn action is legal by construction, so
the environment's count of rejected choices stays 0. log pi(a | s) = sum_k log pi_k(a_k | s,
a_<k); the entropy bonus is the sum of the per-task conditional entropies along the drawn path.

Policy. h_i = LSTM(h_{i-1}, tanh(W x_i)) with x_i the (normalised) global state at decision i;
h advances at decision points only and starts from zeros at the first decision of an episode.
The logit of (task k, arm j) is an MLP of [h_i, pairs_kj] (``SchedulerView.pairs``: tip-target
distance, reach error, work left), the logit of wait for task k an MLP of [h_i, mean_j
pairs_kj], and V(h_i) a linear head: scores per pair, so arms and tasks are told apart by their
features, not by their index.

Semi-MDP. Decision i at control step t_i earns R_i, the sum of the scheduler rewards (eq. 25,
``info["scheduler_reward"]``) of control steps t_i .. t_{i+1} - 1, and is discounted by
gamma_i per schedule step (the fixed gamma, or eq. 28's gamma of the topology status at t_i);
``semi_mdp_gae`` computes GAE over the decisions inside the control-step sequence. The window's
end is terminal. The return of the last decision of a rollout is bootstrapped from V of the
rollout's final state, itself a decision point when rollout_len is a multiple of control_steps
(required) and no physics failure restarted an environment mid-step.

Update. PPO (clipped surrogate, clipped value loss on ``ValueNorm``-ed returns, entropy bonus)
over all decisions of the rollout, full batch, ``epochs`` passes, with its own Adam; truncated
back-propagation through time over the rollout: the LSTM is re-run over the rollout's control
steps from the carry stored at its first step, with the same resets and the same hold between
decisions, so that unchanged parameters reproduce the rollout's log-probabilities.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from tamarl_jax.algos.layers import dense, orthogonal
from tamarl_jax.algos.losses import clipped_surrogate, clipped_value_error, weighted_mean
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.checks import Checker, is_int, is_num

MODES = ("greedy", "learned")
CARRY_KEY = "scheduler_carry"  # the LSTM carry (c, h) in the env state's info, split with the envs
NEG = -1e9  # logit of an illegal choice: exp() underflows to 0 without the NaN gradients of -inf


@dataclasses.dataclass(frozen=True)
class SchedulerConfig:
    """The scheduler of the arms' training (a YAML ``scheduler:`` section).

    mode: "greedy" (the environment's built-in rule, ``schedule.rule``) or "learned" (this
    module's LSTM policy; the environment's rule becomes "external"). hidden: width of the
    embedding, the LSTM and the score MLPs. lr: Adam step size. epochs: full-batch PPO passes per
    update. clip_eps: PPO clip range. vf_coef / ent_coef: value-loss and entropy weights.
    max_grad_norm: global gradient-norm clip. value_norm_beta: decay of the return moments.
    The discount is the arms' (the config's ``gamma``, eq. 28 with ``dynamic_discount``), per
    schedule step; GAE's lambda is the on-policy config's ``gae_lambda``.
    """

    mode: str = "greedy"
    hidden: int = 64
    lr: float = 3e-4
    epochs: int = 4
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    value_norm_beta: float = 0.99

    def __post_init__(self):
        need, num, integer = Checker("scheduler", self).need, is_num, is_int
        need(self.mode in MODES, "mode", f"one of {list(MODES)}")
        need(integer(self.hidden) and 1 <= self.hidden <= 4096, "hidden", "an integer in [1, 4096]")
        need(num(self.lr) and 0 < self.lr < 1, "lr", "a number in (0, 1)")
        need(integer(self.epochs) and 1 <= self.epochs <= 100, "epochs", "an integer in [1, 100]")
        need(num(self.clip_eps) and 0 < self.clip_eps < 1, "clip_eps", "a number in (0, 1)")
        for f in ("vf_coef", "ent_coef", "max_grad_norm"):
            need(num(getattr(self, f)) and 0 <= getattr(self, f) <= 100, f, "a number in [0, 100]")
        need(num(self.value_norm_beta) and 0 < self.value_norm_beta < 1, "value_norm_beta", "a number in (0, 1)")

    @property
    def learned(self) -> bool:
        return self.mode == "learned"


class SchedulerNet(nn.Module):
    """One decision: (carry (c, h) each (..., H), global state x (..., G), pairs (..., K, N, F))
    -> (carry', logits (..., K, N + 1) with column 0 = wait, normalised value (...))."""

    hidden: int = 64

    @nn.compact
    def __call__(self, carry, x, pairs):
        e = nn.tanh(dense(self.hidden, np.sqrt(2))(x))
        carry, h = nn.OptimizedLSTMCell(self.hidden, recurrent_kernel_init=orthogonal())(carry, e)
        hp = jnp.broadcast_to(h[..., None, None, :], pairs.shape[:-1] + (self.hidden,))
        z = nn.tanh(dense(self.hidden, np.sqrt(2))(jnp.concatenate([hp, pairs], -1)))
        arm = dense(1, 0.01)(z)[..., 0]
        task = jnp.mean(pairs, axis=-2)
        hk = jnp.broadcast_to(h[..., None, :], task.shape[:-1] + (self.hidden,))
        w = nn.tanh(dense(self.hidden, np.sqrt(2))(jnp.concatenate([hk, task], -1)))
        wait = dense(1, 0.01)(w)[..., 0]
        v = dense(1, 1.0)(h)[..., 0]
        return carry, jnp.concatenate([wait[..., None], arm], -1), v


def zero_carry(hidden: int, batch: tuple = ()) -> tuple:
    """The LSTM's initial carry (c, h), zeros of shape batch + (hidden,)."""
    z = jnp.zeros(batch + (hidden,), jnp.float32)
    return (z, z)


def sequential_choice(logits: jax.Array, mask: jax.Array, budget: jax.Array, key: Optional[jax.Array] = None,
                      action: Optional[jax.Array] = None, greedy=False):
    """The task-by-task masked categorical of one environment; returns (action (K,) int32,
    log-probability (), entropy ()).

    logits, mask (K, N + 1); budget () arms that may still be made busy. Task k's choices are
    wait (always) and the arms j with mask[k, j + 1] not taken by a task before k while budget
    minus the arms taken so far is positive. With ``action`` its probability is evaluated (no
    draw); otherwise the action is drawn with ``key``, or the most likely choice of each task
    where ``greedy`` (a Python or traced bool). The entropy is the sum of the per-task
    conditional entropies along the path."""
    k_tasks, n1 = logits.shape
    chex.assert_shape(mask, (k_tasks, n1))
    n = n1 - 1
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, k_tasks)
    given = jnp.zeros((k_tasks,), jnp.int32) if action is None else jnp.asarray(action, jnp.int32)

    def task(carry, xs):
        free, left = carry
        lg, m, kk, a_given = xs
        legal = m & jnp.concatenate([jnp.ones((1,), bool), free & (left > 0)])
        logp = jax.nn.log_softmax(jnp.where(legal, lg, NEG))
        if action is not None:
            a = a_given
        else:
            drawn = jax.random.categorical(kk, jnp.where(legal, lg, NEG))
            a = jnp.where(greedy, jnp.argmax(logp), drawn).astype(jnp.int32)
        ent = -jnp.sum(jnp.where(legal, jnp.exp(logp) * logp, 0.0))
        took = a > 0
        free = free & ~(took & (jnp.arange(n) == a - 1))
        return (free, left - took.astype(jnp.int32)), (a, logp[a], ent)

    init = (jnp.ones((n,), bool), jnp.asarray(budget, jnp.int32))
    _, (a, lp, ent) = jax.lax.scan(task, init, (logits, mask, keys, given))
    return a, jnp.sum(lp), jnp.sum(ent)


def semi_mdp_gae(decide, reward, done, value, gamma, last_value, lam: float):
    """(advantages, returns) (T, ...) of the decisions in a control-step sequence (0 elsewhere).

    decide[t]: a decision was made at step t; reward[t]: the reward of step t; done[t]: the
    episode ended after step t; value[t]: V of the decision state at t; gamma[t]: the decision's
    discount per decision interval; last_value: V of the state after the last step (the next
    decision). Decision i at t_i earns R_i = sum of reward[t_i .. t_{i+1} - 1];
    delta_i = R_i + gamma_i (1 - end_i) V_{i+1} - V_i, A_i = delta_i + gamma_i lambda (1 - end_i)
    A_{i+1}, with end_i: the episode ended before the next decision. Rewards before the first
    decision of the sequence belong to none and are dropped."""
    f = reward.dtype

    def back(carry, xs):
        r_acc, v_next, a_next = carry
        d, r, e, v, g = xs
        live = 1.0 - e.astype(f)
        r_acc, v_next, a_next = r_acc * live + r, v_next * live, a_next * live
        delta = r_acc + g * v_next - v
        adv = delta + g * lam * a_next
        keep = lambda new, old: jnp.where(d, new, old)
        carry = (keep(jnp.zeros_like(r_acc), r_acc), keep(v, v_next), keep(adv, a_next))
        return carry, jnp.where(d, adv, 0.0)

    z = jnp.zeros_like(last_value, f)
    _, adv = jax.lax.scan(back, (z, last_value.astype(f), z), (decide, reward, done, value, gamma), reverse=True)
    return adv, jnp.where(decide, adv + value, 0.0)


@struct.dataclass
class Record:
    """What one control step stores for the scheduler's update (leading axes (T, E) once
    stacked): decide, first (a fresh episode: the carry restarts), the raw global state gs
    (G,), pairs (K, N, F), mask (K, N + 1), budget, action (K,), log_prob, value_raw (the
    normalised V behind the decision)."""

    decide: jax.Array
    first: jax.Array
    gs: jax.Array
    pairs: jax.Array
    mask: jax.Array
    budget: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value_raw: jax.Array


@struct.dataclass
class SchedState:
    """The scheduler's training state beside the arms': optimiser state and return moments."""

    opt_state: object
    value_norm: ValueNorm


@dataclasses.dataclass(frozen=True)
class Scheduler:
    """The learned scheduler of one environment and config (see the module docstring)."""

    env: object
    cfg: SchedulerConfig

    @property
    def net(self) -> SchedulerNet:
        return SchedulerNet(self.cfg.hidden)

    @property
    def tx(self) -> optax.GradientTransformation:
        return optax.chain(optax.clip_by_global_norm(self.cfg.max_grad_norm), optax.adam(self.cfg.lr, eps=1e-5))

    def init(self, key: jax.Array) -> tuple[dict, SchedState]:
        """(network parameters, training state)."""
        k, n = self.env.spec.n_tasks, self.env.n_arms
        params = self.net.init(key, zero_carry(self.cfg.hidden), jnp.zeros((self.env.global_state_size,)),
                               jnp.zeros((k, n, 3)))
        return params, SchedState(opt_state=self.tx.init(params), value_norm=ValueNorm.init(self.cfg.value_norm_beta))

    def with_carry(self, state):
        """``state`` (a brax State, single or batched) with a zero LSTM carry in its info."""
        batch = state.done.shape
        return state.replace(info={**state.info, CARRY_KEY: zero_carry(self.cfg.hidden, batch)})

    def _forward(self, params, norm, carry, gs, pairs, first):
        carry = jax.tree.map(lambda c: jnp.where(first, 0.0, c), carry)
        new, logits, v = self.net.apply(params, carry, norm(gs), pairs)
        return carry, new, logits, v

    def decide(self, params, norm, state, key: jax.Array, deterministic=False):
        """(state after the scheduler's action, Record) for one environment's brax ``state``
        (with ``with_carry``'s info entry): at a decision point the action is drawn (or the most
        likely one where ``deterministic``) and applied with ``env.assign``, and the carry
        advances; elsewhere nothing changes. ``norm`` normalises the global state."""
        s = state.pipeline_state
        view = self.env.scheduler_view(s)
        first = s.t == 0
        gs = state.info["global_state"]
        carry, new, logits, v = self._forward(params, norm, state.info[CARRY_KEY], gs, view.pairs, first)
        a, logp, _ = sequential_choice(logits, view.mask, view.budget, key, greedy=deterministic)
        a = jnp.where(view.decide, a, 0)
        carry = jax.tree.map(lambda n_, o: jnp.where(view.decide, n_, o), new, carry)
        state = self.env.assign(state, a)
        state = state.replace(info={**state.info, CARRY_KEY: carry})
        rec = Record(decide=view.decide, first=first, gs=gs, pairs=view.pairs, mask=view.mask, budget=view.budget,
                     action=a, log_prob=logp, value_raw=v)
        return state, rec

    def value(self, params, norm, state) -> jax.Array:
        """Normalised V of one environment's next decision from ``state`` (the rollout's end)."""
        s = state.pipeline_state
        view = self.env.scheduler_view(s)
        return self._forward(params, norm, state.info[CARRY_KEY], state.info["global_state"], view.pairs,
                             s.t == 0)[3]

    def replay(self, params, norm, carry0, rec: Record):
        """(logits (T, E, K, N + 1), normalised values (T, E)) of the stored steps ``rec``
        re-run from the carry ``carry0`` (E, H) at the rollout's first step."""
        def step(carry, r):
            carry, new, logits, v = self._forward(params, norm, carry, r.gs, r.pairs, r.first[:, None])
            carry = jax.tree.map(lambda n_, o: jnp.where(r.decide[:, None], n_, o), new, carry)
            return carry, (logits, v)

        return jax.lax.scan(step, carry0, rec)[1]

    def loss(self, params, norm, vn: ValueNorm, carry0, rec: Record, adv, ret):
        """PPO loss of the scheduler over the rollout's decisions; (loss, info)."""
        c = self.cfg
        logits, v = self.replay(params, norm, carry0, rec)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        _, logp, ent = jax.vmap(sequential_choice)(flat(logits), flat(rec.mask), flat(rec.budget),
                                                   action=flat(rec.action))
        w = flat(rec.decide)
        ratio = jnp.exp(logp - flat(rec.log_prob))
        pg = clipped_surrogate(ratio, flat(adv), c.clip_eps, weight=w)
        v_loss = 0.5 * weighted_mean(clipped_value_error(flat(v), flat(rec.value_raw), vn.normalize(flat(ret)),
                                                         c.clip_eps), w)
        entropy = weighted_mean(ent, w)
        total = pg + c.vf_coef * v_loss - c.ent_coef * entropy
        kl = weighted_mean((ratio - 1) - jnp.log(jnp.maximum(ratio, 1e-30)), w)
        gap = jnp.max(jnp.where(w, jnp.abs(logp - flat(rec.log_prob)), 0.0))
        return total, {"sched_pg_loss": pg, "sched_value_loss": v_loss, "sched_entropy": entropy, "sched_kl": kl,
                       "sched_replay_gap": gap}

    def update(self, params, st: SchedState, norm, carry0, rec: Record, reward, done, gamma, last_value_raw, lam):
        """One PPO update of the scheduler on a rollout: (params, SchedState, metrics).
        reward, done, gamma (T, E) per control step; last_value_raw (E,) the normalised V of
        the state after the rollout."""
        vn = st.value_norm
        value = vn.denormalize(rec.value_raw)
        adv, ret = semi_mdp_gae(rec.decide, reward, done, value, gamma, vn.denormalize(last_value_raw), lam)
        vn = vn.update(ret, rec.decide)
        grad = jax.value_and_grad(lambda p: self.loss(p, norm, vn, carry0, rec, adv, ret), has_aux=True)

        def epoch(carry, _):
            p, o = carry
            (loss, info), g = grad(p)
            upd, o = self.tx.update(g, o, p)
            return (optax.apply_updates(p, upd), o), {**info, "sched_loss": loss, "sched_grad_norm": optax.tree.norm(g)}

        (params, opt), info = jax.lax.scan(epoch, (params, st.opt_state), None, self.cfg.epochs)
        n_dec = jnp.sum(rec.decide)
        # the first pass runs the rollout's parameters: the replayed log-probabilities must be the
        # rollout's (a check of the carry's storage, resets and holds), up to float rounding
        gap = info.pop("sched_replay_gap")[0]
        info = {**jax.tree.map(jnp.mean, info), "sched_replay_gap": gap}
        info.update(sched_decisions=n_dec.astype(jnp.float32),
                    sched_assign_rate=jnp.sum(rec.decide[..., None] * (rec.action > 0)) / jnp.maximum(n_dec, 1),
                    sched_return=weighted_mean(ret, rec.decide))
        return params, SchedState(opt_state=opt, value_norm=vn), info


# metrics the learned scheduler adds to every update's row
METRIC_KEYS = ("sched_loss", "sched_pg_loss", "sched_value_loss", "sched_entropy", "sched_kl", "sched_grad_norm",
               "sched_decisions", "sched_assign_rate", "sched_return", "sched_replay_gap")
