"""Scripted controllers: a reach-table controller (feasibility check and baseline) and a
wrapping motion (a constructed entanglement)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tamarl_jax.envs.reach import bend_action, inverse
from tamarl_jax.physics.actuation import retract_action


def reach_policy(env, gain: float = 0.7):
    """Policy (EnvState -> (N, action_size)) that holds each assigned arm at the static command
    whose tip is nearest an aim point (reach-table inverse, azimuth from the mount) and retracts
    idle arms to their shortest straight length. The aim point is the target moved by ``gain``
    times the current tip error, a proportional correction of the table's interpolation error.
    Uses no learning and no topology."""
    p, table = env.p, env.reach

    def act(s):
        mounts = s.layout.mounts
        assign = s.tasks.assignment
        target = s.layout.targets[jnp.maximum(assign, 0)]
        tgt = target + gain * (target - s.rod.x[:, -1]) - mounts
        radial = jnp.hypot(tgt[:, 0], tgt[:, 1])
        bend, ext = inverse(table, radial, -tgt[:, 2])
        az = jnp.arctan2(tgt[:, 1], tgt[:, 0])
        busy = jax.vmap(lambda b, e, a: bend_action(p, b, e, a))(bend, ext, az)
        idle = retract_action(p, busy.dtype)
        return jnp.where((assign >= 0)[:, None], busy, idle[None])

    return act


def wrap_policy(env, period_steps: int = 80, bend: float = 0.75, swing: bool = False):
    """Policy (EnvState -> actions) bending arms 0 and 1 by ``bend`` towards opposite azimuths
    phi and phi + pi, with phi turning by 2 pi every ``period_steps`` control steps: the tips
    circle each other and the arms, kept apart by contact, twist around one another. With
    ``swing`` both arms instead bend the same way, towards an azimuth oscillating by +-pi/4: a
    motion as large, side by side, that does not wind. Other arms hang straight."""
    p = env.p

    def act(s):
        w = 2.0 * jnp.pi * s.t / period_steps
        phi = 0.25 * jnp.pi * jnp.sin(w) if swing else w
        a0 = bend_action(p, bend, 0.0, phi)
        a1 = bend_action(p, bend, 0.0, phi if swing else phi + jnp.pi)
        return jnp.zeros((env.n_arms, p.action_size), a0.dtype).at[0].set(a0).at[1].set(a1)

    return act


BASELINES = ("reach", "no_cross", "shape_check")


def make_baseline(name: str, scenario: str = "simple", **overrides):
    """(env, policy) of a scripted baseline on ``scenario`` (a config name or path, with
    ``make_env`` overrides): "reach" is the topology-blind ``reach_policy`` with the nearest-arm
    greedy scheduler; "no_cross" and "shape_check" are the same controller with a topology-aware
    scheduler rule of that name (``schedule.rule``): a process waits rather than go to an arm whose
    path crosses another arm seen from above (no_cross), or whose static shape at the target would
    touch or link with another arm (shape_check)."""
    from tamarl_jax.envs.arms_env import make_arms_env as make_env

    if name not in BASELINES:
        raise ValueError(f"policy must be one of {list(BASELINES)}, got {name!r}")
    if name != "reach":
        overrides["schedule"] = {**overrides.get("schedule", {}), "rule": name}
    env = make_env(scenario, **overrides)
    return env, reach_policy(env)
