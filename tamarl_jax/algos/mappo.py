"""MAPPO and TA-MAPPO's actor update (Yu et al. 2022, "The Surprising Effectiveness of PPO in
Cooperative Multi-Agent Games"): one actor shared by all arms and the critic, trained together
by ``epochs`` shuffled passes of clipped-PPO minibatch steps over all T * E * N
agent-transitions of the rollout. The rollout, GAE and the rest of the program are the on-policy
family's (``algos.on_policy``).

Loss per minibatch: the clipped surrogate + the clipped value loss (normalised units, plus the
risk head's cross-entropy where the critic has one) - ent_coef times the entropy of the executed,
squashed action + intervention_coef times the intervention regulariser (+ the auxiliary hook's
loss, which carries the warm start's DAPG term).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.losses import intervention_regulariser, minibatch_epochs, policy_terms, value_loss
from tamarl_jax.algos.on_policy import ActorUpdate, Batch, MAPPOConfig, trainable
from tamarl_jax.algos.value_norm import ValueNorm


def ppo_loss(params: dict, cfg: MAPPOConfig, actor: nets.Actor, critic: nets.Critic, vn: ValueNorm,
             mb: Batch, aux_loss=None) -> tuple[jax.Array, dict]:
    """Clipped PPO objective + clipped value loss (normalised units) - entropy bonus (+ aux)."""
    pg, ent, info = policy_terms(actor, params["actor"], mb.obs, mb.u, mb.log_prob, mb.advantage, cfg.clip_eps,
                                 dual_clip=cfg.dual_clip)
    v_total, v_info = value_loss(params, cfg, critic, vn, mb)
    total = pg + v_total - cfg.ent_coef * ent
    reg = jnp.zeros(())
    if cfg.intervention_coef > 0:
        reg = intervention_regulariser(actor.apply(params["actor"], mb.obs)[0], mb.a_exec, mb.moved)
        total = total + cfg.intervention_coef * reg
    aux = jnp.zeros(())
    if aux_loss is not None:
        aux = aux_loss(params, mb)
        total = total + aux
    if cfg.intervention_coef > 0:
        info = {**info, "intervention_loss": reg}
    return total, {**info, **v_info, "aux_loss": aux}


def ppo_update(cfg: MAPPOConfig, actor: nets.Actor, critic: nets.Critic, tx: optax.GradientTransformation,
               params: dict, opt_state, vn: ValueNorm, batch: Batch, key: jax.Array, n_arms: int = 1, aux_loss=None):
    """``epochs`` shuffled passes of minibatch Adam steps on ``batch``; returns (params,
    opt_state, metrics averaged over all minibatch steps). ``vn`` must already include the
    batch's targets."""
    loss = lambda p, mb: ppo_loss(p, cfg, actor, critic, vn, mb, aux_loss)
    new, opt_state, info = minibatch_epochs(loss, tx, trainable(params), opt_state, batch, key, cfg.epochs,
                                            cfg.minibatch_size)
    return {**params, **new}, opt_state, jax.tree.map(jnp.mean, info)


# the shared actor: one parameter set applied to every arm's observation
PPO = ActorUpdate(policy=lambda actor: actor.apply, init_params=lambda actor, key, obs, n_arms: actor.init(key, obs),
                  init_opt=lambda tx, params: tx.init(params), update=ppo_update, regularises=True)
