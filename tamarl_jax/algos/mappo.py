"""MAPPO and TA-MAPPO for the arm agents as one jit/vmap-able program (PureJaxRL style).

One update = a ``lax.scan`` rollout of ``rollout_len`` steps of ``num_envs`` auto-resetting
environments, GAE with a per-step discount, then ``epochs`` passes of clipped-PPO minibatch
steps (``lax.scan``) over all T * E * N agent-transitions. ``Trainer.train_chunk(state, n)``
scans ``n`` updates; ``Trainer.train(key)`` = init + ``num_updates`` updates, so
``jax.jit(jax.vmap(trainer.train))(keys)`` trains several seeds in one program.

Design: a shared actor over local observations (they carry the arm one-hot); a tanh-squashed
diagonal Gaussian (``networks``); an agent-specific centralised critic V(global_state, o_j), with
o_j the arm's own observation, trained on arm j's own reward, with targets normalised by a
running ``ValueNorm``. The time window is handled one way (``time_limit``): its end is terminal
and the critic sees the time left (``"terminal"``, the default: the window is the maintenance
job's deadline), or it is a truncation, the value of the final (pre-reset) global state added to
the last reward as gamma * V(s_T) before GAE cuts the trace, with the time left hidden from the
critic (``"bootstrap"``). TA-MAPPO = the env's topology state and reward switched on and the
dynamic discount of eq. 28 (gamma_t from the topology status of s_t); MAPPO = both off, fixed
gamma. gamma and eq. 28 are per schedule step, applied per control step as
gamma^(1 / control_steps).

Extension points (``Hooks``): ``action_filter(actions, env_state) -> actions`` is applied to
the squashed actions before the env step (before the built-in safety layer of ``config.safety``;
the log-probability stays that of the policy's proposal); ``aux_loss(params, minibatch) -> scalar`` is added to the PPO loss, with
``aux_params`` (any pytree) optimised jointly as ``params["aux"]`` (an auxiliary topology-risk
head can read ``Transition.status``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.gae import gae
from tamarl_jax.algos.losses import clipped_surrogate
from tamarl_jax.algos.obs_norm import RunningMoments
from tamarl_jax.algos.rollout import EPISODE_KEYS, SAFETY_KEYS, SCHEDULER_EPISODE_KEYS, EnvBatch, reduce_records, step_record
from tamarl_jax.algos.scheduler import CARRY_KEY, Scheduler, SchedulerConfig
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.safety import SafetyConfig
from tamarl_jax.topology import dynamic_discount

ALGOS = {
    "mappo": {"topology_state": False, "topology_reward": False, "dynamic_discount": False},
    "ta_mappo": {"topology_state": True, "topology_reward": True, "dynamic_discount": True},
    "happo": {"topology_state": False, "topology_reward": False, "dynamic_discount": False},
    "hatrpo": {"topology_state": False, "topology_reward": False, "dynamic_discount": False},
}
# the algorithms with one actor per arm, updated one arm after another (``algos.happo``)
PER_AGENT = ("happo", "hatrpo")


class ConfigError(ValueError):
    """A training configuration field is out of range; the message names the field."""


@dataclasses.dataclass(frozen=True)
class MAPPOConfig:
    """Static training configuration; defaults follow Table 3 (lr 1e-4, gamma 0.99, GAE lambda
    0.95, clip 0.10, minibatch 128 agent-transitions).

    scenario / env_overrides: the environment (``make_env(scenario, **env_overrides)``); the
    topology switches below override ``env_overrides["topology"]``. num_envs: parallel envs per
    seed. rollout_len: transitions per environment and update, each of ``action_repeat`` control
    steps (the env steps counted in ``env_steps``: rollout_len * action_repeat per environment
    and update, ``env_steps_per_update`` per seed). action_repeat: control steps over which each
    policy action is held (brax's action_repeat): the policy decides at every action_repeat-th
    control step, a transition's reward is the discounted sum of its control steps' rewards and
    its discount the product of theirs, the action filter and the safety layer still act at every
    control step, and evaluation holds the action the same way. num_updates: updates of ``train``. epochs: PPO
    passes per update. minibatch_size: agent-transitions per minibatch (must divide
    rollout_len * num_envs * n_arms). vf_coef / ent_coef: value and entropy loss weights.
    value_clip: clip range of the value update in normalised units (0 disables). max_grad_norm:
    global gradient-norm clip. hidden: MLP widths of actor and critic. init_log_std: initial
    policy log standard deviation. value_norm_beta: decay of the ValueNorm moments.
    obs_norm: normalise the actor's and the critic's inputs by running moments
    (``obs_norm.RunningMoments``, kept in ``params["obs_norm"]`` so that evaluation and
    checkpoints carry them; not trained), initialised from the first observations and updated
    after each PPO update with the rollout's inputs; obs_norm_std_min: the smallest standard
    deviation divided by. lr_schedule: "constant" or "linear" (annealed to 0 over the planned
    num_updates, PureJaxRL's anneal_lr).
    discount_per_schedule_step: ``gamma`` and the eq. 28 discounts are per schedule step (the
    paper's time unit), applied per control step as gamma^(1 / control_steps); False applies
    them per control step as they are. time_limit: "terminal" (the window end is a terminal state;
    the critic's global state carries the time left) or "bootstrap" (the window end is a
    truncation, bootstrapped with gamma V(s_T); the time left is hidden from the critic).
    reset_pool: fresh episodes drawn per environment at the start of every rollout, from which
    environments that finish during the rollout restart (no reset is computed inside the step);
    an environment finishing more often than that within one rollout replays an entry, counted
    in the metric ``reset_pool_reused``. 0 computes the fresh episodes in the step instead
    (only on steps where some environment is done; under the seed vmap on every step).
    safety: the safety layer (``safety.SafetyConfig``; a YAML ``safety:`` section). Active, the
    executed action is the projection of the policy's sample; the stored pre-squash sample u and
    its log-probability stay the policy's proposal, so PPO treats the layer as part of the
    environment (the transition and reward follow the projected action; the ratio is that of the
    proposal's probability). Monitor computes the projection and only records it.
    risk_head_coef: lambda_topo, the weight of the auxiliary topology-risk loss (SPEC: 0.02 in
    TA-MAPPO's full configuration; 0 = no head): the critic's torso gets a 3-class head
    predicting the topology status (SAFE / WARNING / ENTANGLED) of the next state, trained by
    cross-entropy on every agent-transition of the rollout, the on-policy counterpart of the
    off-policy methods' dual experience pool.
    HAPPO / HATRPO (``algo`` "happo" / "hatrpo", ``algos.happo``): one actor per arm, updated
    in a random order with the M-factor; HAPPO's per-arm minibatch is minibatch_size / n_arms
    transitions. kl_threshold: HATRPO's KL bound delta per agent step [nats]; cg_iters /
    cg_damping: its conjugate-gradient iterations and the damping added to the Fisher-vector
    product; ls_steps / ls_backtrack / ls_accept_ratio: the line search's fractions
    ls_backtrack^j, j < ls_steps, and the least ratio of the surrogate's gain to its linear
    prediction (HARL's defaults).
    scheduler: who assigns processes to arms (``algos.scheduler.SchedulerConfig``; a YAML
    ``scheduler:`` section): the environment's greedy rule, or the learned LSTM scheduler,
    trained by its own PPO update in the same program (rollout_len must then be a multiple of
    the scenario's schedule.control_steps). dynamic_concurrency: eq. 27's cap on busy arms from
    the braid length (the environment's ``concurrency``), for the greedy rule and the learned
    scheduler alike.
    """

    algo: str = "ta_mappo"
    scenario: str = "simple"
    env_overrides: dict = dataclasses.field(default_factory=dict)
    topology_state: bool = True
    topology_reward: bool = True
    dynamic_discount: bool = True
    num_envs: int = 8
    rollout_len: int = 32
    num_updates: int = 100
    epochs: int = 4
    minibatch_size: int = 128
    lr: float = 1e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.10
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    value_clip: float = 0.2
    max_grad_norm: float = 0.5
    hidden: tuple = (128, 128)
    init_log_std: float = -0.5
    value_norm_beta: float = 0.999
    obs_norm: bool = True
    obs_norm_std_min: float = 0.05
    lr_schedule: str = "constant"
    discount_per_schedule_step: bool = True
    time_limit: str = "terminal"
    action_repeat: int = 1
    reset_pool: int = 1
    safety: SafetyConfig = SafetyConfig()
    risk_head_coef: float = 0.0
    kl_threshold: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 0.1
    ls_steps: int = 10
    ls_backtrack: float = 0.8
    ls_accept_ratio: float = 0.5
    scheduler: SchedulerConfig = SchedulerConfig()
    dynamic_concurrency: bool = False

    @staticmethod
    def for_algo(algo: str, **fields) -> "MAPPOConfig":
        """Config with the topology switches of ``algo`` ("mappo" or "ta_mappo") and ``fields``."""
        if algo not in ALGOS:
            raise ConfigError(f"algo must be one of {sorted(ALGOS)}, got {algo!r}")
        return MAPPOConfig(algo=algo, **{**ALGOS[algo], **fields}).validate()

    def validate(self) -> "MAPPOConfig":
        """Self after checking every field; raises ConfigError naming the first bad field."""
        def need(ok, field, allowed):
            if not ok:
                raise ConfigError(f"mappo.{field} must be {allowed}, got {getattr(self, field)!r}")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        need(self.algo in ALGOS, "algo", f"one of {sorted(ALGOS)}")
        need(self.time_limit in ("terminal", "bootstrap"), "time_limit", "'terminal' or 'bootstrap'")
        need(self.lr_schedule in ("constant", "linear"), "lr_schedule", "'constant' or 'linear'")
        need(isinstance(self.obs_norm, bool), "obs_norm", "true or false")
        need(is_num(self.obs_norm_std_min) and 0 < self.obs_norm_std_min <= 1, "obs_norm_std_min", "in (0, 1]")
        need(isinstance(self.scenario, str) and bool(self.scenario), "scenario", "a scenario name or YAML path")
        need(isinstance(self.env_overrides, dict), "env_overrides", "a mapping of env config overrides")
        for f in ("topology_state", "topology_reward", "dynamic_discount", "discount_per_schedule_step",
                  "dynamic_concurrency"):
            need(isinstance(getattr(self, f), bool), f, "true or false")
        need(is_int(self.reset_pool) and 0 <= self.reset_pool <= 64, "reset_pool", "an integer in [0, 64]")
        need(is_int(self.action_repeat) and 1 <= self.action_repeat <= 64, "action_repeat", "an integer in [1, 64]")
        need(self.action_repeat == 1 or not self.scheduler.learned, "action_repeat",
             "1 with the learned scheduler (its decisions and discounts are per control step of the rollout)")
        for f in ("num_envs", "rollout_len", "num_updates", "epochs", "minibatch_size"):
            need(is_int(getattr(self, f)) and getattr(self, f) >= 1, f, "an integer >= 1")
        need(is_num(self.lr) and self.lr > 0, "lr", "> 0")
        need(is_num(self.gamma) and 0 < self.gamma <= 1, "gamma", "in (0, 1]")
        need(is_num(self.gae_lambda) and 0 <= self.gae_lambda <= 1, "gae_lambda", "in [0, 1]")
        need(is_num(self.clip_eps) and 0 < self.clip_eps < 1, "clip_eps", "in (0, 1)")
        for f in ("vf_coef", "ent_coef", "value_clip", "max_grad_norm"):
            need(is_num(getattr(self, f)) and getattr(self, f) >= 0, f, ">= 0")
        need(isinstance(self.hidden, tuple) and len(self.hidden) >= 1 and all(is_int(h) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of positive integers")
        need(is_num(self.init_log_std) and -10 < self.init_log_std < 2, "init_log_std", "in (-10, 2)")
        need(is_num(self.value_norm_beta) and 0 < self.value_norm_beta < 1, "value_norm_beta", "in (0, 1)")
        need(isinstance(self.safety, SafetyConfig), "safety", "a SafetyConfig")
        need(isinstance(self.scheduler, SchedulerConfig), "scheduler", "a SchedulerConfig")
        need("concurrency" not in self.env_overrides, "env_overrides",
             "free of 'concurrency' (set mappo.dynamic_concurrency)")
        need(is_num(self.risk_head_coef) and 0 <= self.risk_head_coef <= 10, "risk_head_coef", "in [0, 10]")
        need(is_num(self.kl_threshold) and 0 < self.kl_threshold <= 1, "kl_threshold", "in (0, 1]")
        need(is_int(self.cg_iters) and 1 <= self.cg_iters <= 100, "cg_iters", "an integer in [1, 100]")
        need(is_num(self.cg_damping) and 0 <= self.cg_damping <= 10, "cg_damping", "in [0, 10]")
        need(is_int(self.ls_steps) and 1 <= self.ls_steps <= 50, "ls_steps", "an integer in [1, 50]")
        need(is_num(self.ls_backtrack) and 0 < self.ls_backtrack < 1, "ls_backtrack", "in (0, 1)")
        need(is_num(self.ls_accept_ratio) and 0 <= self.ls_accept_ratio < 1, "ls_accept_ratio", "in [0, 1)")
        return self

    @property
    def env_steps_per_update(self) -> int:
        """Control steps of one seed's environments per update: num_envs * rollout_len * action_repeat."""
        return self.num_envs * self.rollout_len * self.action_repeat

    def check_batch(self, n_arms: int) -> int:
        """Number of minibatches per epoch; raises when minibatch_size does not divide the batch."""
        batch = self.rollout_len * self.num_envs * n_arms
        if batch % self.minibatch_size:
            raise ConfigError(f"mappo.minibatch_size must divide rollout_len * num_envs * n_arms = {batch}, "
                              f"got {self.minibatch_size}")
        if self.algo in PER_AGENT and self.minibatch_size % n_arms:
            raise ConfigError(f"mappo.minibatch_size must be a multiple of n_arms = {n_arms} for {self.algo} "
                              f"(each arm's minibatch is minibatch_size / n_arms), got {self.minibatch_size}")
        return batch // self.minibatch_size


def make_env_for(config: MAPPOConfig):
    """The environment of ``config`` with its topology switches applied."""
    from tamarl_jax.envs import make_env

    ov = dict(config.env_overrides)
    ov["topology"] = {**(ov.get("topology") or {}), "aware": config.topology_state, "reward": config.topology_reward}
    ov["obs_time_left"] = config.time_limit == "terminal"
    ov["concurrency"] = config.dynamic_concurrency
    if config.scheduler.learned:
        ov["schedule"] = {**(ov.get("schedule") or {}), "rule": "external"}
    return make_env(config.scenario, **ov)


@dataclasses.dataclass(frozen=True)
class Hooks:
    """Optional extension points; see the module docstring."""

    action_filter: Optional[Callable[[jax.Array, Any], jax.Array]] = None
    aux_loss: Optional[Callable[[dict, "Transition"], jax.Array]] = None
    aux_params: Any = None


@struct.dataclass
class Transition:
    """One rollout step of E envs and N arms (leading axes (T, E) once stacked).

    obs (E, N, O), global_state (E, G), u (E, N, A) pre-squash action, log_prob (E, N), value
    (E, N) denormalised V(s_t), value_raw (E, N) the critic's normalised output behind it (the
    centre of the value clip), reward (E, N) with non-finite entries replaced by 0, done (E,),
    gamma (E,) discount of the transition (of its ``action_repeat`` control steps), bootstrap (E, N) gamma * V(final pre-reset state) on
    truncated steps (else 0; 0 where non-finite; such steps, from a NaN physics step, are counted
    in the ``nonfinite_steps`` metric), status (E,) topology status of s_t, next_status (E,) that
    of s_t+1 (the final, pre-reset state where the episode ended). With the learned scheduler,
    sched: its ``scheduler.Record`` of the step (decided before the arms act) and sched_reward
    (E,) the step's scheduler reward (eq. 25, non-finite entries 0); None otherwise.
    """

    obs: jax.Array
    global_state: jax.Array
    u: jax.Array
    log_prob: jax.Array
    value: jax.Array
    value_raw: jax.Array
    reward: jax.Array
    done: jax.Array
    gamma: jax.Array
    bootstrap: jax.Array
    status: jax.Array
    next_status: jax.Array
    sched: Any = None
    sched_reward: Any = None


@struct.dataclass
class Batch:
    """Flat agent-transitions for the PPO epochs (leading axis B = T * E * N)."""

    obs: jax.Array
    global_state: jax.Array
    u: jax.Array
    log_prob: jax.Array
    value_raw: jax.Array
    advantage: jax.Array
    target: jax.Array
    status: jax.Array
    next_status: jax.Array


@struct.dataclass
class TrainState:
    """Everything a training run carries between updates (one seed; vmapped for several).
    ``sched``: the learned scheduler's optimiser state and return moments (its parameters are
    ``params["scheduler"]``, its LSTM carry ``env_state.info["scheduler_carry"]``), else None."""

    params: dict
    opt_state: Any
    value_norm: ValueNorm
    env_state: Any
    key: jax.Array
    update: jax.Array
    env_steps: jax.Array
    sched: Any = None


__all__ = ["EPISODE_KEYS", "SAFETY_KEYS", "SCHEDULER_EPISODE_KEYS"]  # re-exported from algos.rollout


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The jit/vmap-able functions of one configuration.

    init(key) -> TrainState; train_chunk(state, n) -> (state, metrics of n updates stacked on a
    leading axis); train(key) -> (final state, metrics of num_updates updates); act(params,
    obs, key, deterministic) -> actions (..., A). The pieces of one update, for tests and other
    algorithms: collect(state) -> (Transition stacked (T, E, ...), episode sums, final env
    state, next key, pool index); advantages(params, value_norm, traj, final env state) ->
    (GAE advantages, returns), both (T, E, N). schedule(params, brax state, key,
    deterministic) -> state: the learned scheduler's decision on one environment (a no-op off
    decision points), None with the greedy rule; schedule_init(state) -> state with the
    scheduler's initial carry.
    """

    config: MAPPOConfig
    env: Any
    init: Callable
    train_chunk: Callable
    train: Callable
    act: Callable
    collect: Callable
    advantages: Callable
    schedule: Optional[Callable] = None
    schedule_init: Optional[Callable] = None


def _optimizer(cfg: MAPPOConfig, n_minibatches: int = 1) -> optax.GradientTransformation:
    """Adam after global-norm clipping; with ``lr_schedule = "linear"`` the rate falls linearly
    to 0 over the planned num_updates * epochs * n_minibatches steps."""
    lr = cfg.lr
    if cfg.lr_schedule == "linear":
        lr = optax.linear_schedule(cfg.lr, 0.0, cfg.num_updates * cfg.epochs * n_minibatches)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))


STATS_KEY = "obs_norm"


SCHEDULER_KEY = "scheduler"


def trainable(params: dict) -> dict:
    """The part of ``params`` the arms' optimiser trains (everything but the input-normalisation
    moments and the learned scheduler, which has its own update)."""
    return {k: v for k, v in params.items() if k not in (STATS_KEY, SCHEDULER_KEY)}


def value_loss(params: dict, cfg: MAPPOConfig, critic: nets.Critic, vn: ValueNorm, mb: Batch) -> tuple[jax.Array, dict]:
    """vf_coef times the clipped value loss (normalised units), plus risk_head_coef times the
    risk head's cross-entropy where the critic has one; (loss, its parts)."""
    out = critic.apply(params["critic"], mb.global_state, mb.obs)
    v, logits = out if isinstance(out, tuple) else (out, None)
    tgt = vn.normalize(mb.target)
    v_err = jnp.square(v - tgt)
    if cfg.value_clip > 0:
        v_old = mb.value_raw
        v_clipped = v_old + jnp.clip(v - v_old, -cfg.value_clip, cfg.value_clip)
        v_err = jnp.maximum(v_err, jnp.square(v_clipped - tgt))
    v_loss = 0.5 * jnp.mean(v_err)
    total = cfg.vf_coef * v_loss
    risk = jnp.zeros(())
    if logits is not None:
        risk = risk_head_loss(logits, mb.next_status)
        total = total + cfg.risk_head_coef * risk
    return total, {"value_loss": v_loss, "risk_head_loss": risk}


def ppo_loss(params: dict, cfg: MAPPOConfig, actor: nets.Actor, critic: nets.Critic, vn: ValueNorm,
             mb: Batch, aux_loss=None) -> tuple[jax.Array, dict]:
    """Clipped PPO objective + clipped value loss (normalised units) - entropy bonus (+ aux)."""
    mean, log_std = actor.apply(params["actor"], mb.obs)
    logp = nets.squashed_log_prob(mean, log_std, mb.u)
    log_ratio = logp - mb.log_prob
    ratio = jnp.exp(log_ratio)
    pg = clipped_surrogate(ratio, mb.advantage, cfg.clip_eps)
    v_total, v_info = value_loss(params, cfg, critic, vn, mb)
    ent = jnp.mean(nets.squashed_entropy(mean, log_std, mb.u))
    total = pg + v_total - cfg.ent_coef * ent
    aux = jnp.zeros(())
    if aux_loss is not None:
        aux = aux_loss(params, mb)
        total = total + aux
    info = {"pg_loss": pg, **v_info, "entropy": ent, "aux_loss": aux,
            "approx_kl": jnp.mean((ratio - 1) - log_ratio),
            "clip_frac": jnp.mean((jnp.abs(ratio - 1) > cfg.clip_eps).astype(jnp.float32))}
    return total, info


def risk_head_loss(logits: jax.Array, status: jax.Array) -> jax.Array:
    """Mean cross-entropy [nats] of the risk head's logits (B, 3) against the observed topology
    status (B,) of the next state."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.mean(jnp.take_along_axis(logp, status[:, None].astype(jnp.int32), axis=-1))


def minibatch_epochs(loss_fn: Callable, tx: optax.GradientTransformation, params, opt_state, batch, key: jax.Array,
                     epochs: int, minibatch_size: int):
    """``epochs`` shuffled passes of minibatch steps of ``tx`` on ``loss_fn(params, minibatch) ->
    (loss, info)`` over ``batch`` (a pytree with leading axis B, a multiple of
    ``minibatch_size``); returns (params, opt_state, info of every step stacked (epochs, B /
    minibatch_size))."""
    b = jax.tree.leaves(batch)[0].shape[0]
    n_mb = b // minibatch_size

    def mb_step(carry, mb):
        p, o = carry
        (loss, info), g = jax.value_and_grad(loss_fn, has_aux=True)(p, mb)
        upd, o = tx.update(g, o, p)
        p = optax.apply_updates(p, upd)
        return (p, o), {**info, "loss": loss, "grad_norm": optax.tree.norm(g)}

    def epoch(carry, k):
        perm = jax.random.permutation(k, b)
        mbs = jax.tree.map(lambda x: x[perm].reshape((n_mb, minibatch_size) + x.shape[1:]), batch)
        return jax.lax.scan(mb_step, carry, mbs)

    (params, opt_state), info = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, epochs))
    return params, opt_state, info


def ppo_update(cfg: MAPPOConfig, actor: nets.Actor, critic: nets.Critic, tx: optax.GradientTransformation,
               params: dict, opt_state, vn: ValueNorm, batch: Batch, key: jax.Array, aux_loss=None):
    """``epochs`` shuffled passes of minibatch Adam steps on ``batch``; returns (params,
    opt_state, metrics averaged over all minibatch steps). ``vn`` must already include the
    batch's targets."""
    loss = lambda p, mb: ppo_loss(p, cfg, actor, critic, vn, mb, aux_loss)
    new, opt_state, info = minibatch_epochs(loss, tx, trainable(params), opt_state, batch, key, cfg.epochs,
                                            cfg.minibatch_size)
    return {**params, **new}, opt_state, jax.tree.map(jnp.mean, info)


def step_discount(cfg: MAPPOConfig, status: jax.Array, topo_cfg, control_steps: int) -> jax.Array:
    """Discount of one control step (float32, shape of ``status``): eq. 28's gamma of the status
    (``dynamic_discount``) or the fixed ``gamma``, per schedule step, raised to 1 / control_steps
    (``discount_per_schedule_step``)."""
    if cfg.dynamic_discount:
        gamma = dynamic_discount(status, topo_cfg)
    else:
        gamma = jnp.full(jnp.shape(status), cfg.gamma, jnp.float32)
    return gamma ** (1.0 / control_steps) if cfg.discount_per_schedule_step else gamma


def truncation_bootstrap(cfg: MAPPOConfig, gamma: jax.Array, truncated: jax.Array, v_final: jax.Array) -> jax.Array:
    """Term (E, N) added to the last reward of an episode cut at the window end: gamma V(s_T) of
    the final pre-reset state with ``time_limit = "bootstrap"``, 0 with ``"terminal"``.
    ``gamma``, ``truncated`` (E,); ``v_final`` (E, N)."""
    if cfg.time_limit == "terminal":
        return jnp.zeros_like(v_final)
    return (gamma * truncated)[:, None] * v_final


def make_train(config: MAPPOConfig, env=None, hooks: Hooks = Hooks()) -> Trainer:
    """Build the training functions of ``config`` (``env`` defaults to ``make_env_for(config)``)."""
    cfg = config.validate()
    env = make_env_for(cfg) if env is None else env
    n, a_size = env.n_arms, env.action_size
    actor = nets.Actor(a_size, hidden=cfg.hidden, init_log_std=cfg.init_log_std)
    per_agent = cfg.algo in PER_AGENT
    if per_agent:
        from tamarl_jax.algos import happo

        if hooks.aux_loss is not None or hooks.aux_params is not None:
            raise ConfigError(f"mappo.algo = {cfg.algo!r} takes no auxiliary loss hook (its actors train one by one)")
        policy = happo.policy(actor)
    else:
        policy = actor.apply
    critic = nets.Critic(hidden=cfg.hidden, risk_classes=3 if cfg.risk_head_coef > 0 else 0)
    tx = _optimizer(cfg, cfg.check_batch(n))
    envs = EnvBatch(env, cfg.num_envs, cfg.reset_pool, cfg.safety)
    topo_cfg, control_steps = envs.topo_cfg, envs.control_steps
    safety_layer = envs.layer
    sched = Scheduler(env, cfg.scheduler) if cfg.scheduler.learned else None
    if sched is not None and cfg.rollout_len % control_steps:
        raise ConfigError(f"mappo.rollout_len must be a multiple of schedule.control_steps = {control_steps} with the "
                          f"learned scheduler (its decisions fall on schedule-step boundaries), got {cfg.rollout_len}")

    def inputs(params, obs, gs=None):
        """The networks' inputs: ``obs`` (and ``gs``) normalised by ``params["obs_norm"]``; unchanged without obs_norm."""
        st = params.get(STATS_KEY)
        if st is None:
            return obs, gs
        return st["obs"].normalize(obs), (None if gs is None else st["global_state"].normalize(gs))

    def raw_values(params, gs, obs):
        """Normalised V (..., N) of each arm from the global state (..., G) and its observation (..., N, O)."""
        obs, gs = inputs(params, obs, gs)
        g = jnp.broadcast_to(gs[..., None, :], gs.shape[:-1] + (n, gs.shape[-1]))
        out = critic.apply(params["critic"], g, obs)
        return out[0] if isinstance(out, tuple) else out

    def values(params, vn, gs, obs):
        return vn.denormalize(raw_values(params, gs, obs))

    def gs_norm(params):
        """The scheduler's input normalisation: the critic's global-state moments (identity without obs_norm)."""
        st = params.get(STATS_KEY)
        return (lambda g: g) if st is None else st["global_state"].normalize

    def schedule(params, state, key=None, deterministic=False):
        """The learned scheduler's decision on one environment's brax state (see ``Scheduler.decide``)."""
        return sched.decide(params[SCHEDULER_KEY], gs_norm(params), state, key, deterministic)[0]

    def init(key: jax.Array) -> TrainState:
        k_a, k_c, k_env, key = jax.random.split(key, 4)
        obs = jnp.zeros((1, env.observation_size), jnp.float32)
        gs = jnp.zeros((1, env.global_state_size), jnp.float32)
        if per_agent:
            a_params = jax.vmap(actor.init, in_axes=(0, None))(jax.random.split(k_a, n), obs)
        else:
            a_params = actor.init(k_a, obs)
        params = {"actor": a_params, "critic": critic.init(k_c, gs, obs)}
        if hooks.aux_params is not None:
            params["aux"] = hooks.aux_params
        es = envs.reset(k_env)
        if not per_agent:
            opt_state = tx.init(params)
        else:
            opt_state = {"critic": tx.init(params["critic"])}
            if cfg.algo == "happo":
                opt_state["actor"] = jax.vmap(tx.init)(a_params)
        if cfg.obs_norm:
            params[STATS_KEY] = {
                "obs": RunningMoments.init(env.observation_size, cfg.obs_norm_std_min).update(es.obs),
                "global_state": RunningMoments.init(env.global_state_size, cfg.obs_norm_std_min).update(
                    es.info["global_state"])}
        sched_state = None
        if sched is not None:
            params[SCHEDULER_KEY], sched_state = sched.init(jax.random.fold_in(k_a, 1))
            es = sched.with_carry(es)
        return TrainState(params=params, opt_state=opt_state, value_norm=ValueNorm.init(cfg.value_norm_beta),
                          env_state=es, key=key, update=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
                          sched=sched_state)

    def execute(act, s):
        """The action executed on ``s`` for the policy's squashed proposal ``act``: the action
        filter hook, then the safety layer (and its info; None without one)."""
        if hooks.action_filter is not None:
            act = hooks.action_filter(act, s)
        if safety_layer is not None:
            return safety_layer(act, s.pipeline_state)
        return act, None

    def discount(s):
        return step_discount(cfg, s.pipeline_state.topo.status, topo_cfg, control_steps)

    def rollout_step(carry, _):
        params, vn, s, key, pool, pool_index = carry
        key, k = jax.random.split(key)
        rec = None
        if sched is not None:
            key, k_s = jax.random.split(key)
            s, rec = jax.vmap(sched.decide, in_axes=(None, None, 0, 0))(
                params[SCHEDULER_KEY], gs_norm(params), s, jax.random.split(k_s, cfg.num_envs))
        mean, log_std = policy(params["actor"], inputs(params, s.obs)[0])
        u, act, logp = nets.sample_squashed(k, mean, log_std)
        gs = s.info["global_state"]
        v_raw = raw_values(params, gs, s.obs)
        v = vn.denormalize(v_raw)
        status = s.pipeline_state.topo.status
        s2, (final_gs, final_obs, next_status), pool_index, reward, gamma, sinfo, live = envs.step_held(
            s, act, pool, pool_index, cfg.action_repeat, execute, discount)
        boot = truncation_bootstrap(cfg, gamma, s2.info["truncated"], values(params, vn, final_gs, final_obs))
        bad = ~jnp.all(jnp.isfinite(reward) & jnp.isfinite(boot), axis=-1)
        reward = jnp.where(jnp.isfinite(reward), reward, 0.0)
        boot = jnp.where(jnp.isfinite(boot), boot, 0.0)
        s_rew = None
        if sched is not None:
            s_rew = s2.info["scheduler_reward"]
            bad = bad | ~jnp.isfinite(s_rew)
            s_rew = jnp.where(jnp.isfinite(s_rew), s_rew, 0.0)
        tr = Transition(obs=s.obs, global_state=gs, u=u, log_prob=logp, value=v, value_raw=v_raw, reward=reward,
                        done=s2.done, gamma=gamma, bootstrap=boot, status=status, next_status=next_status,
                        sched=rec, sched_reward=s_rew)
        ep = step_record(s2, reward, bad, sinfo, sched is not None, live)
        return (params, vn, s2, key, pool, pool_index), (tr, ep)

    bt = lambda x: jnp.broadcast_to(x[..., None], x.shape + (n,))

    def collect(ts: TrainState):
        """One rollout of ``rollout_len`` steps of the batch of envs with the current policy."""
        key, k_pool = jax.random.split(ts.key)
        pool, pool_index = envs.pool(k_pool)
        (_, _, es, key, _, pool_index), (traj, ep) = jax.lax.scan(
            rollout_step, (ts.params, ts.value_norm, ts.env_state, key, pool, pool_index), None, cfg.rollout_len)
        return traj, ep, es, key, pool_index

    def advantages(params, vn, traj: Transition, es):
        """GAE over the rollout: rewards plus truncation bootstraps, cut where ``done``, per-step
        discounts ``traj.gamma``, bootstrapped from V of the final state."""
        last_v = values(params, vn, es.info["global_state"], es.obs)
        return gae(traj.reward + traj.bootstrap, traj.value, bt(traj.done), bt(traj.gamma), last_v, cfg.gae_lambda)

    def update(ts: TrainState, _):
        params, vn = ts.params, ts.value_norm
        traj, ep, es, key, pool_index = collect(ts)
        adv, ret = advantages(params, vn, traj, es)
        vn = vn.update(ret)
        t, e = cfg.rollout_len, cfg.num_envs
        gs = jnp.broadcast_to(traj.global_state[:, :, None], (t, e, n, traj.global_state.shape[-1]))
        flat = lambda x: x.reshape((t * e * n,) + x.shape[3:])
        obs_in, gs_in = inputs(params, traj.obs, gs)
        batch = Batch(obs=flat(obs_in), global_state=flat(gs_in), u=flat(traj.u),
                      log_prob=flat(traj.log_prob), value_raw=flat(traj.value_raw), advantage=flat(adv),
                      target=flat(ret), status=flat(bt(traj.status)), next_status=flat(bt(traj.next_status)))
        key, k = jax.random.split(key)
        if per_agent:
            params, opt_state, info = happo.update(cfg, actor, critic, tx, params, ts.opt_state, vn, batch, k, n)
        else:
            params, opt_state, info = ppo_update(cfg, actor, critic, tx, params, ts.opt_state, vn, batch, k,
                                                 hooks.aux_loss)
        sched_state = ts.sched
        if sched is not None:
            # before the input moments move: the scheduler's replay must see the rollout's inputs
            norm = gs_norm(params)
            last = jax.vmap(sched.value, in_axes=(None, None, 0))(params[SCHEDULER_KEY], norm, es)
            s_gamma = step_discount(cfg, traj.status, topo_cfg, control_steps) ** control_steps
            s_params, sched_state, s_info = sched.update(
                params[SCHEDULER_KEY], ts.sched, norm, ts.env_state.info[CARRY_KEY], traj.sched, traj.sched_reward,
                traj.done, s_gamma, last, cfg.gae_lambda)
            params = {**params, SCHEDULER_KEY: s_params}
            info = {**info, **s_info}
        if cfg.obs_norm:
            st = params[STATS_KEY]
            params = {**params, STATS_KEY: {"obs": st["obs"].update(traj.obs),
                                            "global_state": st["global_state"].update(traj.global_state)}}
        metrics = reduce_records(ep, cfg.reset_pool, pool_index)
        steps = ts.env_steps + t * e * cfg.action_repeat
        metrics.update(info, env_steps=steps, update=ts.update + 1,
                       value_mean=vn.stats()[0], value_std=vn.stats()[1], log_std=jnp.mean(params["actor"]["params"]["log_std"]))
        ts = ts.replace(params=params, opt_state=opt_state, value_norm=vn, env_state=es, key=key,
                        update=ts.update + 1, env_steps=steps, sched=sched_state)
        return ts, metrics

    def train_chunk(ts: TrainState, n_updates: int):
        return jax.lax.scan(update, ts, None, n_updates)

    def train(key: jax.Array):
        return train_chunk(init(key), cfg.num_updates)

    def act(params, obs, key=None, deterministic=True):
        """tanh(mean), or a squashed sample with ``key`` where ``deterministic`` is False (a
        Python bool or a traced bool: one actor evaluation either way)."""
        mean, log_std = policy(params["actor"], inputs(params, obs)[0])
        if key is None or deterministic is True:
            return jnp.tanh(mean)
        return jnp.where(deterministic, jnp.tanh(mean), nets.sample_squashed(key, mean, log_std)[1])

    return Trainer(config=cfg, env=env, init=init, train_chunk=train_chunk, train=train, act=act, collect=collect,
                   advantages=advantages, schedule=None if sched is None else schedule,
                   schedule_init=None if sched is None else sched.with_carry)
