"""Evaluation of trained policies on a fixed, seeded set of layouts: the deterministic policy
(the mean action tanh(mu)) and the stochastic one (actions sampled as in training)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.algos.rollout import held_step, make_executor
from tamarl_jax.envs import eval_layouts

EVAL_KEYS = ("completion_rate", "episode_entangled", "episode_entangle_events", "idle_rate", "episode_return",
             "episode_return_eval", "c1_violations", "c2_limited", "c3_violations", "nan")

# Terms of the full arm reward (eq. 26) and their sign in it; see envs/rewards.py.
ARM_TERMS = (("local", 1.0), ("process_bonus", 1.0), ("precision", 1.0), ("safety", 1.0), ("collab", 1.0), ("topo_local", -1.0))


def term_weights(env) -> dict:
    """Signed weight of each eq. 26 term in the full (evaluation) arm reward of ``env``."""
    w = env.cfg.reward
    return {k: sign * float(getattr(w, k)) for k, sign in ARM_TERMS}


SAFETY_SUMS = ("safety_moved", "safety_correction", "safety_agent_steps", "safety_qp_fallbacks", "safety_backup")


def _episode_parts(env, act, safety=None, schedule=None, hold: int = 1, action_filter=None):
    """(start(params, layout, key) -> carry, step(params, carry) -> (carry, pipeline states of
    the ``hold`` control steps)) of one evaluation episode, the pieces of ``_episode_fn``'s
    episode; the carry's second element is the metrics dict that the episode returns. A step is
    one decision of the policy: its proposal held for ``hold`` control steps and executed
    through the training rollout's own path (``rollout.held_step``, ``rollout.make_executor``:
    the safety layer acts at every control step, after ``action_filter`` (the trainer's, for a
    residual policy) where given)."""
    weights = term_weights(env)
    layer_on = safety is not None and safety.enabled
    if layer_on:
        execute = make_executor(env, safety, action_filter)
    else:
        execute = (lambda a, _: (a, None)) if action_filter is None else (lambda a, st: (action_filter(a, st), None))
    no_discount = lambda st: jnp.ones(st.done.shape, jnp.float32)

    def start(params, layout, key):
        s = env.reset_to(layout, key)
        if schedule is not None:
            s = schedule[0](s)
        final = {k: s.metrics[k] for k in EVAL_KEYS}
        final.update({f"reward_{k}": jnp.zeros((), jnp.float32) for k in weights})
        if layer_on:
            final.update({k: jnp.zeros((), jnp.float32) for k in SAFETY_SUMS})
        return s, final, jnp.zeros((), bool)

    def record(carry, x):
        """Fold one control step's state (and safety info) into the episode's metrics."""
        final, seen = carry
        s2, info = x
        first = (s2.done > 0) & ~seen
        new = {k: jnp.where(first, s2.metrics[k], final[k]) for k in EVAL_KEYS}
        new.update({f"reward_{k}": final[f"reward_{k}"] + jnp.where(seen, 0.0, w * s2.metrics[f"r_{k}"])
                    for k, w in weights.items()})
        if layer_on:
            live = jnp.where(seen, 0.0, 1.0)
            new["safety_moved"] = final["safety_moved"] + live * jnp.sum(info.moved.astype(jnp.float32))
            new["safety_correction"] = final["safety_correction"] + live * jnp.sum(info.correction)
            new["safety_agent_steps"] = final["safety_agent_steps"] + live * info.moved.shape[0]
            new["safety_qp_fallbacks"] = final["safety_qp_fallbacks"] + live * info.fallback.astype(jnp.float32)
            new["safety_backup"] = final["safety_backup"] + live * jnp.sum(info.backup.astype(jnp.float32))
        return (new, seen | (s2.done > 0)), None

    def step(params, carry):
        s, final, seen = carry
        if schedule is not None:
            s = schedule[1](params, s)
        s2, _, _, info, _, trace = held_step(env.step, s, act(params, s), hold, execute, no_discount, freeze=False)
        (final, seen), _ = jax.lax.scan(record, (final, seen), (trace, info))
        return (s2, final, seen), trace.pipeline_state

    return start, step


def _episode_fn(env, act, layouts, keys, safety=None, schedule=None, hold: int = 1, action_filter=None):
    """episode(params, layout, key) -> (final metrics, stacked pipeline states) with actions
    ``act(params, brax_state)`` taken at every ``hold``-th control step and held in between (a
    policy trained with ``action_repeat`` = hold; the held proposal goes through the safety
    layer at every step, as in training), after ``schedule`` (``(init(state) -> state,
    decide(params, state) -> state)``, the learned scheduler; None: the environment's own rule)
    has assigned processes at each decision point, passed through the safety layer of
    ``safety`` (a ``SafetyConfig``; None or mode "off": no layer); see ``make_evaluator``. With
    a layer the metrics add ``safety_moved`` (arm-steps moved by more than epsilon, or that
    would have been in monitor mode), ``safety_correction`` (sum of the per-arm correction
    norms) and ``safety_agent_steps`` (arm-steps) and ``safety_qp_fallbacks`` (steps whose QP
    failed and the one-constraint projection stood in) and ``safety_backup`` (arm-steps under the
    backup action), each summed up to the step where the episode ended. ``action_filter``: the
    trainer's (a residual policy's), applied at every control step before the layer."""
    start, step = _episode_parts(env, act, safety, schedule, hold, action_filter)

    def episode(params, layout, key):
        carry, traj = jax.lax.scan(lambda c, _: step(params, c), start(params, layout, key), None,
                                   _decisions(env, hold))
        return carry[1], _control_steps(traj, env.max_episode_steps)

    return episode


def _decisions(env, hold: int) -> int:
    """Decisions of an episode: its control steps in groups of ``hold`` (the last one complete)."""
    return -(-env.max_episode_steps // hold)


def _control_steps(traj, n: int):
    """Pipeline states stacked (decisions, hold, ...) as the first ``n`` control steps (n, ...)."""
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:n], traj)


def _policy(trainer):
    """act((params, stochastic), brax_state): the mean action tanh(mu), or where ``stochastic``
    an action sampled with a key of the episode's reset key and the step index."""
    def act(pf, s):
        params, stochastic = pf
        key = jax.random.fold_in(s.pipeline_state.key, s.pipeline_state.t)
        return trainer.act(params, s.obs, key, deterministic=~stochastic)

    return act


def _schedule(trainer):
    """The learned scheduler's (init, decide((params, stochastic), state)) for ``_episode_fn``,
    or None: the most likely assignment, or where ``stochastic`` one drawn with a key of the
    episode's reset key and the step index (another stream than the arms')."""
    if trainer.schedule is None:
        return None

    def decide(pf, s):
        params, stochastic = pf
        key = jax.random.fold_in(jax.random.fold_in(s.pipeline_state.key, s.pipeline_state.t), 7)
        return trainer.schedule(params, s, key, deterministic=~stochastic)

    return trainer.schedule_init, decide


def make_evaluator(trainer, n_episodes: int, seed: int):
    """jitted f(params batched over seeds) -> (deterministic metrics {key: (S, n_episodes)},
    stochastic metrics of the same form, stacked pipeline states (T, ...) of seed 0's
    deterministic policy on layout 0, for rollout videos). Each episode runs from
    ``env.reset_to(layout_i)`` for ``max_episode_steps`` steps, with the mean action tanh(mu)
    (deterministic) or an action sampled from the policy (stochastic), at every step or, for a
    policy trained with ``action_repeat`` k, at every k-th step and held in between; its
    metrics are those of the step where ``done`` first became 1, plus ``reward_<term>``: each
    eq. 26 term's signed, weighted contribution to ``episode_return_eval`` (mean over arms,
    summed over the episode's steps; the contributions add up to it). The S x 2 n episodes
    (both policies) step together as one batch in one scan over time, so the environment step
    is compiled once and the video's episode is a slice of the batch, not a second program."""
    env = trainer.env
    layouts = eval_layouts(env, n_episodes, seed)
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), n_episodes)
    start, step = _episode_parts(env, _policy(trainer), trainer.config.safety.for_evaluation(),
                                 _schedule(trainer), trainer.hold, trainer.action_filter)

    # the two policies as 2 n episodes of one vmap (flag per episode)
    layouts2 = jax.tree.map(lambda x: jnp.concatenate([x, x]), layouts)
    keys2 = jnp.concatenate([keys, keys])
    flags = jnp.arange(2 * n_episodes) >= n_episodes

    def evaluate(params_b):
        carry = jax.vmap(lambda p: jax.vmap(lambda l, k, f: start((p, f), l, k))(layouts2, keys2, flags))(params_b)
        batched = jax.vmap(lambda p, c: jax.vmap(lambda f, ci: step((p, f), ci))(flags, c))

        def tick(c, _):
            c2, ps = batched(params_b, c)
            return c2, jax.tree.map(lambda x: x[0, 0], ps)  # seed 0, layout 0, deterministic

        carry, traj = jax.lax.scan(tick, carry, None, _decisions(env, trainer.hold))
        traj = _control_steps(traj, env.max_episode_steps)
        both = carry[1]
        det = jax.tree.map(lambda x: x[:, :n_episodes], both)
        sto = jax.tree.map(lambda x: x[:, n_episodes:], both)
        return det, sto, traj

    return jax.jit(evaluate)


def evaluate_scripted(env, policy, n_episodes: int, seed: int, safety=None) -> dict:
    """Metrics {key: (1, n_episodes)} of a scripted ``policy`` (EnvState -> actions) on the same
    evaluation layouts and keys as ``make_evaluator``, its actions passed through the safety
    layer of ``safety`` (a ``SafetyConfig``, or None): the row for ``summarize``."""
    layouts = eval_layouts(env, n_episodes, seed)
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), n_episodes)
    episode = _episode_fn(env, lambda _, s: policy(s.pipeline_state), layouts, keys, safety)
    run = jax.jit(lambda: jax.vmap(lambda l, k: episode(None, l, k)[0])(layouts, keys))
    return jax.tree.map(lambda x: x[None], jax.device_get(run()))


def summarize(per_seed: dict) -> dict:
    """Per-seed evaluation metrics (lists over seeds; docs/metrics.md): entanglement_rate (% episodes with an
    entanglement event), completion_rate / idle_rate (%), eval_reward (mean episode_return_eval),
    constraint violation counts per episode, nan_rate (% episodes); with the safety layer
    intervention_rate (% of arm-steps moved by more than epsilon, mean over episodes),
    safety_correction (mean correction norm per arm-step, action units) and backup_rate (% of
    arm-steps under the backup action)."""
    m = {k: np.asarray(v, np.float64) for k, v in per_seed.items()}
    out = {
        "entanglement_rate": 100 * m["episode_entangled"].mean(1),
        "entangle_events": m["episode_entangle_events"].mean(1),
        "completion_rate": 100 * m["completion_rate"].mean(1),
        "idle_rate": 100 * m["idle_rate"].mean(1),
        "eval_reward": m["episode_return_eval"].mean(1),
        "train_reward": m["episode_return"].mean(1),
        "c1_violations": m["c1_violations"].mean(1),
        "c2_limited": m["c2_limited"].mean(1),
        "c3_violations": m["c3_violations"].mean(1),
        "nan_rate": 100 * m["nan"].mean(1),
    }
    out.update({k: m[k].mean(1) for k in m if k.startswith("reward_")})
    if "safety_moved" in m:
        steps = np.maximum(m["safety_agent_steps"], 1)
        out["intervention_rate"] = 100 * (m["safety_moved"] / steps).mean(1)
        out["safety_correction"] = (m["safety_correction"] / steps).mean(1)
        out["safety_qp_fallbacks"] = m["safety_qp_fallbacks"].mean(1)
        out["backup_rate"] = 100 * (m["safety_backup"] / steps).mean(1)
    return {k: [float(x) for x in v] for k, v in out.items()}


def unstack(traj, every: int = 1) -> list:
    """List of unbatched states from a time-stacked pytree (every ``every``-th step)."""
    n = jax.tree.leaves(traj)[0].shape[0]
    host = jax.device_get(traj)
    return [jax.tree.map(lambda x: x[i], host) for i in range(0, n, every)]
