"""The environment side of every training program: the batch of auto-resetting environments
(optionally reset from a pool of fresh episodes drawn per rollout), the safety layer between the
policy and ``env.step``, and the per-step episode sums and their per-update reduction into
metrics. MAPPO / HAPPO / HATRPO (``algos.mappo``) and the off-policy algorithms
(``algos.off_policy``) collect through it; each adds only what its learner stores.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import jax.numpy as jnp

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
        return getattr(self.env, "topo_cfg", None)

    @property
    def control_steps(self) -> int:
        return getattr(getattr(getattr(self.env, "cfg", None), "schedule", None), "control_steps", 1)

    @property
    def layer(self):
        """The seed's safety layer vmapped over the env batch, or None when it is off."""
        return jax.vmap(make_layer(self.env, self.safety)) if self.safety.enabled else None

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
        """One transition of the batch: ``repeat`` control steps under the held proposal ``act``
        (E, N, A), then the auto-reset (from ``pool`` when given). Every control step executes
        ``execute(act, state) -> (action, safety info or None)`` on its own state, so an action
        filter or the safety layer acts at every control step. An environment whose episode
        ends within the repeat is held at its final state for the remaining steps (their
        results are discarded) and reset once, after the last.

        Returns (state after the reset, the pre-reset (global states, observations, topology
        statuses), the new pool index, reward (E, N): the arm rewards r_i of the live control
        steps i summed as sum_i (prod_{l<i} g_l) r_i, discount (E,): prod_i g_i over the live
        steps, with g_i = ``discount(state_i)`` (the per-control-step discount of the state the
        step starts from), the safety infos stacked over the ``repeat`` steps or None, and live
        (repeat, E): whether each step belonged to the episode, for ``safety_metrics``). With
        ``repeat`` 1 this is ``step`` with the step's ``arm_rewards`` and ``discount(s)``."""
        em = s.info["episode_metrics"]
        if repeat == 1:
            a, info = execute(act, s)
            disc = discount(s)
            nxt = self.venv.step(s, a)
            reward = nxt.info["arm_rewards"]
            live = jnp.ones((1,) + disc.shape, bool)
            info = None if info is None else jax.tree.map(lambda x: x[None], info)
        else:
            # one scan over the repeat, so the env step is compiled once; the first step is
            # always live (a fresh state still carries the finished episode's done flag)
            def inner(carry, i):
                cur, reward, disc = carry
                live = (i == 0) | (cur.done == 0)
                a, info = execute(act, cur)
                g = discount(cur)
                new = self.venv.step(cur, a)
                new = new.replace(info={**cur.info, **new.info})  # an env may drop the wrappers' keys
                keep = lambda x, old: jnp.where(jnp.reshape(live, live.shape + (1,) * (x.ndim - live.ndim)), x, old)
                reward = reward + jnp.where(live[:, None], disc[:, None] * new.info["arm_rewards"], 0.0)
                return (jax.tree.map(keep, new, cur), reward, jnp.where(live, disc * g, disc)), (info, live)

            e, n = act.shape[0], act.shape[1]
            init = (s, jnp.zeros((e, n), jnp.float32), jnp.ones((e,), jnp.float32))
            (nxt, reward, disc), (info, live) = jax.lax.scan(inner, init, jnp.arange(repeat))
        final = (nxt.info["global_state"], nxt.obs, nxt.pipeline_state.topo.status)
        if pool is None:
            return self.auto.reset_done(nxt, em), final, pool_index, reward, disc, info, live
        s2, pool_index = self.auto.reset_done(nxt, em, pool=pool, pool_index=pool_index)
        return s2, final, pool_index, reward, disc, info, live


def step_record(s2, reward: jax.Array, bad: jax.Array, sinfo=None, scheduler: bool = False, live=None) -> dict:
    """The step's contribution to the update's metrics: sums over the envs whose episode ended
    of their episode metrics (the keys of ``EPISODE_KEYS`` the env reports, entanglement events,
    the scheduler's with ``scheduler``), the number of episodes ended, the mean reward,
    ``nonfinite_steps`` (env steps with a non-finite reward or bootstrap: ``bad`` (E,)), and the
    safety layer's step metrics with ``sinfo`` (over the control steps where ``live`` is true,
    when given: those of a held action, ``EnvBatch.step_held``)."""
    ep_done = s2.info["episode_done"]
    em = s2.info["episode_metrics"]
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
