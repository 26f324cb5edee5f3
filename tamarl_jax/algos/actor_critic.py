"""What an off-policy family module provides (``Losses``) and the helpers the families share:
the batch they see (``Sample``), fresh actions of the current policy, the joint action with an
arm's own action swapped in, and Polyak averaging. ``algos.off_policy`` runs every family through
the same collect-insert-sample-update program.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.algos.networks import squashed_log_prob


@struct.dataclass
class Sample:
    """A batch of B joint transitions as the losses see it (inputs normalised, rewards scaled):
    obs / next_obs (B, N, O), global_state / next_global_state (B, G), action (B, N, A),
    reward (B, N), discount (B,) = gamma_t (1 - terminal)."""

    obs: jax.Array
    global_state: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    next_global_state: jax.Array
    discount: jax.Array


@dataclasses.dataclass(frozen=True)
class Losses:
    """What an algorithm module provides.

    actor / critic: flax modules; ``actor.apply(p, obs (..., O))`` returns the pre-squash mean
    (deterministic actors: the action is its tanh) or (mean, log_std) (``stochastic``).
    critic_init(key, global_state (1, G), obs (1, N, O), action (1, N, A)) -> critic params.
    critic_loss(critic_params, params, target, sample, key) -> (loss, info) and
    actor_loss(actor_params, params, sample, key) -> (loss, info), with ``params`` the current
    parameters (read, not differentiated), ``target`` the target networks' ({"actor", "critic"})
    and info a dict of scalars (at least ``q_mean``; the stochastic actors' actor_loss also
    ``log_prob``, the mean log-probability of its fresh actions, for the temperature).
    """

    actor: Any
    critic: Any
    stochastic: bool
    critic_init: Callable
    critic_loss: Callable
    actor_loss: Callable


def policy_sample(actor, stochastic: bool, params, obs, key):
    """(actions tanh(u) (..., N, A), log pi (..., N) or None) of fresh actions of the current
    policy for the losses: tanh-Gaussian samples, reparameterised, for a stochastic actor; the
    deterministic action (no noise) otherwise."""
    if not stochastic:
        return jnp.tanh(actor.apply(params, obs)), None
    mean, log_std = actor.apply(params, obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return jnp.tanh(u), squashed_log_prob(mean, log_std, u)


def with_own_action(own: jax.Array, stored: jax.Array) -> jax.Array:
    """(..., N, N, A): for every arm j (axis -3) the joint action with arm j's replaced by
    ``own[..., j, :]`` and the others' kept from ``stored`` (..., N, A): the joint actions at
    which arm j's centralised critic is evaluated in its own policy gradient (MADDPG; the
    critics' ``per_arm`` form evaluates arm j's critic at row j only)."""
    n = own.shape[-2]
    eye = jnp.eye(n, dtype=bool)[:, :, None]
    return jnp.where(eye, own[..., None, :, :], stored[..., None, :, :])


def polyak(target, online, tau: float):
    """(1 - tau) target + tau online, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
