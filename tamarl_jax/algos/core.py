"""What every training algorithm shares: the common part of their configs, the ``Trainer`` that
every ``make_train`` returns, input normalisation, the per-step discount (eq. 28 of "Topology-
Driven Anti-Entanglement Control for Soft Robots") and the truncation bootstrap, and the
environment of a config.

Notation: N arms, E environments per seed, T rollout steps, O observation size, G global-state
size, A action size per arm.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, Optional

import jax
import jax.numpy as jnp

from tamarl_jax.algos.obs_norm import RunningMoments
from tamarl_jax.algos.scheduler import SchedulerConfig
from tamarl_jax.checks import Checker, is_int, is_num, is_widths
from tamarl_jax.safety import SafetyConfig
from tamarl_jax.topology import dynamic_discount

# the topology switches every algorithm has; its TA variant turns them on
TOPOLOGY_SWITCHES = ("topology_state", "topology_reward", "dynamic_discount")


@dataclasses.dataclass(frozen=True)
class CommonConfig:
    """The fields every algorithm's config has (each family's config adds its own).

    algo: the algorithm's name (a row of ``algos.registry``). scenario / env_overrides: the
    environment (``envs.make_env(scenario, **env_overrides)``); the topology switches below
    override ``env_overrides["topology"]``. topology_state / topology_reward: the topology part of
    the observations and of the reward; dynamic_discount: eq. 28's discount gamma_t from the
    topology status of s_t (else the fixed ``gamma``). num_envs: parallel environments per seed.
    rollout_len: transitions per environment and update. num_updates: updates of ``train``.
    gamma: discount per schedule step. max_grad_norm: global gradient-norm clip. hidden: the
    actor's MLP widths. obs_norm: normalise the networks' inputs by running moments (kept in
    ``params["obs_norm"]``, so that evaluation and checkpoints carry them; not trained),
    initialised from the first observations and updated after each update with the rollout's
    inputs; obs_norm_std_min: the smallest standard deviation divided by.
    discount_per_schedule_step: ``gamma`` and the eq. 28 discounts are per schedule step (the
    paper's time unit), applied per control step as gamma^(1 / control_steps); False applies them
    per control step as they are. time_limit: "terminal" (the window end is a terminal state; the
    critic's global state carries the time left) or "bootstrap" (the window end is a truncation,
    bootstrapped with gamma V(s_T); the time left is hidden from the critic). reset_pool: fresh
    episodes drawn per environment at the start of every rollout, from which environments that
    finish during it restart (0: fresh episodes computed inside the step); an environment
    finishing more often than that within one rollout replays an entry, counted in the metric
    ``reset_pool_reused``. safety: the safety layer (a YAML ``safety:`` section). scheduler: who
    assigns processes to arms (a YAML ``scheduler:`` section). dynamic_concurrency: eq. 27's cap
    on busy arms from the braid length, for the greedy rule and the learned scheduler alike.
    """

    SECTION: ClassVar[str] = "common"  # the YAML section of the family's own fields

    algo: str = "ta_mappo"
    scenario: str = "simple"
    env_overrides: dict = dataclasses.field(default_factory=dict)
    topology_state: bool = True
    topology_reward: bool = True
    dynamic_discount: bool = True
    num_envs: int = 8
    rollout_len: int = 32
    num_updates: int = 100
    gamma: float = 0.99
    max_grad_norm: float = 0.5
    hidden: tuple = (128, 128)
    obs_norm: bool = True
    obs_norm_std_min: float = 0.05
    discount_per_schedule_step: bool = True
    time_limit: str = "terminal"
    reset_pool: int = 1
    safety: SafetyConfig = SafetyConfig()
    scheduler: SchedulerConfig = SchedulerConfig()
    dynamic_concurrency: bool = False

    def check_common(self) -> Checker:
        """Check the common fields; returns the checker for the family's own fields."""
        c = Checker(self.SECTION, self)
        need = c.need
        need(isinstance(self.algo, str) and bool(self.algo), "algo", "an algorithm name")
        need(isinstance(self.scenario, str) and bool(self.scenario), "scenario", "a scenario name or YAML path")
        need(isinstance(self.env_overrides, dict), "env_overrides", "a mapping of env config overrides")
        need("concurrency" not in self.env_overrides, "env_overrides",
             f"free of 'concurrency' (set {self.SECTION}.dynamic_concurrency)")
        c.flags(*TOPOLOGY_SWITCHES, "obs_norm", "discount_per_schedule_step", "dynamic_concurrency")
        for f in ("num_envs", "rollout_len", "num_updates"):
            need(is_int(getattr(self, f)) and getattr(self, f) >= 1, f, "an integer >= 1")
        need(is_int(self.reset_pool) and 0 <= self.reset_pool <= 64, "reset_pool", "an integer in [0, 64]")
        need(is_num(self.gamma) and 0 < self.gamma <= 1, "gamma", "in (0, 1]")
        need(is_num(self.max_grad_norm) and self.max_grad_norm >= 0, "max_grad_norm", ">= 0")
        need(is_widths(self.hidden), "hidden", "a non-empty list of positive integers")
        need(is_num(self.obs_norm_std_min) and 0 < self.obs_norm_std_min <= 1, "obs_norm_std_min", "in (0, 1]")
        need(self.time_limit in ("terminal", "bootstrap"), "time_limit", "'terminal' or 'bootstrap'")
        need(isinstance(self.safety, SafetyConfig), "safety", "a SafetyConfig")
        need(isinstance(self.scheduler, SchedulerConfig), "scheduler", "a SchedulerConfig")
        return c


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The jit/vmap-able functions of one configuration: what every ``make_train`` returns, and
    all that the driver, the evaluation and the benchmarks use.

    init(key) -> state; train_chunk(state, n) -> (state, metrics of n updates stacked on a
    leading axis); train(key) -> (final state, metrics of num_updates updates); act(params, obs,
    key, deterministic) -> actions (..., A) in (-1, 1). hold: control steps each policy action
    is held (the config's action_repeat; 1 for the algorithms that act at every control step).
    collect(state): one rollout (its outputs are the family's). advantages(params, value_norm,
    traj, final env state) -> (GAE advantages, returns) (T, E, N) for the on-policy family, None
    otherwise. schedule(params, brax state, key, deterministic) -> state: the learned scheduler's
    decision on one environment (a no-op off decision points), None with the greedy rule;
    schedule_init(state) -> state with the scheduler's initial carry. action_filter(actions (N,
    A), brax state of one environment) -> the actions the environment is sent (before the safety
    layer), for a policy whose output is not the action itself (a residual on a scripted
    controller), None otherwise; the evaluation applies it as the training rollout does.
    """

    config: Any
    env: Any
    init: Callable
    train_chunk: Callable
    train: Callable
    act: Callable
    collect: Callable
    advantages: Optional[Callable] = None
    schedule: Optional[Callable] = None
    schedule_init: Optional[Callable] = None
    hold: int = 1
    action_filter: Optional[Callable] = None


# ---- input normalisation: running moments of the observations and the global state


STATS_KEY = "obs_norm"


def input_norm_init(env, std_min: float, obs: jax.Array, global_state: jax.Array) -> dict:
    """The moments of the first observations (..., O) and global states (..., G)."""
    return {"obs": RunningMoments.init(env.observation_size, std_min).update(obs),
            "global_state": RunningMoments.init(env.global_state_size, std_min).update(global_state)}


def normalise_inputs(params: dict, obs: jax.Array, global_state: Optional[jax.Array] = None):
    """(obs, global_state) normalised by ``params["obs_norm"]``; unchanged without it."""
    st = params.get(STATS_KEY)
    if st is None:
        return obs, global_state
    return st["obs"].normalize(obs), (None if global_state is None else st["global_state"].normalize(global_state))


def input_norm_update(params: dict, obs: jax.Array, global_state: jax.Array) -> dict:
    """``params`` with the moments moved by the rollout's inputs; unchanged without them."""
    st = params.get(STATS_KEY)
    if st is None:
        return params
    return {**params, STATS_KEY: {"obs": st["obs"].update(obs), "global_state": st["global_state"].update(global_state)}}


# ---- discounts and the window end


def step_discount(cfg: CommonConfig, status: jax.Array, topo_cfg, control_steps: int) -> jax.Array:
    """Discount of one control step (float32, shape of ``status``): eq. 28's gamma of the status
    (``dynamic_discount``) or the fixed ``gamma``, per schedule step, raised to 1 / control_steps
    (``discount_per_schedule_step``)."""
    if cfg.dynamic_discount:
        gamma = dynamic_discount(status, topo_cfg)
    else:
        gamma = jnp.full(jnp.shape(status), cfg.gamma, jnp.float32)
    return gamma ** (1.0 / control_steps) if cfg.discount_per_schedule_step else gamma


def truncation_bootstrap(cfg: CommonConfig, gamma: jax.Array, truncated: jax.Array, v_final: jax.Array) -> jax.Array:
    """Term (E, N) added to the last reward of an episode cut at the window end: gamma V(s_T) of
    the final pre-reset state with ``time_limit = "bootstrap"``, 0 with ``"terminal"``.
    ``gamma``, ``truncated`` (E,); ``v_final`` (E, N)."""
    if cfg.time_limit == "terminal":
        return jnp.zeros_like(v_final)
    return (gamma * truncated)[:, None] * v_final


def make_env_for(config: CommonConfig):
    """The environment of ``config`` with its topology switches applied."""
    from tamarl_jax.envs import make_env

    ov = dict(config.env_overrides)
    ov["topology"] = {**(ov.get("topology") or {}), "aware": config.topology_state, "reward": config.topology_reward}
    ov["obs_time_left"] = config.time_limit == "terminal"
    ov["concurrency"] = config.dynamic_concurrency
    if config.scheduler.learned:
        ov["schedule"] = {**(ov.get("schedule") or {}), "rule": "external"}
    return make_env(config.scenario, **ov)
