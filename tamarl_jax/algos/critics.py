"""Networks of the off-policy algorithms: actors (deterministic tanh, tanh-Gaussian) and
critics (centralised Q, its twin / quantile ensembles, the attention critic, the factored critic
with a monotonic mixer).

Shapes: N arms, O local observation (it carries the arm one-hot, so one parameter set serves all
arms), G global state, A action per arm. Actions are in (-1, 1)^A. Every critic sees the joint
action of all arms; Q values are in the reward's units (return of one arm, or of the team for the
factored critic).
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.algos.layers import dense


class MLP(nn.Module):
    """x (..., D) -> (..., out): relu hidden layers, a linear output layer of scale ``out_scale``."""

    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.relu(dense(h)(x))
        return dense(self.out, self.out_scale)(x)


class DeterministicActor(nn.Module):
    """obs (..., O) -> the pre-squash action z (..., A); the deterministic policy is
    mu(o) = tanh(z), in (-1, 1)^A (exploration noise is added to z)."""

    action_size: int
    hidden: Sequence[int] = (128, 128)

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, self.action_size, 0.01)(obs)


class GaussianActor(nn.Module):
    """obs (..., O) -> (mean (..., A), log_std (..., A)) of the pre-squash Gaussian of a
    tanh-Gaussian policy. log_std = lo + (hi - lo) (tanh(z) + 1) / 2 lies smoothly in (lo, hi)
    (SAC's bounded parameterisation), log standard deviation in units of the pre-squash action."""

    action_size: int
    hidden: Sequence[int] = (128, 128)
    log_std_min: float = -5.0
    log_std_max: float = 1.0

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 2 * self.action_size, 0.01)(obs)
        mean, z = jnp.split(out, 2, axis=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (jnp.tanh(z) + 1.0)
        return mean, log_std


def broadcast_inputs(global_state, obs, actions):
    """The three critic inputs broadcast to one batch shape: global state (..., G),
    observations (..., N, O), joint action (..., N, A) with broadcastable leading axes (e.g. one
    state for several candidate joint actions)."""
    lead = jnp.broadcast_shapes(global_state.shape[:-1], obs.shape[:-2], actions.shape[:-2])
    return (jnp.broadcast_to(global_state, lead + global_state.shape[-1:]),
            jnp.broadcast_to(obs, lead + obs.shape[-2:]), jnp.broadcast_to(actions, lead + actions.shape[-2:]))


def per_agent_inputs(global_state, obs, actions, per_arm: bool = False):
    """[s, o_j, a_1 .. a_N] for every arm j: (..., N, G + O + N A) from global state (..., G),
    observations (..., N, O) and the joint action (..., N, A) (leading axes broadcast), or with
    ``per_arm`` one joint action per arm j, actions (..., N_j, N, A)."""
    n = obs.shape[-2]
    if per_arm:
        flat = actions.reshape(actions.shape[:-2] + (-1,))  # (..., N_j, N A)
        lead = jnp.broadcast_shapes(global_state.shape[:-1], obs.shape[:-2], flat.shape[:-2])
        gs = jnp.broadcast_to(global_state[..., None, :], lead + (n, global_state.shape[-1]))
        return jnp.concatenate([gs, jnp.broadcast_to(obs, lead + obs.shape[-2:]),
                                jnp.broadcast_to(flat, lead + flat.shape[-2:])], axis=-1)
    global_state, obs, actions = broadcast_inputs(global_state, obs, actions)
    flat = actions.reshape(actions.shape[:-2] + (-1,))
    rep = lambda x: jnp.broadcast_to(x[..., None, :], x.shape[:-1] + (n, x.shape[-1]))
    return jnp.concatenate([rep(global_state), obs, rep(flat)], axis=-1)


class CentralQ(nn.Module):
    """The agent-specific centralised critic Q_j(s, o_j, a_1..a_N) of every arm j: (global state
    (..., G), observations (..., N, O), joint action (..., N, A)) -> (..., N, outputs), with
    ``outputs`` 1 (a Q value) or the number of quantiles. ``per_arm``: the same network (same
    parameters) evaluated at one joint action per arm, actions (..., N_j, N, A) (row j is the
    joint action arm j's critic sees: ``off_policy.with_own_action``)."""

    hidden: Sequence[int] = (256, 256)
    outputs: int = 1
    per_arm: bool = False

    @nn.compact
    def __call__(self, global_state, obs, actions):
        return MLP(self.hidden, self.outputs)(per_agent_inputs(global_state, obs, actions, self.per_arm))


class AttentionQ(nn.Module):
    """MAAC's attention critic (Iqbal & Sha 2019) for continuous actions: arm i's Q_i from its
    own encoding e_i = g([o_i, a_i, s]) and x_i, ``heads`` attention heads over the other arms'
    encodings e_j = f([o_j, a_j]), j != i: per head, query W_q e_i, keys W_k e_j, values
    relu(W_v e_j), softmax weights over j != i of (W_q e_i . W_k e_j) / sqrt(d_head).
    Q_i = MLP([e_i, x_i]). The other arms enter only through the weighted sum, so Q_i is
    invariant to their order. Same call signature and output as ``CentralQ`` (outputs 1)."""

    embed: int = 128
    heads: int = 4
    hidden: Sequence[int] = (128,)
    per_arm: bool = False

    @nn.compact
    def __call__(self, global_state, obs, actions):
        core = _Attention(self.embed, self.heads, tuple(self.hidden), name="core")
        if self.per_arm:  # one joint action per arm (..., N_i, N, A): every arm's Q at each, the own row kept
            q = core(global_state[..., None, :], obs[..., None, :, :], actions)  # (..., N_i, N, 1)
            return jnp.diagonal(q, axis1=-3, axis2=-2).swapaxes(-1, -2)
        return core(global_state, obs, actions)


class _Attention(nn.Module):
    """The computation of ``AttentionQ`` at one joint action."""

    embed: int
    heads: int
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, global_state, obs, actions):
        global_state, obs, actions = broadcast_inputs(global_state, obs, actions)
        n = obs.shape[-2]
        if self.embed % self.heads:
            raise ValueError(f"AttentionQ.embed ({self.embed}) must be a multiple of heads ({self.heads})")
        d = self.embed // self.heads
        rep = jnp.broadcast_to(global_state[..., None, :], global_state.shape[:-1] + (n, global_state.shape[-1]))
        own = nn.relu(dense(self.embed)(jnp.concatenate([obs, actions, rep], axis=-1)))  # (..., N, E)
        enc = nn.relu(dense(self.embed)(jnp.concatenate([obs, actions], axis=-1)))  # (..., N, E)
        split = lambda x: x.reshape(x.shape[:-1] + (self.heads, d))
        q = split(nn.Dense(self.embed, use_bias=False)(own))  # (..., N, H, d)
        k = split(nn.Dense(self.embed, use_bias=False)(enc))
        v = split(nn.relu(nn.Dense(self.embed)(enc)))
        logits = jnp.einsum("...ihd,...jhd->...hij", q, k) / np.sqrt(d)  # (..., H, N_i, N_j)
        logits = jnp.where(jnp.eye(n, dtype=bool), -jnp.inf, logits)  # each arm attends to the others only
        w = jax.nn.softmax(logits, axis=-1)
        x = jnp.einsum("...hij,...jhd->...ihd", w, v).reshape(own.shape)
        return MLP(self.hidden, 1)(jnp.concatenate([own, x], axis=-1))


class MonotonicMixer(nn.Module):
    """QMIX-style monotonic mixing of per-arm utilities q (..., N) conditioned on the global state
    s (..., G): Q_tot = w2(s) . elu(W1(s)^T q + b1(s)) + b2(s), with W1 = |hyper_1(s)| (N, E)
    and w2 = |hyper_2(s)| (E,) non-negative and elu increasing, so dQ_tot / dq_i >= 0."""

    embed: int = 32
    hyper_hidden: int = 64

    @nn.compact
    def __call__(self, q, global_state):
        n, e = q.shape[-1], self.embed
        hyper = lambda out, name: nn.Sequential([dense(self.hyper_hidden), nn.relu, dense(out, 1.0)], name=name)
        w1 = jnp.abs(hyper(n * e, "hyper_w1")(global_state)).reshape(global_state.shape[:-1] + (n, e))
        b1 = dense(e, 1.0)(global_state)
        h = nn.elu(jnp.einsum("...n,...ne->...e", q, w1) + b1)
        w2 = jnp.abs(hyper(e, "hyper_w2")(global_state))
        b2 = hyper(1, "hyper_b2")(global_state)[..., 0]
        return jnp.sum(h * w2, axis=-1) + b2


class FactoredQ(nn.Module):
    """FACMAC's factored critic (Peng et al. 2021): per-arm utilities Q_i(o_i, a_i) (one shared
    MLP; o_i carries the arm one-hot) mixed by ``MonotonicMixer`` on the global state. Returns
    (Q_tot (...,), utilities (..., N)), in units of the team reward."""

    hidden: Sequence[int] = (256, 256)
    mixing_embed: int = 32
    hyper_hidden: int = 64

    @nn.compact
    def __call__(self, global_state, obs, actions):
        global_state, obs, actions = broadcast_inputs(global_state, obs, actions)
        q = MLP(self.hidden, 1)(jnp.concatenate([obs, actions], axis=-1))[..., 0]
        return MonotonicMixer(self.mixing_embed, self.hyper_hidden)(q, global_state), q


def ensemble(module_cls, size: int, **kwargs) -> nn.Module:
    """``size`` independent copies of a critic module (``nn.vmap`` over its parameters): the
    output gains a leading axis of length ``size`` (twin critics: size 2)."""
    vm = nn.vmap(module_cls, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None, out_axes=0,
                 axis_size=size)
    return vm(**kwargs)
