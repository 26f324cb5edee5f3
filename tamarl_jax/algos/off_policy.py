"""The off-policy algorithms (MADDPG, MASAC, QDDPG, MAAC, FACMAC and their topology-aware
variants) as one jit/vmap-able program: the collect-insert-sample-update scan.

One update = a ``lax.scan`` of ``rollout_len`` steps of ``num_envs`` auto-resetting
environments (``algos.rollout``), each step's joint transitions inserted into the replay buffer
(``algos.replay``), then ``grad_steps`` gradient steps (a second ``lax.scan``), each on a batch
of ``batch_size`` joint transitions sampled from it: a critic step, an actor step, a temperature
step for the stochastic actors, and Polyak averaging of the target networks,
theta' <- (1 - tau) theta' + tau theta. ``Trainer.train_chunk(state, n)`` scans ``n`` updates
and ``jax.jit(jax.vmap(trainer.train))(keys)`` trains several seeds in one program, replay
buffers included: they are part of the state, so checkpoints carry them and a resumed run
continues bit for bit.

The algorithms differ only in their networks and losses: one module each (``maddpg``,
``masac``, ``qddpg``, ``maac``, ``facmac``), whose ``make(cfg, action_size)`` returns an
``actor_critic.Losses``; ``algos.registry`` pairs each algorithm name with its module. Common to all:
a parameter-shared actor over the local observations (they carry the arm one-hot); critics on the
global state and the joint action; observations and global states normalised by running moments
(``params["obs_norm"]``, updated after each rollout, as in MAPPO); uniform random actions for the
first ``learning_starts`` env steps, and no gradient step before them.

A stored transition is (o, s, a, r, o', s', d, status): local observations (N, O), global state
(G,), the executed action (N, A) (after the safety layer: the critic learns the value of what
the arms did), the arms' rewards (N,), the pre-reset next observations and global state, the
discount d = gamma_t (1 - terminal) and the topology status of s_t. gamma_t is eq. 28's discount
of the status of s_t with ``dynamic_discount``, else ``gamma``, per schedule step
(``discount_per_schedule_step``: raised to 1 / control_steps). The window end is terminal with
``time_limit = "terminal"`` (the critic then sees the time left), a truncation that bootstraps
with ``"bootstrap"``. TD targets are r + d Q'(s', a') with each algorithm's a' and Q'.

TA variants (``ta_<algo>``): the topology state and reward in the environment, the dynamic
discount, and the dual experience pool: a transition is risky when the status of s_t or of s_t+1
is WARNING or ENTANGLED (or TP(s_t) >= ``risky_tp`` when set); risky transitions go to a second
buffer of ``risky_buffer_size`` rows, and each batch takes round(alpha_mix B) transitions from
the normal pool and the rest from the risky one while both hold data (``replay.sample_mixed``).
Each switch is a separate field, for ablations.

Constraint (a ``cost:`` section, ``algos.cost`` and ``algos.cost_q``): every family can learn
under an entanglement cost with a budget, as SAC-Lagrangian / DDPG-Lagrangian. The stored
transition then carries its team cost c (``cost.step_costs`` of the statuses of s_t and
s_t+1), a centralised cost critic Q_c learns it by TD beside the family's critic, the actor
minimises (L_actor + lambda Q_c) / (1 + lambda), and the multiplier takes one step per update
on the rollout's expected cost of an episode, as in the on-policy family.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tamarl_jax.algos import cost as C
from tamarl_jax.algos import cost_q as CQ
from tamarl_jax.algos.actor_critic import Losses, Sample, policy_sample, polyak, with_own_action
from tamarl_jax.algos.core import (
    STATS_KEY,
    TOPOLOGY_SWITCHES,
    CommonConfig,
    Trainer,
    input_norm_init,
    input_norm_update,
    normalise_inputs,
    make_env_for,
    step_discount,
)
from tamarl_jax.algos.replay import Replay, sample_mixed
from tamarl_jax.algos.rollout import EnvBatch, reduce_records, step_record
from tamarl_jax.checks import ConfigError, is_int, is_num, is_widths
from tamarl_jax.envs import api
from tamarl_jax.topology import WARNING

__all__ = ["OffPolicyConfig", "OffPolicyState", "make_train", "Losses", "Sample", "policy_sample", "polyak",
           "with_own_action", "METRIC_KEYS", "TA_SWITCHES"]

TA_SWITCHES = TOPOLOGY_SWITCHES + ("dual_pool",)
# the off-policy update's metrics (per update; the losses and Q averaged over its gradient steps, NaN
# before learning starts): replay_size / risky_size rows held by the normal / risky pool,
# risky_share the share of the sampled batches drawn from the risky pool, risky_transitions the
# risky transitions collected in the update, grad_steps the gradient steps taken so far
METRIC_KEYS = ("critic_loss", "actor_loss", "q_mean", "alpha", "policy_entropy", "replay_size", "risky_size",
               "risky_share", "risky_transitions", "grad_steps")
# with a cost: the rollout's expected cost of an episode, the multiplier the update used and the
# cost critic's TD loss (averaged over the gradient steps; NaN before learning starts)
COST_METRIC_KEYS = ("cost_episode", "lagrange_multiplier", "cost_value_loss")


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig(CommonConfig):
    """Static configuration of an off-policy run (a YAML ``offpolicy:`` section); the fields
    every algorithm has are ``core.CommonConfig``'s.

    dual_pool: the TA variants' dual experience pool (set from ``algo`` by the registry, like the
    topology switches). num_envs / rollout_len: parallel envs per seed and env steps per update.
    grad_steps: gradient steps per update. batch_size: joint transitions per gradient step
    (Table 3: 128). buffer_size: rows of the (normal) replay buffer. risky_buffer_size: rows of
    the risky pool. alpha_mix: the share of a batch drawn from the normal pool (0.7).
    risky_tp: TP threshold that also makes a transition risky (None: the status alone).
    learning_starts: env steps per seed of uniform random actions before learning. actor_lr /
    critic_lr (Table 3: 1e-4) / alpha_lr: Adam rates. tau: Polyak rate of the target networks.
    max_grad_norm: global-norm gradient clip (0: none). critic_hidden: the critics' MLP widths.
    explore_noise: standard deviation of the Gaussian exploration noise of the deterministic
    actors, added before the tanh (in units of the pre-squash action). init_alpha: initial
    entropy temperature of the stochastic actors; target_entropy: their temperature's target
    entropy per arm [nats] (None: -A). n_quantiles / huber_kappa: QDDPG's quantiles and Huber
    threshold. attention_heads / attention_embed: MAAC's critic. mixing_embed: FACMAC's mixer
    width. reward_scale: factor on the stored rewards. scheduler: must be the greedy rule (the
    learned scheduler trains with the on-policy update only). cost: the constraint (a YAML
    ``cost:`` section, ``algos.cost``; its critic_lr is the cost critic's Adam rate and its gamma
    the cost's discount per control step).
    """

    SECTION: ClassVar[str] = "offpolicy"

    algo: str = "ta_masac"
    num_envs: int = 16
    rollout_len: int = 4
    num_updates: int = 1000
    max_grad_norm: float = 10.0
    dual_pool: bool = True
    grad_steps: int = 4
    batch_size: int = 128
    buffer_size: int = 50_000
    risky_buffer_size: int = 10_000
    alpha_mix: float = 0.7
    risky_tp: Optional[float] = None
    learning_starts: int = 1024
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 3e-4
    tau: float = 0.005
    critic_hidden: tuple = (256, 256)
    explore_noise: float = 0.3
    init_alpha: float = 0.1
    target_entropy: Optional[float] = None
    n_quantiles: int = 32
    huber_kappa: float = 1.0
    attention_heads: int = 4
    attention_embed: int = 128
    mixing_embed: int = 32
    reward_scale: float = 1.0
    cost: C.CostConfig = C.CostConfig()

    @property
    def env_steps_per_update(self) -> int:
        """Control steps of one seed's environments per update: num_envs * rollout_len."""
        return self.num_envs * self.rollout_len

    def validate(self) -> "OffPolicyConfig":
        """Self after checking every field; raises ConfigError naming the first bad field."""
        c = self.check_common()
        need = c.need
        c.flags("dual_pool")
        for f in ("grad_steps", "batch_size", "n_quantiles", "attention_heads", "attention_embed", "mixing_embed"):
            need(is_int(getattr(self, f)) and getattr(self, f) >= 1, f, "an integer >= 1")
        need(is_int(self.learning_starts) and self.learning_starts >= 0, "learning_starts", "an integer >= 0")
        step_rows = self.num_envs
        for f in ("buffer_size", "risky_buffer_size"):
            need(is_int(getattr(self, f)) and step_rows <= getattr(self, f) <= 10_000_000, f,
                 f"an integer in [num_envs = {step_rows}, 10000000] (one env step's transitions must fit)")
        need(is_num(self.alpha_mix) and 0 < self.alpha_mix < 1, "alpha_mix", "in (0, 1)")
        need(self.risky_tp is None or (is_num(self.risky_tp) and self.risky_tp > 0), "risky_tp", "null or > 0")
        for f in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha", "huber_kappa", "reward_scale"):
            need(is_num(getattr(self, f)) and getattr(self, f) > 0, f, "> 0")
        need(is_num(self.tau) and 0 < self.tau <= 1, "tau", "in (0, 1]")
        need(is_num(self.explore_noise) and 0 <= self.explore_noise <= 10, "explore_noise", "in [0, 10]")
        need(self.target_entropy is None or is_num(self.target_entropy), "target_entropy", "null or a number")
        need(is_widths(self.critic_hidden), "critic_hidden", "a non-empty list of positive integers")
        need(self.attention_embed % self.attention_heads == 0, "attention_embed",
             f"a multiple of attention_heads = {self.attention_heads}")
        need(isinstance(self.cost, C.CostConfig), "cost", "a CostConfig")
        need(not self.scheduler.learned, "scheduler",
             "the greedy rule (the learned scheduler trains with the on-policy algorithms only)")
        return self


@struct.dataclass
class OffPolicyState:
    """Everything an off-policy run carries between updates (one seed; vmapped for several):
    params {"actor", "critic", ["log_alpha"], ["obs_norm"]}, target {"actor", "critic"},
    opt_state per trained part, replay (a ``Replay``, or (normal, risky) with the dual pool),
    env_state, key, update, env_steps (per seed), grad_steps (gradient steps taken), cost (the
    Lagrange multiplier, ``cost.Multiplier``; None without a cost; its critic is
    ``params["cost_critic"]`` with a target of the same key)."""

    params: dict
    target: dict
    opt_state: dict
    replay: Any
    env_state: Any
    key: jax.Array
    update: jax.Array
    env_steps: jax.Array
    grad_steps: jax.Array
    cost: Any = None


def _optimizer(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    adam = optax.adam(lr)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam) if max_grad_norm > 0 else adam


def make_train(config: OffPolicyConfig, family: Callable, env=None) -> Trainer:
    """Build the training functions of ``config`` with the family ``family`` (a module's
    ``make(cfg, action_size) -> Losses``); ``env`` defaults to ``core.make_env_for(config)``.
    Returns a ``core.Trainer`` (init, train_chunk, train, act, collect; no GAE)."""
    cfg = config.validate()
    env = make_env_for(cfg) if env is None else env
    n, a_size = env.n_arms, env.action_size
    envs = EnvBatch(env, cfg.num_envs, cfg.reset_pool, cfg.safety)
    topo_cfg, control_steps = envs.topo_cfg, envs.control_steps
    execute = envs.executor()
    L = family(cfg, a_size)
    tx_actor = _optimizer(cfg.actor_lr, cfg.max_grad_norm)
    tx_critic = _optimizer(cfg.critic_lr, cfg.max_grad_norm)
    tx_alpha = optax.adam(cfg.alpha_lr)
    target_entropy = -float(a_size) if cfg.target_entropy is None else float(cfg.target_entropy)
    cost_on = cfg.cost.enabled
    if cost_on and topo_cfg is None:
        raise ConfigError("cost.kind must be 'none' for an environment without topology")
    cost_critic, cost_own = CQ.networks(cfg.critic_hidden)
    tx_cost = _optimizer(cfg.cost.critic_lr, cfg.max_grad_norm)

    norm = normalise_inputs

    def explore(params, obs, key, deterministic):
        """Actions (..., N, A) of the current policy on raw observations: tanh of the mean where
        ``deterministic``, else the exploration policy (tanh-Gaussian sample, or the deterministic
        action with Gaussian noise of ``explore_noise`` before the tanh)."""
        o = norm(params, obs)[0]
        out = L.actor.apply(params["actor"], o)
        mean, log_std = out if L.stochastic else (out, jnp.log(jnp.maximum(cfg.explore_noise, 1e-12)))
        if key is None or deterministic is True:
            return jnp.tanh(mean)
        noise = jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        if not L.stochastic and cfg.explore_noise == 0:
            noise = jnp.zeros_like(mean)
        return jnp.where(deterministic, jnp.tanh(mean), jnp.tanh(mean + noise))

    def example_row(es):
        one = lambda x: x[0]
        return {"obs": one(es.obs), "global_state": one(api.global_state(es)),
                "action": jnp.zeros((n, a_size), jnp.float32), "reward": jnp.zeros((n,), jnp.float32),
                "next_obs": one(es.obs), "next_global_state": one(api.global_state(es)),
                "discount": jnp.zeros((), jnp.float32), "status": jnp.zeros((), jnp.int32),
                **({"cost": jnp.zeros((), jnp.float32)} if cost_on else {})}

    def init(key: jax.Array) -> OffPolicyState:
        k_a, k_c, k_env, key = jax.random.split(key, 4)
        es = envs.reset(k_env)
        obs1 = jnp.zeros((1, n, env.observation_size), jnp.float32)
        gs1 = jnp.zeros((1, env.global_state_size), jnp.float32)
        params = {"actor": L.actor.init(k_a, obs1[:, 0]),
                  "critic": L.critic_init(k_c, gs1, obs1, jnp.zeros((1, n, a_size), jnp.float32))}
        opt = {"actor": tx_actor.init(params["actor"]), "critic": tx_critic.init(params["critic"])}
        if L.stochastic:
            params["log_alpha"] = jnp.log(jnp.float32(cfg.init_alpha))
            opt["log_alpha"] = tx_alpha.init(params["log_alpha"])
        multiplier = None
        if cost_on:
            params[CQ.COST_KEY] = cost_critic.init(jax.random.fold_in(k_c, 1), gs1, obs1,
                                                   jnp.zeros((1, n, a_size), jnp.float32))
            opt[CQ.COST_KEY] = tx_cost.init(params[CQ.COST_KEY])
            multiplier = C.Multiplier.init(cfg.cost)
        target = {k: params[k] for k in ("actor", "critic", CQ.COST_KEY) if k in params}
        if cfg.obs_norm:
            params[STATS_KEY] = input_norm_init(env, cfg.obs_norm_std_min, es.obs, api.global_state(es))
        row = example_row(es)
        replay = Replay.init(row, cfg.buffer_size)
        if cfg.dual_pool:
            replay = (replay, Replay.init(row, cfg.risky_buffer_size))
        z = jnp.zeros((), jnp.int32)
        return OffPolicyState(params=params, target=target, opt_state=opt, replay=replay, env_state=es, key=key,
                              update=z, env_steps=z, grad_steps=z, cost=multiplier)

    def risky(status, next_status, tp):
        r = (status >= WARNING) | (next_status >= WARNING)
        return r | (tp >= cfg.risky_tp) if cfg.risky_tp is not None else r

    def rollout_step(carry, _):
        params, replay, s, key, pool, pool_index, steps = carry
        key, k_act, k_rand = jax.random.split(key, 3)
        act = explore(params, s.obs, k_act, False)
        uniform = jax.random.uniform(k_rand, act.shape, minval=-1.0, maxval=1.0)
        act = jnp.where(steps < cfg.learning_starts, uniform, act)
        act, sinfo = execute(act, s)
        gs = api.global_state(s)
        status, tp = api.status(s), api.topological_pressure(s)
        s2, (final_gs, final_obs, next_status), pool_index = envs.step(s, act, pool, pool_index)
        reward = api.arm_rewards(s2)
        bad = ~jnp.all(jnp.isfinite(reward), axis=-1) | ~jnp.all(jnp.isfinite(final_obs), axis=(-2, -1))
        reward = jnp.where(jnp.isfinite(reward), reward, 0.0)
        terminal = s2.done > 0
        if cfg.time_limit == "bootstrap":
            terminal = terminal & ~(api.truncated(s2) > 0)
        disc = step_discount(cfg, status, topo_cfg, control_steps) * (1.0 - terminal.astype(jnp.float32))
        rows = {"obs": s.obs, "global_state": gs, "action": act, "reward": cfg.reward_scale * reward,
                "next_obs": final_obs, "next_global_state": final_gs, "discount": disc,
                "status": status.astype(jnp.int32)}
        if cost_on:
            rows["cost"] = C.step_costs(status, next_status, cfg.cost.kind)
        # a transition whose next state is not finite is not stored (counted in nonfinite_steps)
        keep = ~bad
        is_risky = risky(status, next_status, tp)
        if cfg.dual_pool:
            normal, rsk = replay
            replay = (normal.add(rows, keep & ~is_risky), rsk.add(rows, keep & is_risky))
        else:
            replay = replay.add(rows, keep)
        ep = step_record(s2, reward, bad, sinfo)
        ep["risky_transitions"] = jnp.sum(is_risky.astype(jnp.float32))
        if cost_on:
            ep["step_cost"] = jnp.where(keep, rows["cost"], jnp.nan)
        return (params, replay, s2, key, pool, pool_index, steps + cfg.num_envs), (ep, gs, s.obs)

    def collect(ts: OffPolicyState):
        """One rollout of ``rollout_len`` steps inserted into the replay: (replay, step records,
        env state, key, pool index, the rollout's global states and observations)."""
        key, k_pool = jax.random.split(ts.key)
        pool, pool_index = envs.pool(k_pool)
        carry0 = (ts.params, ts.replay, ts.env_state, key, pool, pool_index, ts.env_steps)
        (_, replay, es, key, _, pool_index, _), (ep, gs, obs) = jax.lax.scan(rollout_step, carry0, None,
                                                                             cfg.rollout_len)
        return replay, ep, es, key, pool_index, gs, obs

    def draw(params, replay, key):
        """(Sample of batch_size, number of rows from the risky pool, the rows' costs or None)."""
        if cfg.dual_pool:
            rows, n_risky = sample_mixed(replay[0], replay[1], key, cfg.batch_size, cfg.alpha_mix)
        else:
            rows, n_risky = replay.sample(key, cfg.batch_size), jnp.zeros((), jnp.int32)
        obs, gs = norm(params, rows["obs"], rows["global_state"])
        nobs, ngs = norm(params, rows["next_obs"], rows["next_global_state"])
        return Sample(obs=obs, global_state=gs, action=rows["action"], reward=rows["reward"], next_obs=nobs,
                      next_global_state=ngs, discount=rows["discount"]), n_risky, rows.get("cost")

    def cost_step(params, target, opt, b, cost, key):
        """The cost critic's TD step (the target actor's next action) -> (params, opt, loss)."""
        a2, _ = policy_sample(L.actor, L.stochastic, target["actor"], b.next_obs, key)
        loss = lambda cp: CQ.td_loss(cost_critic, cp, target[CQ.COST_KEY], b.global_state, b.obs, b.action, cost,
                                     (b.discount > 0).astype(jnp.float32), b.next_global_state, b.next_obs, a2,
                                     cfg.cost.gamma)
        c_loss, g = jax.value_and_grad(loss)(params[CQ.COST_KEY])
        upd, o = tx_cost.update(g, opt[CQ.COST_KEY], params[CQ.COST_KEY])
        return {**params, CQ.COST_KEY: optax.apply_updates(params[CQ.COST_KEY], upd)}, {**opt, CQ.COST_KEY: o}, c_loss

    def actor_objective(lam):
        """The family's actor loss, or its Lagrangian with the cost critic's penalty."""
        if not cost_on:
            return L.actor_loss

        def loss(ap, params, b, key):
            k_own, k_pen = jax.random.split(key)
            a_loss, a_info = L.actor_loss(ap, params, b, k_own)
            own, _ = policy_sample(L.actor, L.stochastic, ap, b.obs, k_pen)
            pen = CQ.penalty(cost_own, params[CQ.COST_KEY], b.global_state, b.obs, b.action, own)
            return CQ.lagrangian(a_loss, pen, lam), a_info

        return loss

    def grad_step(replay, lam, carry, key):
        params, target, opt = carry
        k_s, k_c, k_a = jax.random.split(key, 3)
        sample, n_risky, cost = draw(params, replay, k_s)
        (c_loss, c_info), g = jax.value_and_grad(L.critic_loss, has_aux=True)(params["critic"], params, target,
                                                                             sample, k_c)
        upd, opt_c = tx_critic.update(g, opt["critic"], params["critic"])
        params = {**params, "critic": optax.apply_updates(params["critic"], upd)}
        extra = {}
        if cost_on:
            params, opt, extra["cost_value_loss"] = cost_step(params, target, opt, sample, cost,
                                                              jax.random.fold_in(k_c, 1))
        (a_loss, a_info), g = jax.value_and_grad(actor_objective(lam), has_aux=True)(params["actor"], params, sample,
                                                                                     k_a)
        upd, opt_a = tx_actor.update(g, opt["actor"], params["actor"])
        params = {**params, "actor": optax.apply_updates(params["actor"], upd)}
        opt = {**opt, "critic": opt_c, "actor": opt_a}
        info = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": c_info["q_mean"],
                "risky_share": n_risky / cfg.batch_size, **extra}
        if L.stochastic:
            logp = jax.lax.stop_gradient(a_info["log_prob"])
            alpha_loss = lambda la: -la * (logp + target_entropy)
            g = jax.grad(alpha_loss)(params["log_alpha"])
            upd, opt_t = tx_alpha.update(g, opt["log_alpha"], params["log_alpha"])
            params = {**params, "log_alpha": optax.apply_updates(params["log_alpha"], upd)}
            opt = {**opt, "log_alpha": opt_t}
            info.update(alpha=jnp.exp(params["log_alpha"]), policy_entropy=-logp)
        target = {k: polyak(t, params[k], cfg.tau) for k, t in target.items()}
        return (params, target, opt), info

    def learn(params, target, opt, replay, lam, key, ready):
        """``grad_steps`` gradient steps where ``ready`` (learning has started), else no change
        (metrics NaN); ``lam`` the Lagrange multiplier (with a cost)."""
        def run(_):
            # the buffer is a constant of the scan (not carried, so never copied per step)
            (p, t, o), info = jax.lax.scan(lambda c, k: grad_step(replay, lam, c, k), (params, target, opt),
                                           jax.random.split(key, cfg.grad_steps))
            return p, t, o, jax.tree.map(jnp.mean, info)

        def skip(_):
            info = jax.eval_shape(run, None)[3]
            return params, target, opt, jax.tree.map(lambda x: jnp.full(x.shape, jnp.nan, x.dtype), info)

        return jax.lax.cond(ready, run, skip, None)

    def update(ts: OffPolicyState, _):
        replay, ep, es, key, pool_index, gs, obs = collect(ts)
        steps = ts.env_steps + cfg.rollout_len * cfg.num_envs
        key, k = jax.random.split(key)
        ready = steps >= cfg.learning_starts
        lam = ts.cost.value if cost_on else None
        params, target, opt, info = learn(ts.params, ts.target, ts.opt_state, replay, lam, k, ready)
        if cfg.obs_norm:
            params = input_norm_update(params, obs, gs)
        risky_steps = jnp.sum(ep.pop("risky_transitions"))
        multiplier = ts.cost
        if cost_on:
            # J_c of the rollout's stored transitions (a non-finite one is neither stored nor counted)
            costs = ep.pop("step_cost")
            j_c = C.episode_cost(costs, 1, env.max_episode_steps)
            multiplier = C.update_multiplier(cfg.cost, ts.cost, j_c)
            info = {**info, "cost_episode": j_c, "lagrange_multiplier": ts.cost.value}
        metrics = reduce_records(ep, cfg.reset_pool, pool_index)
        pools = replay if cfg.dual_pool else (replay, None)
        grad = ts.grad_steps + jnp.where(ready, cfg.grad_steps, 0)
        metrics.update(info, env_steps=steps, update=ts.update + 1, grad_steps=grad,
                       replay_size=pools[0].size,
                       risky_size=pools[1].size if cfg.dual_pool else jnp.zeros((), jnp.int32),
                       risky_transitions=risky_steps)
        ts = ts.replace(params=params, target=target, opt_state=opt, replay=replay, env_state=es, key=key,
                        update=ts.update + 1, env_steps=steps, grad_steps=grad, cost=multiplier)
        return ts, metrics

    def train_chunk(ts: OffPolicyState, n_updates: int):
        return jax.lax.scan(update, ts, None, n_updates)

    def train(key: jax.Array):
        return train_chunk(init(key), cfg.num_updates)

    def act(params, obs, key=None, deterministic=True):
        """tanh of the actor's mean, or with ``key`` where ``deterministic`` is False (a Python
        or traced bool) the exploration policy's action."""
        return explore(params, obs, key, deterministic)

    return Trainer(config=cfg, env=env, init=init, train_chunk=train_chunk, train=train, act=act, collect=collect,
                   advantages=None)
