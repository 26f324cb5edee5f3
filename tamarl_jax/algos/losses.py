"""The PPO family's losses, shared by MAPPO, HAPPO, HATRPO and the learned scheduler: the clipped
surrogate, the clipped value loss, the risk head's cross-entropy, and the minibatch epochs that
minimise them.

Notation: r = pi_theta(a | o) / pi_old(a | o), the probability ratio of a stored action; A its
advantage; M HAPPO's factor (the ratios of the agents updated before, 1 for PPO).
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
import optax

from tamarl_jax.algos import networks as nets


def weighted_mean(x: jax.Array, weight: Optional[jax.Array] = None) -> jax.Array:
    """mean(x), or sum(weight x) / sum(weight) (0 where every weight is 0)."""
    if weight is None:
        return jnp.mean(x)
    w = jnp.asarray(weight, x.dtype)
    return jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1e-8)


def clipped_surrogate(ratio: jax.Array, adv: jax.Array, clip_eps: float, factor=1.0,
                      weight: Optional[jax.Array] = None, dual_clip: float = 0.0) -> jax.Array:
    """PPO's clipped objective to minimise, -mean(M min(r A, clip(r, 1 - eps, 1 + eps) A)),
    with the advantages A normalised over the minibatch. With ``weight`` (0/1 of the shape of
    ``ratio``) the means and the advantage moments run over the entries of weight 1 only (the
    scheduler's decision steps). With ``dual_clip`` c > 1 (dual-clip PPO, Ye et al. 2020), the
    objective of a negative advantage is also bounded below by c A."""
    mu = weighted_mean(adv, weight)
    sd = jnp.sqrt(weighted_mean(jnp.square(adv - mu), weight))
    adv = (adv - mu) / (sd + 1e-8)
    obj = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv)
    if dual_clip > 0:
        obj = jnp.where(adv < 0, jnp.maximum(obj, dual_clip * adv), obj)
    return -weighted_mean(factor * obj, weight)


def clipped_value_error(v: jax.Array, v_old: jax.Array, target: jax.Array, clip: float) -> jax.Array:
    """Per-entry squared error of the value update, max((v - y)^2, (v_old + clip(v - v_old, -c, c)
    - y)^2) (PPO's value clip around the rollout's prediction v_old); (v - y)^2 where c is 0."""
    err = jnp.square(v - target)
    if clip > 0:
        v_clipped = v_old + jnp.clip(v - v_old, -clip, clip)
        err = jnp.maximum(err, jnp.square(v_clipped - target))
    return err


def risk_head_loss(logits: jax.Array, status: jax.Array) -> jax.Array:
    """Mean cross-entropy [nats] of the risk head's logits (B, 3) against the observed topology
    status (B,) of the next state."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.mean(jnp.take_along_axis(logp, status[:, None].astype(jnp.int32), axis=-1))


def value_loss(params: dict, cfg, critic: nets.Critic, vn, mb) -> tuple[jax.Array, dict]:
    """vf_coef times the clipped value loss (in the units of the ``ValueNorm`` ``vn``), plus
    risk_head_coef times the risk head's cross-entropy where the critic has one; (loss, its
    parts). ``mb`` holds global_state, obs, value_raw, target and next_status."""
    out = critic.apply(params["critic"], mb.global_state, mb.obs)
    v, logits = out if isinstance(out, tuple) else (out, None)
    v_loss = 0.5 * weighted_mean(clipped_value_error(v, mb.value_raw, vn.normalize(mb.target), cfg.value_clip))
    total = cfg.vf_coef * v_loss
    risk = jnp.zeros(())
    if logits is not None:
        risk = risk_head_loss(logits, mb.next_status)
        total = total + cfg.risk_head_coef * risk
    return total, {"value_loss": v_loss, "risk_head_loss": risk}


def intervention_regulariser(mean: jax.Array, a_exec: jax.Array, moved: jax.Array) -> jax.Array:
    """The intervention regulariser (paper Section 4.4.1), mean over agent-transitions of
    m ||tanh(mu) - a_exec||^2: the squared distance of the policy's mean action to the action
    the safety layer executed, weighted by m, the share of the transition's control steps the
    layer moved it (0 where it let the proposal through). mean, a_exec (B, A); moved (B,)."""
    return jnp.mean(moved * jnp.sum(jnp.square(jnp.tanh(mean) - a_exec), axis=-1))


def policy_terms(actor: nets.Actor, actor_params, obs, u, log_prob_old, adv, clip_eps: float, factor=1.0,
                 dual_clip: float = 0.0):
    """(clipped surrogate, mean entropy of the squashed policy at the stored actions, info) of
    the actor ``actor_params`` on stored pre-squash actions ``u``; info: pg_loss, entropy,
    approx_kl (the k3 estimate of KL(old || new)) and clip_frac (the share of ratios outside the
    clip range). With ``dual_clip`` c > 1 the surrogate is dual-clip PPO's, and the ratio is
    computed as min(r, c): past c both the clipped and the dual-clipped objective are flat in r,
    so the cap changes neither loss nor gradient, and keeps exp(log r) finite for stored actions
    the behaviour policy was unlikely to take (the executed actions of ``learn_from``); info adds
    ratio_capped, the share of ratios past c."""
    mean, log_std = actor.apply(actor_params, obs)
    logp = nets.squashed_log_prob(mean, log_std, u)
    log_ratio = logp - log_prob_old
    capped = {}
    if dual_clip > 0:
        over = log_ratio > jnp.log(dual_clip)
        log_ratio = jnp.minimum(log_ratio, jnp.log(dual_clip))
        capped = {"ratio_capped": jnp.mean(over.astype(jnp.float32))}
    ratio = jnp.exp(log_ratio)
    pg = clipped_surrogate(ratio, adv, clip_eps, factor, dual_clip=dual_clip)
    ent = jnp.mean(nets.squashed_entropy(mean, log_std, u))
    info = {"pg_loss": pg, "entropy": ent, "approx_kl": jnp.mean((ratio - 1) - log_ratio),
            "clip_frac": jnp.mean((jnp.abs(ratio - 1) > clip_eps).astype(jnp.float32)), **capped}
    return pg, ent, info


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
