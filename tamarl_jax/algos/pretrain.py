"""A demonstration warm start: behaviour cloning of the actor on a scripted controller's
trajectories before RL, with the critic fitted to the demonstrator's returns, and optionally a
decaying behaviour-cloning term kept in the RL loss (DAPG; Rajeswaran et al. 2018, "Learning
Complex Dexterous Manipulation with Deep RL and Demonstrations").

The demonstrators are the scripted controllers of ``envs.scripted``: ``reach`` (the blind
reach-table controller with the environment's own scheduler) or ``shape_check`` (the same
controller behind the topology-aware scheduler rule), either of them optionally behind the
safety layer's backup stage (``backup_tau``). They act on the training environment (its
observations, topology switches and action hold), the schedule rule swapped for the
demonstrator's, so the recorded observations are those the policy will see. Each decision holds
the demonstrator's action for ``action_repeat`` control steps as the policy does; the recorded
target is the action executed on average over the held steps (behind the backup stage, the
retracted pose where a pair is at risk).

Cloning minimises the mean squared error between the policy's mean action tanh(mu(o)) and the
demonstrated action (clipped to |a| <= 0.99, the open box the policy's actions lie in: a target
on the edge, such as the backup pose's extension -1, would drive the pre-squash mean without
bound and make the clone's likelihood needlessly sharp), summed over the action's entries (the log standard deviation keeps its
initial value, so RL starts from the config's exploration noise). The critic regresses the
demonstrator's discounted returns (the config's discount, eq. 28's where dynamic), over the
transitions whose episode ends within the recording (the window end is terminal). Both train
together with one Adam over shuffled minibatches of joint transitions; the input moments are
first moved by the recorded inputs.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tamarl_jax.algos.core import normalise_inputs
from tamarl_jax.algos.losses import minibatch_epochs, weighted_mean
from tamarl_jax.checks import Checker, is_int, is_num

DEMONSTRATORS = ("none", "reach", "shape_check")
# |a| bound of the cloning targets: the policy's actions lie in the open box (-1, 1), and a
# target on its edge (the backup pose's extension -1) would drive the pre-squash mean without
# bound; the share of target entries beyond it is reported (``pretrain_targets_at_bound``)
TARGET_BOUND = 0.99


@dataclasses.dataclass(frozen=True)
class PretrainConfig:
    """The warm start of a run (a YAML ``pretrain:`` section; on-policy family).

    demonstrator: "none" (no warm start), "reach" or "shape_check". backup_tau: the
    demonstrator behind the safety layer's backup stage at this |Lk| bound (None: without it).
    rounds: recording-and-cloning rounds; the first is driven by the demonstrator, each later one
    by the current clone and labelled by the demonstrator (DAgger), all rounds' transitions
    kept. envs / decisions: one round's recording, ``envs`` environments of ``decisions`` policy
    decisions each (per seed). epochs / minibatch_size (joint transitions; must divide envs * decisions)
    / lr: the cloning's passes, minibatch and Adam step. critic: fit the critic to the
    demonstrator's returns too. aux_coef: weight of the behaviour-cloning term kept in the RL loss
    (0: none), times aux_decay ** update; aux_batch: joint transitions of the recording drawn for
    it per update.
    """

    demonstrator: str = "none"
    backup_tau: Optional[float] = None
    rounds: int = 1
    envs: int = 64
    decisions: int = 160
    epochs: int = 20
    minibatch_size: int = 256
    lr: float = 1e-3
    critic: bool = True
    aux_coef: float = 0.0
    aux_decay: float = 0.99
    aux_batch: int = 256

    def __post_init__(self):
        c = Checker("pretrain", self)
        need = c.need
        need(self.demonstrator in DEMONSTRATORS, "demonstrator", f"one of {list(DEMONSTRATORS)}")
        need(self.backup_tau is None or (is_num(self.backup_tau) and 0 < self.backup_tau < 10), "backup_tau",
             "null (no backup stage) or in (0, 10)")
        need(is_int(self.rounds) and 1 <= self.rounds <= 10, "rounds", "an integer in [1, 10]")
        for f in ("envs", "decisions", "epochs", "minibatch_size", "aux_batch"):
            need(is_int(getattr(self, f)) and 1 <= getattr(self, f) <= 100_000, f, "an integer in [1, 100000]")
        need((self.envs * self.decisions) % self.minibatch_size == 0, "minibatch_size",
             f"a divisor of envs * decisions = {self.envs * self.decisions}")
        need(self.aux_batch <= self.rounds * self.envs * self.decisions, "aux_batch",
             f"at most rounds * envs * decisions = {self.rounds * self.envs * self.decisions}")
        need(is_num(self.lr) and 0 < self.lr <= 1, "lr", "in (0, 1]")
        c.flags("critic")
        need(is_num(self.aux_coef) and 0 <= self.aux_coef <= 100, "aux_coef", "in [0, 100]")
        need(is_num(self.aux_decay) and 0 < self.aux_decay <= 1, "aux_decay", "in (0, 1]")

    @property
    def enabled(self) -> bool:
        return self.demonstrator != "none"


@struct.dataclass
class Demos:
    """A recording, flat over joint transitions D: obs (D, N, O), global_state (D, G), action
    (D, N, A) the demonstrator's action as executed at the decision state, ret (D, N) the
    discounted return, valid (D,) 1 where the transition's episode ended in the recording,
    weight (D,) 1 for the rows recorded so far (0 for the rounds to come)."""

    obs: jax.Array
    global_state: jax.Array
    action: jax.Array
    ret: jax.Array
    valid: jax.Array
    weight: jax.Array


def demo_overrides(cfg: PretrainConfig, env_overrides: dict) -> dict:
    """The training environment's overrides with the demonstrator's schedule rule: shape_check's,
    or for reach the environment's own (its default where the training scheduler is the learned
    one)."""
    sched = dict(env_overrides.get("schedule") or {})
    if cfg.demonstrator == "shape_check":
        sched["rule"] = "shape_check"
    elif sched.get("rule") == "external":
        sched.pop("rule")
    return {**env_overrides, "schedule": sched}


def demo_safety(cfg: PretrainConfig):
    """The safety layer in front of the demonstrator: the backup stage alone, or None."""
    from tamarl_jax.safety import SafetyConfig

    if cfg.backup_tau is None:
        return None
    return SafetyConfig(mode="active", constraint="none", backup_tau=cfg.backup_tau, eval_monitor=False)


def returns(reward: jax.Array, done: jax.Array, gamma: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(discounted returns (T, E, N), valid (T, E)) of a recording: G_t = r_t + gamma_t (1 -
    done_t) G_t+1 from G_T = 0, valid where an episode end follows within the recording (so G_t
    is the episode's whole return). reward (T, E, N); done, gamma (T, E)."""
    def back(g, x):
        r, d, gm = x
        g = r + (gm * (1.0 - d))[:, None] * g
        return g, g

    _, ret = jax.lax.scan(back, jnp.zeros_like(reward[0]), (reward, done, gamma), reverse=True)
    valid = jax.lax.cummax(done, axis=0, reverse=True)
    return ret, valid


def _normalised_obs(params: dict, obs: jax.Array) -> jax.Array:
    return normalise_inputs(params, obs)[0]


def bounded_targets(action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the cloning targets, clipped to |a| <= TARGET_BOUND; the share of entries that were
    beyond it)."""
    return jnp.clip(action, -TARGET_BOUND, TARGET_BOUND), jnp.mean((jnp.abs(action) > TARGET_BOUND).astype(jnp.float32))


def bc_error(policy: Callable, actor_params, obs: jax.Array, action: jax.Array, weight=None) -> jax.Array:
    """Mean over transitions (weighted by ``weight`` (B,) where given) and arms of
    ||tanh(mu(o)) - a||^2 (summed over the action entries): the squared error of the policy's
    mean action to the demonstrated one. obs (B, N, O) already normalised, action (B, N, A)."""
    mean, _ = policy(actor_params, obs)
    return weighted_mean(jnp.mean(jnp.sum(jnp.square(jnp.tanh(mean) - action), axis=-1), axis=-1), weight)


def clone(policy: Callable, values: Optional[Callable], params: dict, vn, demos: Demos, cfg: PretrainConfig,
          max_grad_norm: float, key: jax.Array):
    """Behaviour cloning of ``params["actor"]`` on ``demos`` and, with ``values``
    (raw_values(params, global_state (B, G), obs (B, N, O)) -> normalised V (B, N)), the critic's
    regression of the returns in the units of ``vn`` (a ValueNorm that already includes them).
    The inputs are normalised by ``params["obs_norm"]`` where it exists. Returns (params, metrics: the
    cloning error and value loss before and after)."""
    keys = ("actor", "critic") if values is not None else ("actor",)
    tx = optax.chain(optax.clip_by_global_norm(max_grad_norm) if max_grad_norm > 0 else optax.identity(),
                     optax.adam(cfg.lr))

    def losses(p, mb):
        full = {**params, **p}
        bc = bc_error(policy, full["actor"], _normalised_obs(full, mb.obs), mb.action, mb.weight)
        v_loss = jnp.zeros(())
        if values is not None:
            err = jnp.square(values(full, mb.global_state, mb.obs) - vn.normalize(mb.ret))
            v_loss = 0.5 * weighted_mean(jnp.mean(err, -1), mb.valid * mb.weight)
        return bc + v_loss, {"bc_error": bc, "value_loss": v_loss}

    trained = {k: params[k] for k in keys}
    _, before = losses(trained, demos)
    new, _, _ = minibatch_epochs(losses, tx, trained, tx.init(trained), demos, key, cfg.epochs, cfg.minibatch_size)
    _, after = losses(new, demos)
    info = {"pretrain_bc_error_start": before["bc_error"], "pretrain_bc_error": after["bc_error"],
            "pretrain_value_loss_start": before["value_loss"], "pretrain_value_loss": after["value_loss"]}
    return {**params, **new}, info


def aux_bc_loss(policy: Callable, obs: jax.Array, action: jax.Array, weight: jax.Array):
    """The DAPG term for one update: loss(params, minibatch) = weight * the cloning error on a
    drawn part of the recording (``obs`` (B, N, O) already normalised, ``action`` (B, N, A)); the
    RL minibatch is not read."""
    def loss(params, _mb):
        return weight * bc_error(policy, params["actor"], obs, action)

    return loss
