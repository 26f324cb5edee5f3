"""The environment side of every training program: the batch of auto-resetting environments
(optionally reset from a pool of fresh episodes drawn per rollout), the safety layer between the
policy and ``env.step``, and the per-step episode sums and their per-update reduction into
metrics. MAPPO / HAPPO / HATRPO (``algos.on_policy``) and the off-policy algorithms
(``algos.off_policy``) collect through it; each adds only what its learner stores.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import jax.numpy as jnp

from tamarl_jax.envs import api
from tamarl_jax.envs.wrappers import AutoResetWrapper, VmapWrapper
from tamarl_jax.safety import SafetyConfig, make_layer, safety_metrics

# the learned scheduler's episode metrics: its return (eq. 25) and its rejected choices (0 by construction)
SCHEDULER_EPISODE_KEYS = ("scheduler_return", "scheduler_rejected")
SAFETY_KEYS = ("safety_intervention_rate", "safety_correction", "safety_violation_steps", "safety_qp_fallbacks",
               "safety_backup_rate")
EPISODE_KEYS = ("episode_return", "episode_return_eval", "completion_rate", "episode_entangled", "idle_rate",
                "c1_violations", "c2_limited", "c3_violations")


@dataclasses.dataclass(frozen=True)
class EnvBatch:
    """``num_envs`` auto-resetting copies of ``env`` and the safety layer of ``safety``.

    reset_pool: fresh episodes drawn per environment at the start of every rollout (``pool``),
    from which environments that finish during the rollout restart; 0 computes the fresh
    episodes inside the step. topo_cfg / control_steps: the environment's topology config (None
    for an environment without one) and control steps per schedule step (1 without a schedule).
    """

    env: Any
    num_envs: int
    reset_pool: int = 1
    safety: SafetyConfig = SafetyConfig()

    @property
    def venv(self):
        return VmapWrapper(self.env)

    @property
    def auto(self):
        return AutoResetWrapper(self.venv)

    @property
    def topo_cfg(self):
        return self.env.topo_cfg

    @property
    def control_steps(self) -> int:
        return self.env.control_steps

    @property
    def layer(self):
        """The seed's safety layer vmapped over the env batch, or None when it is off."""
        return jax.vmap(make_layer(self.env, self.safety)) if self.safety.enabled else None

    def executor(self, action_filter=None):
        """``make_executor`` of the batch: the action filter on the batch, the safety layer
        vmapped over it."""
        return make_executor(self.env, self.safety, action_filter, batched=True)

    def reset(self, key: jax.Array):
        """The batch's initial states from one key."""
        return self.auto.reset(jax.random.split(key, self.num_envs))

    def pool(self, key: jax.Array):
        """(reset pool of this rollout or None, pool index (E,) zeros)."""
        pool = self.auto.reset_pool(jax.random.split(key, self.num_envs), self.reset_pool) if self.reset_pool else None
        return pool, jnp.zeros((self.num_envs,), jnp.int32)

    def step(self, s, act, pool, pool_index):
        """Auto-resetting step of the batch (from ``pool`` when given) that also returns the
        pre-reset (global states, observations, topology statuses) and the new pool index:
        ``step_held`` for one control step with the action as given."""
        s2, final, pool_index, *_ = self.step_held(s, act, pool, pool_index, 1, lambda a, _: (a, None),
                                                   lambda st: jnp.ones(st.done.shape, jnp.float32))
        return s2, final, pool_index

    def step_held(self, s, act, pool, pool_index, repeat: int, execute, discount):
        """One transition of the batch (``held_step`` on ``venv.step``), then the auto-reset
        (from ``pool`` when given).

        Returns (state after the reset, the pre-reset (global states, observations, topology
        statuses), the new pool index, reward (E, N), discount (E,), the safety infos stacked
        over the ``repeat`` steps or None, live (repeat, E), and the topology status after each
        control step (repeat, E)); see ``held_step``."""
        em = api.episode_metrics(s)
        nxt, reward, disc, info, live, trace = held_step(self.venv.step, s, act, repeat, execute, discount)
        final = (api.global_state(nxt), nxt.obs, api.status(nxt))
        statuses = api.status(trace)
        if pool is None:
            return self.auto.reset_done(nxt, em), final, pool_index, reward, disc, info, live, statuses
        s2, pool_index = self.auto.reset_done(nxt, em, pool=pool, pool_index=pool_index)
        return s2, final, pool_index, reward, disc, info, live, statuses


def make_executor(env, safety: SafetyConfig, action_filter=None, batched: bool = False):
    """execute(act, state) -> (executed action, safety info or None): the policy's squashed
    proposal ``act`` ((E,) N, A) through ``action_filter(act, state)`` (when given), then the
    safety layer of ``safety`` (when enabled; vmapped over the batch where ``batched``).
    Training and evaluation execute every action through it."""
    layer = make_layer(env, safety) if safety.enabled else None
    if layer is not None and batched:
        layer = jax.vmap(layer)

    def execute(act, s):
        if action_filter is not None:
            act = action_filter(act, s)
        if layer is not None:
            return layer(act, s.pipeline_state)
        return act, None

    return execute


def recording(execute):
    """``execute`` that also returns its executed action: (action, (safety info or None,
    action)), so that ``held_step`` stacks the executed actions of its control steps."""
    def ex(act, s):
        out, info = execute(act, s)
        return out, (info, out)

    return ex


def live_mean(x: jax.Array, live: jax.Array) -> jax.Array:
    """Mean over the live control steps of values stacked (repeat, E, ...), live (repeat, E)."""
    w = jnp.reshape(live, live.shape + (1,) * (x.ndim - live.ndim)).astype(x.dtype)
    return jnp.sum(w * x, axis=0) / jnp.maximum(jnp.sum(w, axis=0), 1.0)


def held_step(step, s, act, repeat: int, execute, discount, freeze: bool = True):
    """``repeat`` control steps of ``step(state, action)`` under the held proposal ``act``
    (..., N, A) from the state ``s`` (one environment, or a batch with ``step`` batched): the
    one stepping path of the training rollouts and of the evaluation.

    Every control step executes ``execute(act, state) -> (action, safety info or None)`` on its
    own state, so an action filter or the safety layer acts at every control step. With
    ``freeze`` an environment whose episode ends within the repeat is held at its final state
    for the remaining steps (their results are discarded); without it, it keeps stepping (the
    evaluation, which masks what follows the episode's end itself).

    Returns (state after the last step, reward (..., N): the arm rewards r_i of the live control
    steps i summed as sum_i (prod_{l<i} g_l) r_i, discount (...): prod_i g_i over the live
    steps, with g_i = ``discount(state_i)`` (the per-control-step discount of the state the step
    starts from), the safety infos stacked over the ``repeat`` steps or None, live (repeat,
    ...): whether each step belonged to the episode, for ``safety_metrics``, and the states after
    each step stacked (repeat, ...)). With ``repeat`` 1 this is one ``step`` with the step's
    arm rewards and ``discount(s)``."""
    if repeat == 1:
        a, info = execute(act, s)
        disc = discount(s)
        nxt = step(s, a)
        live = jnp.ones((1,) + disc.shape, bool)
        info = None if info is None else jax.tree.map(lambda x: x[None], info)
        return nxt, api.arm_rewards(nxt), disc, info, live, jax.tree.map(lambda x: x[None], nxt)

    # one scan over the repeat, so the step is compiled once; the first step is always live (a
    # fresh state still carries the finished episode's done flag)
    def inner(carry, i):
        cur, reward, disc = carry
        live = (i == 0) | (cur.done == 0)
        a, info = execute(act, cur)
        g = discount(cur)
        new = step(cur, a)
        new = new.replace(info={**cur.info, **new.info})  # an env may drop the wrappers' keys
        reward = reward + jnp.where(live[..., None], disc[..., None] * api.arm_rewards(new), 0.0)
        if freeze:
            keep = lambda x, old: jnp.where(jnp.reshape(live, live.shape + (1,) * (x.ndim - live.ndim)), x, old)
            new = jax.tree.map(keep, new, cur)
        return (new, reward, jnp.where(live, disc * g, disc)), (info, live, new)

    init = (s, jnp.zeros(act.shape[:-1], jnp.float32), jnp.ones(act.shape[:-2], jnp.float32))
    (nxt, reward, disc), (info, live, trace) = jax.lax.scan(inner, init, jnp.arange(repeat))
    return nxt, reward, disc, info, live, trace


def step_record(s2, reward: jax.Array, bad: jax.Array, sinfo=None, scheduler: bool = False, live=None) -> dict:
    """The step's contribution to the update's metrics: sums over the envs whose episode ended
    of their episode metrics (the keys of ``EPISODE_KEYS`` the env reports, entanglement events,
    the scheduler's with ``scheduler``), the number of episodes ended, the mean reward,
    ``nonfinite_steps`` (env steps with a non-finite reward or bootstrap: ``bad`` (E,)), and the
    safety layer's step metrics with ``sinfo`` (over the control steps where ``live`` is true,
    when given: those of a held action, ``EnvBatch.step_held``)."""
    ep_done = api.episode_done(s2)
    em = api.episode_metrics(s2)
    keys = [k for k in EPISODE_KEYS + ("episode_entangle_events",) if k in em]
    if scheduler:
        keys += list(SCHEDULER_EPISODE_KEYS)
    ep = {k: jnp.sum(ep_done * em[k]) for k in keys}
    ep["episodes"] = jnp.sum(ep_done)
    ep["step_reward"] = jnp.mean(reward)
    ep["nonfinite_steps"] = jnp.sum(bad)
    if sinfo is not None:
        ep.update(safety_metrics(sinfo, live))
    return ep


def reduce_records(ep: dict, reset_pool: int, pool_index: Optional[jax.Array]) -> dict:
    """Metrics of one update from its stacked ``step_record``s: each episode metric averaged
    over the episodes that ended (NaN when none did), ``episodes``, the mean ``step_reward``,
    ``nonfinite_steps``, the safety metrics averaged over steps, and ``reset_pool_reused`` (fresh
    episodes taken from a pool entry already used in the rollout)."""
    sums = jax.tree.map(jnp.sum, ep)
    count = sums.pop("episodes")
    step_reward = jnp.mean(ep["step_reward"])
    sums.pop("step_reward")
    nonfinite = sums.pop("nonfinite_steps")
    safety = {k: jnp.mean(ep[k]) for k in SAFETY_KEYS if k in ep}
    for k in safety:
        sums.pop(k)
    nan = jnp.float32(jnp.nan)
    metrics = {k: jnp.where(count > 0, v / jnp.maximum(count, 1), nan) for k, v in sums.items()}
    reused = jnp.sum(jnp.maximum(pool_index - reset_pool, 0)) if reset_pool else jnp.zeros((), jnp.int32)
    metrics.update(safety)
    metrics.update(episodes=count, step_reward=step_reward, nonfinite_steps=nonfinite, reset_pool_reused=reused)
    return metrics
