"""Constrained RL: entanglement as a cost with a budget, a cost critic, and a Lagrange multiplier
learned by dual ascent or by a PID controller (PPO-Lagrangian; Ray et al. 2019, "Benchmarking Safe
Exploration in Deep RL"; Stooke et al. 2020, "Responsive Safety in RL by PID Lagrangian Methods";
OmniSafe's ``PPOLag`` and ``CPPOPID``).

The constrained problem is max_pi J_r(pi) subject to J_c(pi) <= d, with J_c the expected cost of
an episode and d the budget. Its Lagrangian max_pi min_{lambda >= 0} J_r - lambda (J_c - d) is
solved by alternating a policy step on the combined advantage (A_r - lambda A_c) / (1 + lambda)
(the division keeps the step size of the reward-only update, as OmniSafe does) and a step on
lambda:

- dual ascent: lambda <- max(0, lambda + lr (J_c - d));
- PID: with the error e = J_c - d, its running sum I <- max(0, I + e) and the smoothed error's
  rise D = max(0, e_s - e_s_prev), lambda = max(0, kp e + ki I + kd D).

J_c is measured on the rollout, without waiting for episodes to end: the mean cost per control
step of the rollout times the control steps of an episode (``max_episode_steps``).

Costs per control step (team cost, shared by every arm): ``entangle``, 1 at a step where the
topology status becomes ENTANGLED (an entanglement event, as the metric
``episode_entangle_events`` counts them); ``warning``, 1 at every step that ends in a status
above SAFE (WARNING or ENTANGLED; TP above its WARNING threshold).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from tamarl_jax.checks import Checker, is_num

KINDS = ("none", "entangle", "warning")
MULTIPLIERS = ("dual", "pid")


@dataclasses.dataclass(frozen=True)
class CostConfig:
    """The constraint of a run (a YAML ``cost:`` section; both families: ``algos.cost_q`` is the
    off-policy one's critic and actor objective).

    kind: the cost per control step ("none": no constraint, "entangle" or "warning", see the
    module docstring). budget: d, the allowed expected cost per episode (events or steps per
    episode). multiplier: "dual" or "pid". lr: dual ascent's step on lambda per update. kp / ki /
    kd: the PID gains; d_smooth: the decay of the error's moving average that D is taken of.
    init: lambda at the start. gamma: the cost's discount per control step in the cost critic's
    returns (GAE with the config's gae_lambda). critic_lr: Adam step of the cost critic, trained
    on the rollout's cost returns by the update's epochs and minibatches.
    """

    kind: str = "none"
    budget: float = 0.05
    multiplier: str = "pid"
    lr: float = 0.05
    kp: float = 1.0
    ki: float = 0.05
    kd: float = 0.5
    d_smooth: float = 0.9
    init: float = 0.0
    gamma: float = 0.99
    critic_lr: float = 3e-4

    def __post_init__(self):
        c = Checker("cost", self)
        need = c.need
        need(self.kind in KINDS, "kind", f"one of {list(KINDS)}")
        need(self.multiplier in MULTIPLIERS, "multiplier", f"one of {list(MULTIPLIERS)}")
        need(is_num(self.budget) and self.budget >= 0, "budget", ">= 0 (cost per episode)")
        for f in ("lr", "kp", "ki", "kd", "init"):
            need(is_num(getattr(self, f)) and 0 <= getattr(self, f) <= 1e3, f, "in [0, 1000]")
        need(is_num(self.d_smooth) and 0 <= self.d_smooth < 1, "d_smooth", "in [0, 1)")
        need(is_num(self.gamma) and 0 < self.gamma <= 1, "gamma", "in (0, 1]")
        need(is_num(self.critic_lr) and 0 < self.critic_lr <= 1, "critic_lr", "in (0, 1]")

    @property
    def enabled(self) -> bool:
        return self.kind != "none"


@struct.dataclass
class Multiplier:
    """lambda and the PID controller's memory: the error's running sum and its smoothed value."""

    value: jax.Array
    integral: jax.Array
    smoothed: jax.Array

    @classmethod
    def init(cls, cfg: CostConfig) -> "Multiplier":
        z = jnp.zeros((), jnp.float32)
        return cls(value=jnp.asarray(cfg.init, jnp.float32), integral=z, smoothed=z)


def step_costs(status_before: jax.Array, status_after: jax.Array, kind: str) -> jax.Array:
    """Cost (float32) of control steps from the statuses before and after them (SAFE 0, WARNING
    1, ENTANGLED 2; same shapes)."""
    if kind == "entangle":
        return ((status_after == 2) & (status_before != 2)).astype(jnp.float32)
    if kind == "warning":
        return (status_after >= 1).astype(jnp.float32)
    raise ValueError(f"cost.kind must be one of {list(KINDS[1:])} here, got {kind!r}")


def held_costs(status_start: jax.Array, statuses: jax.Array, live: jax.Array, kind: str) -> jax.Array:
    """Cost (E,) of held transitions: the costs of their live control steps summed, from the
    status at the transition's start (E,) and after each of its control steps (repeat, E)."""
    before = jnp.concatenate([status_start[None], statuses[:-1]], axis=0)
    return jnp.sum(jnp.where(live, step_costs(before, statuses, kind), 0.0), axis=0)


def episode_cost(costs: jax.Array, steps_per_transition: int, episode_steps: int) -> jax.Array:
    """J_c, the expected cost of an episode, from the rollout's transition costs (T, E): their
    mean per control step times the control steps of an episode. NaN entries (transitions
    that were not stored) are left out; all NaN gives NaN."""
    return jnp.nanmean(costs) / steps_per_transition * episode_steps


def update_multiplier(cfg: CostConfig, m: Multiplier, j_c: jax.Array) -> Multiplier:
    """One step of lambda on the measured episode cost J_c (a NaN J_c leaves it unchanged)."""
    e = j_c - cfg.budget
    if cfg.multiplier == "dual":
        new = Multiplier(value=jnp.maximum(0.0, m.value + cfg.lr * e), integral=m.integral, smoothed=m.smoothed)
    else:
        integral = jnp.maximum(0.0, m.integral + e)
        smoothed = cfg.d_smooth * m.smoothed + (1.0 - cfg.d_smooth) * e
        value = jnp.maximum(0.0, cfg.kp * e + cfg.ki * integral + cfg.kd * jnp.maximum(0.0, smoothed - m.smoothed))
        new = Multiplier(value=value, integral=integral, smoothed=smoothed)
    ok = jnp.isfinite(j_c)
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, m)


def combined_advantage(adv_r: jax.Array, adv_c: jax.Array, lam: jax.Array) -> jax.Array:
    """(A_r - lambda A_c) / (1 + lambda): the policy's advantage under the Lagrangian."""
    return (adv_r - lam * adv_c) / (1.0 + lam)
