"""HAPPO and HATRPO (Kuba et al. 2022, "Trust Region Policy Optimisation in Multi-Agent
Reinforcement Learning"): heterogeneous-agent trust-region updates of per-agent actors.

Each arm i has its own actor parameters theta_i (stacked on a leading agent axis and applied
with ``jax.vmap``). Every update draws a random order i_1 .. i_N of the agents and updates them
one after another (a ``lax.scan`` over the order). The k-th agent's surrogate weights its
advantage by the M-factor

    M = prod_{l < k} pi_new^{i_l}(a^{i_l} | o^{i_l}) / pi_old^{i_l}(a^{i_l} | o^{i_l}),

the probability ratios, on each stored transition, of the agents already updated in this
iteration (a constant for the k-th agent: stop-gradient). The first agent of the order has M = 1.

- HAPPO: the k-th agent takes ``epochs`` passes of minibatch Adam steps on
  -mean(M min(r A, clip(r) A)) - ent_coef H, r = pi_theta_i / pi_old^i.
- HATRPO: the k-th agent takes one step of the KL-constrained problem
  max_theta mean(M r A) s.t. mean KL(pi_old^i || pi_theta_i) <= delta: the natural direction
  x = F^-1 g by ``cg_iters`` conjugate-gradient iterations on Fisher-vector products (the
  Hessian of the mean KL at theta_old, a jvp of its gradient, plus ``cg_damping``), scaled so that
  the quadratic model of the KL equals delta (``kl_threshold``), then a backtracking line search
  over ``ls_steps`` fractions ``ls_backtrack^j``: the first fraction whose exact KL is <= delta,
  whose surrogate improves, and whose improvement is at least ``ls_accept_ratio`` of the linear
  prediction is taken; if none is, the agent keeps theta_old.

The rollout, GAE, value normalisation and the critic (V(s, o_j) on arm j's own reward) are the
on-policy family's (``on_policy.make_train``); the two algorithms are its actor-update plug-ins
``HAPPO`` and ``HATRPO``, which differ only in the agent step (``happo_step``, ``trpo_step``). The
critic is trained by its own ``epochs`` passes of minibatch
Adam steps on the value loss. Each arm's advantage is its own critic's (the arms have individual
rewards), where HARL's shared-reward tasks use one joint advantage.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.losses import minibatch_epochs, policy_terms, value_loss
from tamarl_jax.algos.on_policy import ActorUpdate
from tamarl_jax.checks import ConfigError


def agent_params(tree, i):
    """Agent ``i``'s slice of a pytree stacked on a leading agent axis (``i`` may be traced)."""
    return jax.tree.map(lambda x: x[i], tree)


def set_agent_params(tree, i, sub):
    """``tree`` with agent ``i``'s slice replaced by ``sub``."""
    return jax.tree.map(lambda x, y: x.at[i].set(y), tree, sub)


def policy(actor: nets.Actor) -> Callable:
    """apply(stacked params, obs (..., N, O)) -> (mean (..., N, A), log_std (N, A)): each arm's
    own actor on its own observation."""
    return jax.vmap(actor.apply, in_axes=(0, -2), out_axes=(-2, 0))


def conjugate_gradient(mvp: Callable, b: jax.Array, iters: int, tol: float = 1e-10) -> jax.Array:
    """x ~ A^-1 b for a symmetric positive-definite A given by ``mvp(v) = A v``: ``iters``
    conjugate-gradient iterations from x = 0 (exact after dim(b) of them in exact arithmetic);
    iterations after the residual's squared norm falls below ``tol`` times b's leave x
    unchanged."""
    rr0 = b @ b

    def body(_, c):
        x, r, p, rr = c
        live = rr > tol * rr0
        ap = mvp(p)
        alpha = jnp.where(live, rr / jnp.maximum(p @ ap, 1e-30), 0.0)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = r @ r
        p = jnp.where(live, r + (rr_new / jnp.maximum(rr, 1e-30)) * p, p)
        return x, r, p, jnp.where(live, rr_new, rr)

    x0 = jnp.zeros_like(b)
    x, _, _, _ = jax.lax.fori_loop(0, iters, body, (x0, b, b, rr0))
    return x


def gaussian_kl(mean_old, log_std_old, mean, log_std) -> jax.Array:
    """KL(N(mean_old, std_old) || N(mean, std)) summed over the action axis (the KL of the
    tanh-squashed policies: tanh is a bijection)."""
    log_std_old = jnp.broadcast_to(log_std_old, mean_old.shape)
    log_std = jnp.broadcast_to(log_std, mean.shape)
    var_old, var = jnp.exp(2 * log_std_old), jnp.exp(2 * log_std)
    return jnp.sum(log_std - log_std_old + (var_old + jnp.square(mean_old - mean)) / (2 * var) - 0.5, axis=-1)


def trpo_step(cfg, actor: nets.Actor, p_old, obs, u, logp_old, adv, factor):
    """One HATRPO step of one agent (see the module docstring) on its transitions (obs (B, O),
    u (B, A), logp_old (B,), adv (B,), factor (B,)); returns (params, info). The line search
    evaluates all ``ls_steps`` fractions at once (``vmap``, static shapes) and takes the first
    that qualifies, which is the step a sequential search would stop at."""
    flat0, unravel = ravel_pytree(p_old)
    mean_old, log_std_old = jax.lax.stop_gradient(actor.apply(p_old, obs))
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)

    def surrogate(flat):
        mean, log_std = actor.apply(unravel(flat), obs)
        return jnp.mean(factor * jnp.exp(nets.squashed_log_prob(mean, log_std, u) - logp_old) * adv)

    def kl(flat):
        mean, log_std = actor.apply(unravel(flat), obs)
        return jnp.mean(gaussian_kl(mean_old, log_std_old, mean, log_std))

    l0, g = jax.value_and_grad(surrogate)(flat0)
    kl_grad = jax.grad(kl)
    fvp = lambda v: jax.jvp(kl_grad, (flat0,), (v,))[1] + cfg.cg_damping * v
    x = conjugate_gradient(fvp, g, cfg.cg_iters)
    shs = 0.5 * x @ fvp(x)
    full = x * jnp.sqrt(cfg.kl_threshold / jnp.maximum(shs, 1e-12))
    expected = g @ full
    fracs = cfg.ls_backtrack ** jnp.arange(cfg.ls_steps, dtype=flat0.dtype)

    def candidate(frac):
        f = flat0 + frac * full
        return surrogate(f) - l0, kl(f)

    improve, kls = jax.vmap(candidate)(fracs)
    ok = (kls <= cfg.kl_threshold) & (improve > 0) & (improve > cfg.ls_accept_ratio * expected * fracs)
    ok = ok & jnp.isfinite(improve) & jnp.isfinite(kls)
    j = jnp.argmax(ok)
    accepted = jnp.any(ok)
    flat = jnp.where(accepted, flat0 + fracs[j] * full, flat0)
    info = {"accepted": accepted.astype(jnp.float32), "kl": jnp.where(accepted, kls[j], 0.0),
            "surrogate_gain": jnp.where(accepted, improve[j], 0.0), "step_fraction": jnp.where(accepted, fracs[j], 0.0)}
    return unravel(flat), info


def happo_step(cfg, actor: nets.Actor, tx, p_i, o_opt, obs, u, logp_old, adv, factor, key, n_arms: int):
    """HAPPO's step of one agent: ``epochs`` passes of minibatch Adam steps on its M-weighted
    clipped surrogate minus ent_coef times its entropy, minibatches of minibatch_size / n_arms of
    its transitions; returns (params, optimiser state, info)."""
    mb_size = cfg.minibatch_size // n_arms

    def loss(p, mb):
        o, uu, lp, a, f = mb
        pg, ent, info = policy_terms(actor, p, o, uu, lp, a, cfg.clip_eps, f)
        return pg - cfg.ent_coef * ent, {k: info[k] for k in ("pg_loss", "entropy", "clip_frac")}

    p_i, o_opt, info = minibatch_epochs(loss, tx, p_i, o_opt, (obs, u, logp_old, adv, factor), key, cfg.epochs,
                                        mb_size)
    return p_i, o_opt, jax.tree.map(jnp.mean, info)


def sequential_actor_update(cfg, actor: nets.Actor, tx, actor_params, actor_opt, obs, u, logp_old, adv, order,
                            keys, agent_step=None):
    """The agents' updates in ``order`` (N,), each from the M-factor of those before it.

    obs (B, N, O), u (B, N, A), logp_old (B, N), adv (B, N) are the rollout's agent-transitions
    (B = T * E); ``keys`` (N, 2) the minibatch-shuffle key of each position of the order (HAPPO).
    ``agent_step(cfg, actor, tx, params_i, opt_i, obs_i, u_i, logp_i, adv_i, factor, key, n_arms)
    -> (params_i, opt_i, info)`` is the algorithm's step of one agent (``happo_step``; HATRPO's
    ``trpo_step`` has no optimiser state: ``actor_opt`` None). Returns (actor params, actor
    optimiser state, info with ``factor_mean`` (N,): the mean M-factor each position of the order
    was trained with, and per-agent metrics).
    """
    n = obs.shape[1]
    agent_step = happo_step if agent_step is None else agent_step

    def one(carry, k):
        params, opt, factor = carry
        i = order[k]
        p_i = agent_params(params, i)
        o_i, u_i, lp_i, a_i = obs[:, i], u[:, i], logp_old[:, i], adv[:, i]
        o_opt = None if opt is None else agent_params(opt, i)
        p_i, o_opt, info = agent_step(cfg, actor, tx, p_i, o_opt, o_i, u_i, lp_i, a_i, factor, keys[k], n)
        if opt is not None:
            opt = set_agent_params(opt, i, o_opt)
        mean, log_std = actor.apply(p_i, o_i)
        ratio = jnp.exp(nets.squashed_log_prob(mean, log_std, u_i) - lp_i)
        info = {**info, "factor_mean": jnp.mean(factor), "ratio_mean": jnp.mean(ratio)}
        factor = jax.lax.stop_gradient(factor * ratio)
        return (set_agent_params(params, i, p_i), opt, factor), info

    factor0 = jnp.ones(obs.shape[:1], obs.dtype)
    (actor_params, actor_opt, _), info = jax.lax.scan(one, (actor_params, actor_opt, factor0), jnp.arange(n))
    return actor_params, actor_opt, info


def hatrpo_step(cfg, actor: nets.Actor, tx, p_i, o_opt, obs, u, logp_old, adv, factor, key, n_arms: int):
    """HATRPO's step of one agent (``trpo_step``; no optimiser state)."""
    p_i, info = trpo_step(cfg, actor, p_i, obs, u, logp_old, adv, factor)
    return p_i, o_opt, info


def update(cfg, actor: nets.Actor, critic: nets.Critic, tx: optax.GradientTransformation, params: dict, opt_state,
           vn, batch, key: jax.Array, n_arms: int, agent_step: Callable = happo_step):
    """One HAPPO / HATRPO update on the flat ``batch`` (``on_policy.Batch``, B = T * E * N with
    the agent index fastest): the critic's value-loss epochs, then the agents' sequential update
    in a random order. ``opt_state`` = {"critic": ..., "actor": per-agent stacked (HAPPO only)}.
    Returns (params, opt_state, metrics averaged over steps and agents)."""
    k_critic, k_order, k_agents = jax.random.split(key, 3)
    c_loss = lambda p, mb: value_loss({"critic": p}, cfg, critic, vn, mb)
    c_params, c_opt, c_info = minibatch_epochs(c_loss, tx, params["critic"], opt_state["critic"], batch, k_critic,
                                               cfg.epochs, cfg.minibatch_size)
    per = lambda x: x.reshape((x.shape[0] // n_arms, n_arms) + x.shape[1:])
    order = jax.random.permutation(k_order, n_arms)
    a_params, a_opt, a_info = sequential_actor_update(
        cfg, actor, tx, params["actor"], opt_state.get("actor"), per(batch.obs), per(batch.u), per(batch.log_prob),
        per(batch.advantage), order, jax.random.split(k_agents, n_arms), agent_step)
    new_opt = {"critic": c_opt}
    if a_opt is not None:
        new_opt["actor"] = a_opt
    c_info, a_info = jax.tree.map(jnp.mean, c_info), jax.tree.map(jnp.mean, a_info)
    info = {**a_info, **{k: v for k, v in c_info.items() if k not in ("loss", "grad_norm")},
            "critic_loss": c_info["loss"], "critic_grad_norm": c_info["grad_norm"],
            "loss": c_info["loss"] + a_info.get("loss", 0.0)}
    return {**params, "actor": a_params, "critic": c_params}, new_opt, info


def _check(cfg, n_arms: int) -> None:
    if cfg.minibatch_size % n_arms:
        raise ConfigError(f"mappo.minibatch_size must be a multiple of n_arms = {n_arms} for {cfg.algo} "
                          f"(each arm's minibatch is minibatch_size / n_arms), got {cfg.minibatch_size}")


def _plugin(agent_step: Callable, actor_opt: bool) -> ActorUpdate:
    """The actor update of one actor per arm with ``agent_step`` (``actor_opt``: the agents keep
    Adam states, stacked on the agent axis)."""
    def init_params(actor, key, obs, n_arms):
        return jax.vmap(actor.init, in_axes=(0, None))(jax.random.split(key, n_arms), obs)

    def init_opt(tx, params):
        opt = {"critic": tx.init(params["critic"])}
        if actor_opt:
            opt["actor"] = jax.vmap(tx.init)(params["actor"])
        return opt

    def run(cfg, actor, critic, tx, params, opt_state, vn, batch, key, n_arms, aux_loss=None):
        return update(cfg, actor, critic, tx, params, opt_state, vn, batch, key, n_arms, agent_step)

    return ActorUpdate(policy=policy, init_params=init_params, init_opt=init_opt, update=run, check=_check,
                       takes_aux=False)


HAPPO = _plugin(happo_step, actor_opt=True)
HATRPO = _plugin(hatrpo_step, actor_opt=False)
