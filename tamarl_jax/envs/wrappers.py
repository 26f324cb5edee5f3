"""Wrappers: auto-reset with a fresh layout, batching over environments, and a per-agent view.

``AutoResetWrapper`` differs from brax's training wrapper of the same name on purpose: brax
restores the first state of the episode, which would replay one layout forever; this one draws
a new layout from the key carried in the state. The finished episode's metrics are kept in
``info["episode_metrics"]`` (updated on the step where ``done`` is 1) so they can be logged. Like
brax's, it wraps a single or a batched environment (``AutoResetWrapper(VmapWrapper(env))``); the
fresh episodes are only computed on the steps where some environment of the batch is done
(``lax.cond``; under a further ``vmap``, e.g. over seeds, the condition is batched and both
branches run, with the same results). With a reset pool (``reset_pool`` / ``reset_done(...,
pool=)``) no reset is computed in the step at all: done environments take the next of P
precomputed fresh states, which the caller draws once per rollout (the training driver does);
this is what saves the reset under the seed ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from tamarl_jax.envs.brax_base import State, Wrapper


class AutoResetWrapper(Wrapper):
    """Resets an environment (single, or batched by :class:`VmapWrapper`) whose step returned
    ``done`` = 1 on a freshly sampled layout."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["episode_metrics"] = dict(state.metrics)
        state.info["episode_done"] = jnp.zeros_like(state.done)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        episode_metrics = state.info["episode_metrics"]
        state = self.env.step(state, action)
        return self.reset_done(state, episode_metrics)

    def step_scheduled(self, state: State, action: jax.Array, scheduler_action: jax.Array) -> State:
        episode_metrics = state.info["episode_metrics"]
        state = self.env.step_scheduled(state, action, scheduler_action)
        return self.reset_done(state, episode_metrics)

    def reset_pool(self, rng: jax.Array, size: int) -> State:
        """``size`` fresh episodes of the inner env, stacked on a new leading axis. ``rng`` is a
        reset key of the inner env: (2,) for a single env, (B, 2) for a batch (each environment's
        key split into ``size``)."""
        if jnp.ndim(rng) == 1:
            keys = jax.random.split(rng, size)
        else:
            keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, size))(rng), 0, 1)
        return jax.vmap(self.env.reset)(keys)

    def reset_done(self, state: State, episode_metrics: dict, pool: State | None = None,
                   pool_index: jax.Array | None = None):
        """Apply the reset to a state just returned by the inner env's step: where ``done`` is 1
        the state, observation and info become a fresh episode's (new layout), the transition's
        rewards and done flags are kept, and ``episode_metrics`` (the previous step's
        ``info["episode_metrics"]``) is replaced by the finished episode's metrics. Lets a
        learner read the pre-reset state (e.g. for truncation bootstrapping) before resetting.

        With ``pool`` (``reset_pool``: leading axis P, then the batch) and ``pool_index`` (the
        batch's count of pool entries used so far) the fresh episode of each done environment is
        pool entry ``pool_index % P`` and nothing is reset here; returns (state, new pool_index).
        An index past P - 1 reuses an entry (a layout replayed): count it with ``pool_index``."""
        done = state.done > 0
        keys = _batched(jax.random.split, done.ndim)(state.pipeline_state.key)
        key, sub = keys[..., 0, :], keys[..., 1, :]
        if pool is not None:
            names = [k for k in pool.info if k in state.info and k not in _TRANSITION]
            size = pool.done.shape[0]
            slot = pool_index % size
            take = lambda x: jnp.take_along_axis(x, jnp.reshape(slot, (1,) + slot.shape + (1,) * (x.ndim - 1 - slot.ndim)), 0)[0]
            fs = jax.tree.map(take, pool)
            obs, ps, fresh_info = fs.obs, fs.pipeline_state, {k: fs.info[k] for k in names}
        else:
            names = [k for k in jax.eval_shape(self.env.reset, sub).info if k in state.info and k not in _TRANSITION]

            def fresh(_):
                s = self.env.reset(sub)
                return s.obs, s.pipeline_state, {k: s.info[k] for k in names}

            def kept(_):
                return state.obs, state.pipeline_state, {k: state.info[k] for k in names}

            obs, ps, fresh_info = jax.lax.cond(jnp.any(done), fresh, kept, None)
        ps = ps.replace(key=_batched(lambda k: jax.random.fold_in(k, 1), done.ndim)(key))
        pick = lambda a, b: jnp.where(jnp.reshape(done, done.shape + (1,) * (a.ndim - done.ndim)), a, b)
        info = {k: pick(fresh_info[k], v) if k in fresh_info else v for k, v in state.info.items()}
        info["episode_metrics"] = {k: jnp.where(done, state.metrics[k], episode_metrics[k]) for k in state.metrics}
        info["episode_done"] = done.astype(state.done.dtype)
        ps = jax.tree.map(pick, ps, state.pipeline_state.replace(key=key))
        out = state.replace(pipeline_state=ps, obs=pick(obs, state.obs), metrics=state.metrics, info=info)
        return out if pool is None else (out, pool_index + done.astype(pool_index.dtype))


def _batched(fn, ndim: int):
    """``fn`` vmapped over ``ndim`` leading axes."""
    for _ in range(ndim):
        fn = jax.vmap(fn)
    return fn


# info entries that describe the transition just taken: kept through a reset
_TRANSITION = ("arm_rewards", "arm_rewards_eval", "scheduler_reward", "agent_done", "truncated", "episode_metrics",
               "episode_done")


class VmapWrapper(Wrapper):
    """Batches reset over a (B, 2) key array and step over leading-axis-B states and actions."""

    def reset(self, rng: jax.Array) -> State:
        return jax.vmap(self.env.reset)(rng)

    def step(self, state: State, action: jax.Array) -> State:
        return jax.vmap(self.env.step)(state, action)

    def step_scheduled(self, state: State, action: jax.Array, scheduler_action: jax.Array) -> State:
        return jax.vmap(self.env.step_scheduled)(state, action, scheduler_action)


def agent_names(n_arms: int) -> list[str]:
    return [f"arm_{j}" for j in range(n_arms)]


def multi_agent_view(state: State) -> tuple[dict, dict, dict]:
    """(observations, rewards, dones) keyed by agent name, JaxMARL style; dones has "__all__"."""
    n = state.obs.shape[-2]
    names = agent_names(n)
    obs = {a: state.obs[..., j, :] for j, a in enumerate(names)}
    rew = {a: state.info["arm_rewards"][..., j] for j, a in enumerate(names)}
    dones = {a: state.info["agent_done"][..., j] for j, a in enumerate(names)}
    dones["__all__"] = state.done > 0
    return obs, rew, dones
