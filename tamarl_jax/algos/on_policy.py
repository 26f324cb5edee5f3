"""The on-policy family (MAPPO, TA-MAPPO, HAPPO, HATRPO) as one jit/vmap-able program
(PureJaxRL style), with the actor update as a plug-in (``ActorUpdate``).

One update = a ``lax.scan`` rollout of ``rollout_len`` transitions of ``num_envs``
auto-resetting environments, GAE with a per-step discount, the critic's and the actors' update
(the plug-in's), the learned scheduler's own PPO update when it is on, and the input moments'
update. ``Trainer.train_chunk(state, n)`` scans ``n`` updates; ``Trainer.train(key)`` = init +
``num_updates`` updates, so ``jax.jit(jax.vmap(trainer.train))(keys)`` trains several seeds in
one program.

Design: actors over local observations (they carry the arm one-hot); a tanh-squashed diagonal
Gaussian (``networks``); an agent-specific centralised critic V(global_state, o_j), with o_j the
arm's own observation, trained on arm j's own reward, with targets normalised by a running
``ValueNorm``. The time window is handled one way (``time_limit``): its end is terminal and the
critic sees the time left (``"terminal"``, the default: the window is the maintenance job's
deadline), or it is a truncation, the value of the final (pre-reset) global state added to the
last reward as gamma * V(s_T) before GAE cuts the trace, with the time left hidden from the
critic (``"bootstrap"``). The TA variant = the env's topology state and reward switched on and
the dynamic discount of eq. 28 (gamma_t from the topology status of s_t); the plain one = all
off, fixed gamma.

Extension points (``Hooks``): ``action_filter(actions, env_state) -> actions`` is applied to
the squashed actions before the env step (before the built-in safety layer of
``config.safety``; the log-probability stays that of the policy's proposal); ``aux_loss(params,
minibatch) -> scalar`` is added to the PPO loss, with ``aux_params`` (any pytree) optimised
jointly as ``params["aux"]``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tamarl_jax.algos import cost as C
from tamarl_jax.algos import networks as nets
from tamarl_jax.algos import pretrain as PT
from tamarl_jax.algos.core import (
    STATS_KEY,
    CommonConfig,
    Trainer,
    input_norm_init,
    input_norm_update,
    make_env_for,
    normalise_inputs,
    step_discount,
    truncation_bootstrap,
)
from tamarl_jax.algos.gae import gae
from tamarl_jax.algos.losses import minibatch_epochs
from tamarl_jax.algos.rollout import EnvBatch, live_mean, recording, reduce_records, step_record
from tamarl_jax.algos.scheduler import CARRY_KEY, Scheduler, SchedulerConfig
from tamarl_jax.algos.value_norm import ValueNorm
from tamarl_jax.checks import ConfigError, is_int, is_num
from tamarl_jax.envs import api

SCHEDULER_KEY = "scheduler"
COST_CRITIC_KEY = "cost_critic"
LEARN_FROM = ("proposal", "executed")
RESIDUALS = ("none", "reach")
# |a| bound of an executed action whose pre-squash value is stored (atanh(1 - 1e-3) = 3.8); the
# entries beyond it are counted in the metric ``executed_saturated``
EXEC_BOUND = 1.0 - 1e-3


@dataclasses.dataclass(frozen=True)
class MAPPOConfig(CommonConfig):
    """Static configuration of the on-policy family (a YAML ``mappo:`` section); defaults follow
    Table 3 (lr 1e-4, gamma 0.99, GAE lambda 0.95, clip 0.10, minibatch 128
    agent-transitions). The fields every algorithm has are ``core.CommonConfig``'s.

    rollout_len: transitions per environment and update, each of ``action_repeat`` control
    steps (the env steps counted in ``env_steps``: rollout_len * action_repeat per environment
    and update, ``env_steps_per_update`` per seed). action_repeat: control steps over which each
    policy action is held (brax's action_repeat): the policy decides at every action_repeat-th
    control step, a transition's reward is the discounted sum of its control steps' rewards and
    its discount the product of theirs, the action filter and the safety layer still act at
    every control step, and evaluation holds the action the same way. epochs: PPO passes per
    update. minibatch_size: agent-transitions per minibatch (must divide rollout_len * num_envs *
    n_arms). lr: Adam step size; lr_schedule: "constant" or "linear" (annealed to 0 over the
    planned num_updates, PureJaxRL's anneal_lr). gae_lambda: GAE's lambda. clip_eps: PPO's clip
    range. vf_coef / ent_coef: value and entropy loss weights (the entropy of the executed,
    squashed action). value_clip: clip range of the value update in normalised units (0
    disables). init_log_std: initial policy log standard deviation. value_norm_beta: decay of the
    ValueNorm moments. With the safety layer active the executed action is the projection of the
    policy's sample; the stored pre-squash sample u and its log-probability stay the policy's
    proposal, so PPO treats the layer as part of the environment. risk_head_coef: lambda_topo,
    the weight of the auxiliary topology-risk loss (0.02 in TA-MAPPO's full configuration; 0 = no
    head): the critic's torso gets a 3-class head predicting the topology status (SAFE / WARNING /
    ENTANGLED) of the next state, trained by cross-entropy on every agent-transition of the
    rollout, the on-policy counterpart of the off-policy methods' dual experience pool.
    HAPPO / HATRPO (``algos.happo``): one actor per arm, updated in a random order with the
    M-factor; HAPPO's per-arm minibatch is minibatch_size / n_arms transitions. kl_threshold:
    HATRPO's KL bound delta per agent step [nats]; cg_iters / cg_damping: its conjugate-gradient
    iterations and the damping added to the Fisher-vector product; ls_steps / ls_backtrack /
    ls_accept_ratio: the line search's fractions ls_backtrack^j, j < ls_steps, and the least
    ratio of the surrogate's gain to its linear prediction (HARL's defaults). The learned
    scheduler (``scheduler.mode: learned``) trains by its own PPO update in the same program
    (rollout_len must then be a multiple of the scenario's schedule.control_steps).

    The safety layer in the learning signal (``safety.mode: active``). learn_from: "proposal"
    (the policy's own sample and its log-probability are stored, the layer is part of the
    environment) or "executed" (the action the layer executed, averaged over the held control
    steps, is stored with the behaviour policy's log-density at it, so the policy's likelihood
    moves towards what was executed; docs/training.md). intervention_coef: lambda_int of the
    intervention regulariser (paper Section 4.4.1): the loss gains lambda_int times the mean
    over agent-transitions of m ||tanh(mu(o)) - a_exec||^2, with m the share of the
    transition's control steps at which the arm's executed action differed from its proposal
    (by more than safety.epsilon) and a_exec the executed action, so the policy learns to propose
    what the layer would let through. pretrain: the demonstration warm
    start (a YAML ``pretrain:`` section, ``algos.pretrain``). cost: the constraint of
    PPO-Lagrangian (a YAML ``cost:`` section, ``algos.cost``): a cost critic of its own and the
    advantage (A_r - lambda A_c) / (1 + lambda) in every actor update. dual_clip: c of dual-clip
    PPO (Ye et al. 2020; 0 off, required with learn_from "executed"): a negative advantage's
    objective is bounded below by c A, and the ratio is taken as min(r, c), which changes
    neither loss nor gradient and keeps it finite. residual: "none" (the
    policy's output is the action) or "reach" (a residual policy: the environment is sent
    clip(reach(s) + residual_scale * a, -1, 1), with reach the scripted reach-table controller
    of ``envs.scripted`` computed at every control step, before the safety layer; the policy
    starts near the controller and learns corrections).
    """

    SECTION: ClassVar[str] = "mappo"

    epochs: int = 4
    minibatch_size: int = 128
    lr: float = 1e-4
    gae_lambda: float = 0.95
    clip_eps: float = 0.10
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    value_clip: float = 0.2
    init_log_std: float = -0.5
    value_norm_beta: float = 0.999
    lr_schedule: str = "constant"
    action_repeat: int = 1
    risk_head_coef: float = 0.0
    kl_threshold: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 0.1
    ls_steps: int = 10
    ls_backtrack: float = 0.8
    ls_accept_ratio: float = 0.5
    learn_from: str = "proposal"
    intervention_coef: float = 0.0
    residual: str = "none"
    residual_scale: float = 0.3
    dual_clip: float = 0.0
    pretrain: PT.PretrainConfig = PT.PretrainConfig()
    cost: C.CostConfig = C.CostConfig()

    def validate(self) -> "MAPPOConfig":
        """Self after checking every field; raises ConfigError naming the first bad field."""
        need = self.check_common().need
        need(self.lr_schedule in ("constant", "linear"), "lr_schedule", "'constant' or 'linear'")
        need(is_int(self.action_repeat) and 1 <= self.action_repeat <= 64, "action_repeat", "an integer in [1, 64]")
        need(self.action_repeat == 1 or not self.scheduler.learned, "action_repeat",
             "1 with the learned scheduler (its decisions and discounts are per control step of the rollout)")
        for f in ("epochs", "minibatch_size"):
            need(is_int(getattr(self, f)) and getattr(self, f) >= 1, f, "an integer >= 1")
        need(is_num(self.lr) and self.lr > 0, "lr", "> 0")
        need(is_num(self.gae_lambda) and 0 <= self.gae_lambda <= 1, "gae_lambda", "in [0, 1]")
        need(is_num(self.clip_eps) and 0 < self.clip_eps < 1, "clip_eps", "in (0, 1)")
        for f in ("vf_coef", "ent_coef", "value_clip"):
            need(is_num(getattr(self, f)) and getattr(self, f) >= 0, f, ">= 0")
        need(is_num(self.init_log_std) and -10 < self.init_log_std < 2, "init_log_std", "in (-10, 2)")
        need(is_num(self.value_norm_beta) and 0 < self.value_norm_beta < 1, "value_norm_beta", "in (0, 1)")
        need(is_num(self.risk_head_coef) and 0 <= self.risk_head_coef <= 10, "risk_head_coef", "in [0, 10]")
        need(is_num(self.kl_threshold) and 0 < self.kl_threshold <= 1, "kl_threshold", "in (0, 1]")
        need(is_int(self.cg_iters) and 1 <= self.cg_iters <= 100, "cg_iters", "an integer in [1, 100]")
        need(is_num(self.cg_damping) and 0 <= self.cg_damping <= 10, "cg_damping", "in [0, 10]")
        need(is_int(self.ls_steps) and 1 <= self.ls_steps <= 50, "ls_steps", "an integer in [1, 50]")
        need(is_num(self.ls_backtrack) and 0 < self.ls_backtrack < 1, "ls_backtrack", "in (0, 1)")
        need(is_num(self.ls_accept_ratio) and 0 <= self.ls_accept_ratio < 1, "ls_accept_ratio", "in [0, 1)")
        need(self.learn_from in LEARN_FROM, "learn_from", f"one of {list(LEARN_FROM)}")
        active = self.safety.mode == "active"
        need(self.learn_from == "proposal" or active, "learn_from",
             "'proposal' unless safety.mode is 'active' (no layer moves the action)")
        need(is_num(self.intervention_coef) and 0 <= self.intervention_coef <= 100, "intervention_coef", "in [0, 100]")
        need(self.intervention_coef == 0 or active, "intervention_coef",
             "0 unless safety.mode is 'active' (no layer moves the action)")
        need(is_num(self.dual_clip) and (self.dual_clip == 0 or 1 + self.clip_eps < self.dual_clip <= 100),
             "dual_clip", f"0 (off) or in (1 + clip_eps, 100] = ({1 + self.clip_eps:g}, 100]")
        need(self.learn_from == "proposal" or self.dual_clip > 0, "dual_clip",
             "> 1 with learn_from 'executed' (the executed action's ratio is unbounded without it)")
        need(self.residual in RESIDUALS, "residual", f"one of {list(RESIDUALS)}")
        need(is_num(self.residual_scale) and 0 < self.residual_scale <= 2, "residual_scale", "in (0, 2]")
        need(self.residual == "none" or not self.records_execution, "residual",
             "'none' with learn_from 'executed' or an intervention regulariser (their executed action is not the "
             "policy's output)")
        need(self.residual == "none" or not self.pretrain.enabled, "residual",
             "'none' with a warm start (the clone learns the action, not a residual)")
        need(isinstance(self.pretrain, PT.PretrainConfig), "pretrain", "a PretrainConfig")
        need(isinstance(self.cost, C.CostConfig), "cost", "a CostConfig")
        return self

    @property
    def records_execution(self) -> bool:
        """Whether the rollout keeps the executed actions (for learn_from or the regulariser)."""
        return self.learn_from == "executed" or self.intervention_coef > 0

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
        return batch // self.minibatch_size


@dataclasses.dataclass(frozen=True)
class Hooks:
    """Optional extension points; see the module docstring."""

    action_filter: Optional[Callable[[jax.Array, Any], jax.Array]] = None
    aux_loss: Optional[Callable[[dict, "Batch"], jax.Array]] = None
    aux_params: Any = None


@dataclasses.dataclass(frozen=True)
class ActorUpdate:
    """How an on-policy algorithm updates its actors (and the critic): the one part that
    differs between MAPPO, HAPPO and HATRPO.

    policy(actor) -> apply(actor params, obs (..., N, O)) -> (mean (..., N, A), log_std):
    the policy of all arms. init_params(actor, key, obs (1, O), n_arms) -> actor params.
    init_opt(tx, params {"actor", "critic", ["aux"]}) -> optimiser state. update(cfg, actor,
    critic, tx, params, opt_state, value_norm, batch, key, n_arms, aux_loss) -> (params,
    opt_state, metrics averaged over the update); ``value_norm`` already includes the batch's
    targets. check(cfg, n_arms): raises ConfigError for a batch layout the update cannot take.
    takes_aux: the update adds a ``Hooks.aux_loss`` (and the warm start's DAPG term).
    regularises: the update adds the intervention regulariser (``intervention_coef``).
    """

    policy: Callable
    init_params: Callable
    init_opt: Callable
    update: Callable
    check: Callable = lambda cfg, n_arms: None
    takes_aux: bool = True
    regularises: bool = False


@struct.dataclass
class Transition:
    """One rollout step of E envs and N arms (leading axes (T, E) once stacked).

    obs (E, N, O), global_state (E, G), u (E, N, A) pre-squash action, log_prob (E, N), value
    (E, N) denormalised V(s_t), value_raw (E, N) the critic's normalised output behind it (the
    centre of the value clip), reward (E, N) with non-finite entries replaced by 0, done (E,),
    gamma (E,) discount of the transition (of its ``action_repeat`` control steps), bootstrap
    (E, N) gamma * V(final pre-reset state) on truncated steps (else 0; 0 where non-finite; such
    steps, from a NaN physics step, are counted in the ``nonfinite_steps`` metric), status (E,)
    topology status of s_t, next_status (E,) that of s_t+1 (the final, pre-reset state where the
    episode ended). With the learned scheduler, sched: its ``scheduler.Record`` of the step
    (decided before the arms act) and sched_reward (E,) the step's scheduler reward (eq. 25,
    non-finite entries 0); None otherwise.
    With ``records_execution`` (learn_from executed or the regulariser), a_exec (E, N, A)
    the executed action averaged over the live held control steps and moved (E, N) the share
    of them at which it differed from the proposal; with a cost, cost (E,) the transition's cost
    and cost_value (E, N) the cost critic's V_c(s_t); with a residual policy, residual_clipped
    (E,) the share of its summed action's entries outside the box at the first control step;
    None otherwise.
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
    a_exec: Any = None
    moved: Any = None
    cost: Any = None
    cost_value: Any = None
    residual_clipped: Any = None


@struct.dataclass
class Batch:
    """Flat agent-transitions for the update (leading axis B = T * E * N, the agent fastest);
    a_exec / moved as in ``Transition`` (None unless recorded)."""

    obs: jax.Array
    global_state: jax.Array
    u: jax.Array
    log_prob: jax.Array
    value_raw: jax.Array
    advantage: jax.Array
    target: jax.Array
    status: jax.Array
    next_status: jax.Array
    a_exec: Any = None
    moved: Any = None


@struct.dataclass
class CostState:
    """The cost critic's optimiser state and the Lagrange multiplier (its parameters are
    ``params["cost_critic"]``)."""

    opt_state: Any
    multiplier: C.Multiplier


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
    cost: Any = None
    demos: Any = None
    pretrain_info: Any = None


def optimizer(cfg: MAPPOConfig, n_minibatches: int = 1) -> optax.GradientTransformation:
    """Adam after global-norm clipping; with ``lr_schedule = "linear"`` the rate falls linearly
    to 0 over the planned num_updates * epochs * n_minibatches steps."""
    lr = cfg.lr
    if cfg.lr_schedule == "linear":
        lr = optax.linear_schedule(cfg.lr, 0.0, cfg.num_updates * cfg.epochs * n_minibatches)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))


def trainable(params: dict) -> dict:
    """The part of ``params`` the arms' optimiser trains (everything but the input-normalisation
    moments and the learned scheduler, which has its own update)."""
    return {k: v for k, v in params.items() if k not in (STATS_KEY, SCHEDULER_KEY, COST_CRITIC_KEY)}


def make_train(config: MAPPOConfig, plugin: ActorUpdate, env=None, hooks: Hooks = Hooks()) -> Trainer:
    """Build the training functions of ``config`` with the actor update ``plugin`` (``env``
    defaults to ``make_env_for(config)``)."""
    cfg = config.validate()
    env = make_env_for(cfg) if env is None else env
    n, a_size = env.n_arms, env.action_size
    actor = nets.Actor(a_size, hidden=cfg.hidden, init_log_std=cfg.init_log_std)
    if not plugin.takes_aux and (hooks.aux_loss is not None or hooks.aux_params is not None):
        raise ConfigError(f"mappo.algo = {cfg.algo!r} takes no auxiliary loss hook (its actors train one by one)")
    policy = plugin.policy(actor)
    critic = nets.Critic(hidden=cfg.hidden, risk_classes=3 if cfg.risk_head_coef > 0 else 0)
    n_minibatches = cfg.check_batch(n)
    plugin.check(cfg, n)
    if cfg.pretrain.aux_coef > 0 and not plugin.takes_aux:
        raise ConfigError(f"pretrain.aux_coef must be 0 with mappo.algo = {cfg.algo!r} (its actors train one by one)")
    if (cfg.learn_from == "executed" or cfg.dual_clip > 0) and not plugin.regularises:
        raise ConfigError(f"mappo.learn_from must be 'proposal' and mappo.dual_clip 0 with mappo.algo = {cfg.algo!r} "
                          "(its update has neither)")
    if cfg.intervention_coef > 0 and not plugin.regularises:
        raise ConfigError(f"mappo.intervention_coef must be 0 with mappo.algo = {cfg.algo!r} (its update has no "
                          "intervention regulariser)")
    cost_on = cfg.cost.enabled
    if cost_on and env.topo_cfg is None:
        raise ConfigError("cost.kind must be 'none' for an environment without topology")
    cost_critic = nets.Critic(hidden=cfg.hidden) if cost_on else None
    cost_tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.cost.critic_lr, eps=1e-5))
    cost_gamma = cfg.cost.gamma ** cfg.action_repeat
    tx = optimizer(cfg, n_minibatches)
    envs = EnvBatch(env, cfg.num_envs, cfg.reset_pool, cfg.safety)
    topo_cfg, control_steps = envs.topo_cfg, envs.control_steps
    residual, residual_sum = _residual(cfg, env)
    execute = envs.executor(_compose(None if residual is None else jax.vmap(residual), hooks.action_filter))
    sched = Scheduler(env, cfg.scheduler) if cfg.scheduler.learned else None
    demos_from = _demonstrator(cfg, env, policy) if cfg.pretrain.enabled else None
    if sched is not None and cfg.rollout_len % control_steps:
        raise ConfigError(f"mappo.rollout_len must be a multiple of schedule.control_steps = {control_steps} with the "
                          f"learned scheduler (its decisions fall on schedule-step boundaries), got {cfg.rollout_len}")

    def arm_values(module, name, params, gs, obs):
        """V (..., N) of ``module`` (parameters ``params[name]``) for each arm from the global state
        (..., G) and its observation (..., N, O)."""
        obs, gs = normalise_inputs(params, obs, gs)
        g = jnp.broadcast_to(gs[..., None, :], gs.shape[:-1] + (n, gs.shape[-1]))
        out = module.apply(params[name], g, obs)
        return out[0] if isinstance(out, tuple) else out

    def raw_values(params, gs, obs):
        """The critic's normalised V (..., N) of each arm."""
        return arm_values(critic, "critic", params, gs, obs)

    def values(params, vn, gs, obs):
        return vn.denormalize(raw_values(params, gs, obs))

    def cost_values(params, gs, obs):
        """The cost critic's V_c (..., N) of each arm."""
        return arm_values(cost_critic, COST_CRITIC_KEY, params, gs, obs)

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
        params = {"actor": plugin.init_params(actor, k_a, obs, n), "critic": critic.init(k_c, gs, obs)}
        if hooks.aux_params is not None:
            params["aux"] = hooks.aux_params
        es = envs.reset(k_env)
        if cfg.obs_norm:
            params[STATS_KEY] = input_norm_init(env, cfg.obs_norm_std_min, es.obs, api.global_state(es))
        vn = ValueNorm.init(cfg.value_norm_beta)
        demos = info = None
        if demos_from is not None:
            # the warm start (its key folded from the seed's, so the RL's own stream is unchanged)
            params, vn, demos, info = _warm_start(cfg, demos_from, policy, raw_values if cfg.pretrain.critic else None,
                                                  params, vn, jax.random.fold_in(k_env, 11))
            demos = demos if cfg.pretrain.aux_coef > 0 else None
        opt_state = plugin.init_opt(tx, trainable(params))
        cost_state = None
        if cost_on:
            params[COST_CRITIC_KEY] = cost_critic.init(jax.random.fold_in(k_c, 3), gs, obs)
            cost_state = CostState(opt_state=cost_tx.init(params[COST_CRITIC_KEY]),
                                   multiplier=C.Multiplier.init(cfg.cost))
        sched_state = None
        if sched is not None:
            params[SCHEDULER_KEY], sched_state = sched.init(jax.random.fold_in(k_a, 1))
            es = sched.with_carry(es)
        return TrainState(params=params, opt_state=opt_state, value_norm=vn, env_state=es, key=key,
                          update=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32), sched=sched_state,
                          cost=cost_state, demos=demos, pretrain_info=info)

    def discount(s):
        return step_discount(cfg, api.status(s), topo_cfg, control_steps)

    def rollout_step(carry, _):
        params, vn, s, key, pool, pool_index = carry
        key, k = jax.random.split(key)
        rec = None
        if sched is not None:
            key, k_s = jax.random.split(key)
            s, rec = jax.vmap(sched.decide, in_axes=(None, None, 0, 0))(
                params[SCHEDULER_KEY], gs_norm(params), s, jax.random.split(k_s, cfg.num_envs))
        mean, log_std = policy(params["actor"], normalise_inputs(params, s.obs)[0])
        u, act, logp = nets.sample_squashed(k, mean, log_std)
        gs = api.global_state(s)
        v_raw = raw_values(params, gs, s.obs)
        v = vn.denormalize(v_raw)
        status = api.status(s)
        s2, (final_gs, final_obs, next_status), pool_index, reward, gamma, sinfo, live, statuses = envs.step_held(
            s, act, pool, pool_index, cfg.action_repeat, recording(execute) if cfg.records_execution else execute,
            discount)
        a_exec = moved = cost = cost_v = clipped = None
        if residual_sum is not None:
            # the share of the held residual sum's entries outside the box, at the transition's first step
            clipped = jnp.mean(jnp.abs(jax.vmap(residual_sum)(act, s)) > 1.0, axis=(-2, -1)).astype(jnp.float32)
        if cfg.records_execution:
            sinfo, executed = sinfo
            a_exec = live_mean(executed, live)
            # a control step moved an arm where its executed action differs from the proposal
            moved = live_mean((jnp.max(jnp.abs(executed - act), -1) > cfg.safety.epsilon).astype(jnp.float32), live)
            if cfg.learn_from == "executed":
                # the executed action where it was moved, the proposal's own sample elsewhere
                u = jnp.where(moved[..., None] > 0, jnp.arctanh(jnp.clip(a_exec, -EXEC_BOUND, EXEC_BOUND)), u)
                logp = nets.squashed_log_prob(mean, log_std, u)
        if cost_on:
            cost = C.held_costs(status, statuses, live, cfg.cost.kind)
            cost_v = cost_values(params, gs, s.obs)
        boot = truncation_bootstrap(cfg, gamma, api.truncated(s2), values(params, vn, final_gs, final_obs))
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
                        sched=rec, sched_reward=s_rew, a_exec=a_exec, moved=moved, cost=cost, cost_value=cost_v,
                        residual_clipped=clipped)
        ep = step_record(s2, reward, bad, sinfo, sched is not None, live)
        return (params, vn, s2, key, pool, pool_index), (tr, ep)

    bt = lambda x: jnp.broadcast_to(x[..., None], x.shape + (n,))

    def collect(ts: TrainState):
        """One rollout of ``rollout_len`` steps of the batch of envs with the current policy:
        (Transition stacked (T, E, ...), episode sums, final env state, next key, pool index)."""
        key, k_pool = jax.random.split(ts.key)
        pool, pool_index = envs.pool(k_pool)
        (_, _, es, key, _, pool_index), (traj, ep) = jax.lax.scan(
            rollout_step, (ts.params, ts.value_norm, ts.env_state, key, pool, pool_index), None, cfg.rollout_len)
        return traj, ep, es, key, pool_index

    def advantages(params, vn, traj: Transition, es):
        """GAE over the rollout: rewards plus truncation bootstraps, cut where ``done``, per-step
        discounts ``traj.gamma``, bootstrapped from V of the final state."""
        last_v = values(params, vn, api.global_state(es), es.obs)
        return gae(traj.reward + traj.bootstrap, traj.value, bt(traj.done), bt(traj.gamma), last_v, cfg.gae_lambda)

    def update(ts: TrainState, _):
        params, vn = ts.params, ts.value_norm
        traj, ep, es, key, pool_index = collect(ts)
        adv, ret = advantages(params, vn, traj, es)
        vn = vn.update(ret)
        t, e = cfg.rollout_len, cfg.num_envs
        extra = {}
        if cost_on:
            last_c = cost_values(params, api.global_state(es), es.obs)
            adv_c, ret_c = gae(bt(traj.cost), traj.cost_value, bt(traj.done), jnp.full((t, e, n), cost_gamma),
                               last_c, cfg.gae_lambda)
            adv = C.combined_advantage(adv, adv_c, ts.cost.multiplier.value)
        gs = jnp.broadcast_to(traj.global_state[:, :, None], (t, e, n, traj.global_state.shape[-1]))
        flat = lambda x: x.reshape((t * e * n,) + x.shape[3:])
        obs_in, gs_in = normalise_inputs(params, traj.obs, gs)
        rec = cfg.records_execution
        batch = Batch(obs=flat(obs_in), global_state=flat(gs_in), u=flat(traj.u),
                      log_prob=flat(traj.log_prob), value_raw=flat(traj.value_raw), advantage=flat(adv),
                      target=flat(ret), status=flat(bt(traj.status)), next_status=flat(bt(traj.next_status)),
                      a_exec=flat(traj.a_exec) if rec else None, moved=flat(traj.moved) if rec else None)
        if residual_sum is not None:
            extra["residual_clipped"] = jnp.mean(traj.residual_clipped)
        if rec:
            extra["executed_moved"] = jnp.mean(traj.moved)
            extra["executed_saturated"] = jnp.mean(((traj.moved > 0)[..., None] & (jnp.abs(traj.a_exec) > EXEC_BOUND))
                                                   .astype(jnp.float32))
        aux = hooks.aux_loss
        if cfg.pretrain.aux_coef > 0:
            key, k_aux = jax.random.split(key)
            aux, extra["dapg_weight"] = _dapg(cfg.pretrain, policy, params, ts.demos, ts.update, k_aux, hooks.aux_loss)
        key, k = jax.random.split(key)
        params, opt_state, info = plugin.update(cfg, actor, critic, tx, params, ts.opt_state, vn, batch, k, n, aux)
        cost_state = ts.cost
        if cost_on:
            key, k_c = jax.random.split(key)
            params, cost_state, c_info = _fit_cost(cfg, cost_critic, cost_tx, params, ts.cost, batch.obs,
                                                   batch.global_state, flat(ret_c), traj.cost, k_c,
                                                   env.max_episode_steps)
            extra.update(c_info)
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
            params = input_norm_update(params, traj.obs, traj.global_state)
        metrics = reduce_records(ep, cfg.reset_pool, pool_index)
        steps = ts.env_steps + t * e * cfg.action_repeat
        metrics.update(info, env_steps=steps, update=ts.update + 1, value_mean=vn.stats()[0],
                       value_std=vn.stats()[1], log_std=jnp.mean(params["actor"]["params"]["log_std"]), **extra)
        ts = ts.replace(params=params, opt_state=opt_state, value_norm=vn, env_state=es, key=key,
                        update=ts.update + 1, env_steps=steps, sched=sched_state, cost=cost_state)
        return ts, metrics

    def train_chunk(ts: TrainState, n_updates: int):
        return jax.lax.scan(update, ts, None, n_updates)

    def train(key: jax.Array):
        return train_chunk(init(key), cfg.num_updates)

    def act(params, obs, key=None, deterministic=True):
        """tanh(mean), or a squashed sample with ``key`` where ``deterministic`` is False (a
        Python bool or a traced bool: one actor evaluation either way)."""
        mean, log_std = policy(params["actor"], normalise_inputs(params, obs)[0])
        if key is None or deterministic is True:
            return jnp.tanh(mean)
        return jnp.where(deterministic, jnp.tanh(mean), nets.sample_squashed(key, mean, log_std)[1])

    return Trainer(config=cfg, env=env, init=init, train_chunk=train_chunk, train=train, act=act, collect=collect,
                   advantages=advantages, schedule=None if sched is None else schedule,
                   schedule_init=None if sched is None else sched.with_carry, hold=cfg.action_repeat,
                   action_filter=residual)


def _residual(cfg: MAPPOConfig, env):
    """(filter, sum), or (None, None) without ``residual``: sum(actions (N, A), brax state) =
    reach(s) + residual_scale * actions, the residual policy's action on the scripted reach
    controller, and filter = sum clipped to the action box (computed at every control step; the
    share of entries the clip moves is the metric ``residual_clipped``)."""
    if cfg.residual == "none":
        return None, None
    from tamarl_jax.envs.scripted import reach_policy

    if getattr(env, "reach", None) is None:
        raise ConfigError("mappo.residual must be 'none' for an environment without the arms' reach table")
    base = reach_policy(env)
    total = lambda act, s: base(s.pipeline_state) + cfg.residual_scale * act
    return (lambda act, s: jnp.clip(total(act, s), -1.0, 1.0)), total


def _compose(first, second):
    """The action filter ``second`` after ``first`` (either may be None)."""
    if first is None or second is None:
        return first or second
    return lambda act, s: second(first(act, s), s)


def _demonstrator(cfg: MAPPOConfig, env, policy):
    """record(key, params, by_clone) -> (Demos, metrics) of one round of the warm start
    (``algos.pretrain``): ``pcfg.envs`` environments of the training environment with the
    demonstrator's schedule rule, behind the backup stage where configured, driven for
    ``decisions`` decisions (each held for ``action_repeat`` control steps) by the scripted
    controller, or where ``by_clone`` by the current clone's mean action (``params``), and
    labelled at each decision state with the demonstrator's action as the layer executes it
    there."""
    from tamarl_jax.envs.scripted import reach_policy
    from tamarl_jax.safety import SafetyConfig

    pcfg = cfg.pretrain
    d_env = make_env_for(dataclasses.replace(cfg, env_overrides=PT.demo_overrides(pcfg, cfg.env_overrides),
                                             scheduler=SchedulerConfig()))
    if getattr(d_env, "reach", None) is None:
        raise ConfigError("pretrain.demonstrator must be 'none' for an environment without the arms' reach table")
    if (d_env.observation_size, d_env.global_state_size) != (env.observation_size, env.global_state_size):
        raise ConfigError("pretrain.demonstrator: its environment's observations differ from the training one's")
    d_envs = EnvBatch(d_env, pcfg.envs, 4, PT.demo_safety(pcfg) or SafetyConfig())
    execute = d_envs.executor()
    act_of = jax.vmap(reach_policy(d_env))
    discount = lambda st: step_discount(cfg, api.status(st), d_envs.topo_cfg, d_envs.control_steps)

    def record(key, params, by_clone):
        k_reset, k_pool = jax.random.split(key)
        pool, pool_index = d_envs.pool(k_pool)

        def body(carry, _):
            s, pool_index = carry
            demo = act_of(s.pipeline_state)
            label = execute(demo, s)[0]
            mine = jnp.tanh(policy(params["actor"], normalise_inputs(params, s.obs)[0])[0])
            s2, _, pool_index, reward, gamma, _, _, _ = d_envs.step_held(
                s, jnp.where(by_clone, mine, demo), pool, pool_index, cfg.action_repeat, execute, discount)
            ended = api.episode_done(s2)
            comp = jnp.sum(ended * api.episode_metrics(s2)["completion_rate"])
            return (s2, pool_index), (s.obs, api.global_state(s), label, reward, s2.done, gamma, comp)

        (_, pool_index), (obs, gs, act, reward, done, gamma, comp) = jax.lax.scan(
            body, (d_envs.reset(k_reset), pool_index), None, pcfg.decisions)
        bad = ~jnp.isfinite(reward)
        ret, valid = PT.returns(jnp.where(bad, 0.0, reward), done, gamma)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        target, at_bound = PT.bounded_targets(flat(act))
        demos = PT.Demos(obs=flat(obs), global_state=flat(gs), action=target, ret=flat(ret), valid=flat(valid),
                         weight=jnp.ones(valid.size, jnp.float32))
        info = {"episodes": jnp.sum(done), "targets_at_bound": at_bound, "completion": jnp.sum(comp) / jnp.maximum(jnp.sum(done), 1.0),
                "nonfinite_rewards": jnp.sum(bad), "reset_pool_reused": jnp.sum(jnp.maximum(pool_index - 4, 0))}
        return demos, info

    return record


def _warm_start(cfg: MAPPOConfig, record, policy, values, params: dict, vn, key):
    """The warm start (``algos.pretrain``): ``rounds`` rounds of recording and cloning into one
    buffer of every round's transitions, the first round driven by the demonstrator and the
    later ones by the clone (DAgger); the input moments and the value moments are moved by the
    first round's inputs and returns. Returns (params, ValueNorm, the buffer, metrics)."""
    pcfg = cfg.pretrain
    k_first, k_rounds = jax.random.split(key)
    first, info0 = record(k_first, params, jnp.bool_(False))
    if cfg.obs_norm:
        params = input_norm_update(params, first.obs, first.global_state)
    if pcfg.critic:
        vn = vn.update(first.ret, jnp.broadcast_to(first.valid[:, None], first.ret.shape))
    size = first.valid.shape[0]
    buf = jax.tree.map(lambda x: jnp.concatenate([x] + [jnp.zeros_like(x)] * (pcfg.rounds - 1)), first)
    start = PT.bc_error(policy, params["actor"], normalise_inputs(params, first.obs)[0], first.action)
    params, bc = PT.clone(policy, values, params, vn, buf, pcfg, cfg.max_grad_norm, jax.random.fold_in(k_rounds, 0))
    info = {"pretrain_episodes": info0["episodes"], "pretrain_demo_completion": info0["completion"],
            "pretrain_nonfinite_rewards": info0["nonfinite_rewards"],
            "pretrain_reset_pool_reused": info0["reset_pool_reused"], "pretrain_targets_at_bound": info0["targets_at_bound"],
            "pretrain_value_loss_start": bc["pretrain_value_loss_start"]}

    def one_round(carry, r):
        params, buf = carry
        k_rec, k_bc = jax.random.split(jax.random.fold_in(k_rounds, r))
        new, rec = record(k_rec, params, jnp.bool_(True))
        buf = jax.tree.map(lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x, r * size, 0), buf, new)
        params, bc = PT.clone(policy, values, params, vn, buf, pcfg, cfg.max_grad_norm, k_bc)
        return (params, buf), (rec["completion"], bc)

    if pcfg.rounds > 1:
        (params, buf), (comp, bcs) = jax.lax.scan(one_round, (params, buf), jnp.arange(1, pcfg.rounds))
        bc = jax.tree.map(lambda x: x[-1], bcs)
        info["pretrain_clone_completion"] = comp[-1]
    info.update(pretrain_bc_error_start=start, pretrain_bc_error=bc["pretrain_bc_error"],
                pretrain_value_loss=bc["pretrain_value_loss"])
    return params, vn, buf, info


def _dapg(pcfg, policy, params, demos, update, key, user_aux):
    """(the update's auxiliary loss: the DAPG term on ``aux_batch`` drawn joint transitions of the
    recording, weighted aux_coef * aux_decay ** update, plus the user hook's; the weight)."""
    d = demos.action.shape[0]
    idx = jax.random.permutation(key, d)[:pcfg.aux_batch]
    part = jax.tree.map(lambda x: x[idx], demos)
    weight = pcfg.aux_coef * jnp.asarray(pcfg.aux_decay, jnp.float32) ** update
    dapg = PT.aux_bc_loss(policy, normalise_inputs(params, part.obs)[0], part.action, weight)
    if user_aux is None:
        return dapg, weight
    return (lambda p, mb: dapg(p, mb) + user_aux(p, mb)), weight


def _fit_cost(cfg, cost_critic, cost_tx, params, cost_state: CostState, obs, global_state, ret, costs, key,
              episode_steps: int):
    """The cost critic's regression of the rollout's cost returns ``ret`` (B,) on the update's
    normalised agent-transitions ``obs`` (B, O) and ``global_state`` (B, G) (its epochs and
    minibatch size), and the multiplier's step on J_c measured from the transition costs (T, E);
    returns (params, CostState, metrics)."""
    data = {"gs": global_state, "obs": obs, "ret": ret}

    def loss(p, mb):
        err = 0.5 * jnp.mean(jnp.square(cost_critic.apply(p, mb["gs"], mb["obs"]) - mb["ret"]))
        return err, {"cost_value_loss": err}

    new, opt_state, info = minibatch_epochs(loss, cost_tx, params[COST_CRITIC_KEY], cost_state.opt_state, data, key,
                                            cfg.epochs, cfg.minibatch_size)
    j_c = C.episode_cost(costs, cfg.action_repeat, episode_steps)
    mult = C.update_multiplier(cfg.cost, cost_state.multiplier, j_c)
    metrics = {"cost_episode": j_c, "lagrange_multiplier": cost_state.multiplier.value,
               "cost_value_loss": jnp.mean(info["cost_value_loss"])}
    return {**params, COST_CRITIC_KEY: new}, CostState(opt_state=opt_state, multiplier=mult), metrics
