"""The off-policy families' constraint: a cost critic and the Lagrangian actor objective
(SAC-Lagrangian and DDPG-Lagrangian; Ha et al. 2020, "Learning to Walk in the Real World with
Minimal Human Effort"; OmniSafe's ``SACLag`` and ``DDPGLag``).

The cost, its budget and the multiplier are the on-policy family's (``algos.cost``: the same
``cost:`` section, ``step_costs``, ``episode_cost`` and ``update_multiplier``). What the
off-policy program adds:

- Q_c, an agent-specific centralised cost critic of the MADDPG form (``critics.CentralQ`` on
  the global state, the arm's observation and the joint action), trained by TD on the stored
  team cost: y_c = c + gamma_c (1 - terminal) Q_c'(s', a'), with a' the target actor's action
  (the deterministic families' target; a fresh sample for the stochastic ones) and Q_c' a
  Polyak-averaged target critic;
- the actor's objective (L_actor + lambda mean_j Q_c_j(s, o_j, a_1 .. a~_j .. a_N)) / (1 + lambda),
  with a~_j the current policy's action for arm j and the other arms' from the batch: the
  family's own actor loss plus the multiplier times the cost the new action is expected to
  bring, divided as OmniSafe does so that lambda does not scale the step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.algos import critics
from tamarl_jax.algos.actor_critic import with_own_action

COST_KEY = "cost_critic"


def networks(hidden) -> tuple:
    """(the cost critic, the same network at one joint action per arm)."""
    return critics.CentralQ(hidden), critics.CentralQ(hidden, per_arm=True)


def td_loss(critic, cp, target_cp, global_state, obs, action, cost, not_done, next_gs, next_obs, next_action,
            gamma: float):
    """Mean squared TD error of Q_c against c + gamma (1 - terminal) Q_c'(s', a'): cost (B,) the
    team cost of each transition, not_done (B,) 0 at a terminal transition."""
    q = lambda p, s, o, a: critic.apply(p, s, o, a)[..., 0]  # (B, N)
    y = cost[:, None] + gamma * not_done[:, None] * q(target_cp, next_gs, next_obs, next_action)
    qv = q(cp, global_state, obs, action)
    return jnp.mean(jnp.square(qv - jax.lax.stop_gradient(y)))


def penalty(critic_own, cp, global_state, obs, stored_action, own_action) -> jax.Array:
    """mean_j Q_c_j(s, o_j, a_1 .. a~_j .. a_N): each arm's new action in the batch's joint action."""
    return jnp.mean(critic_own.apply(cp, global_state, obs, with_own_action(own_action, stored_action))[..., 0])


def lagrangian(actor_loss: jax.Array, cost_penalty: jax.Array, lam: jax.Array) -> jax.Array:
    """(actor_loss + lambda cost_penalty) / (1 + lambda)."""
    return (actor_loss + lam * cost_penalty) / (1.0 + lam)
