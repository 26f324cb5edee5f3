"""How much exploration noise the hold rule tolerates: the scripted reach controller with
Gaussian noise on its pre-squash action.

A process only advances when its arm's tip stays within tolerance at every control step of a
schedule step, so the noise a stochastic policy adds to each control step can undo the work of
a good mean action. This measures it directly: the reach controller's action a is mapped to
u = atanh(a) (clipped to |a| <= 0.999), perturbed by sigma * eps, and executed as tanh(u). eps is
drawn afresh every control step ("per step", what a policy sampled at every step does) or once
per schedule step and held ("held"). Completion and entanglement on fixed evaluation layouts,
for each sigma = exp(log_std); log_std = -inf is the noiseless controller.
Run: ``python bench/exploration.py [--scenario simple] [--episodes 16] [--log-stds -2,-1,-0.5,0]``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import hardware, write_json  # noqa: E402

from tamarl_jax.envs.scripted import make_baseline  # noqa: E402
from tamarl_jax.train.evaluate import evaluate_scripted, summarize  # noqa: E402


def noisy(env, policy, sigma: float, held: bool):
    """Policy (EnvState -> actions): ``policy`` with pre-squash Gaussian noise of std ``sigma``,
    drawn per control step or held for each schedule step."""
    period = env.cfg.schedule.control_steps

    def act(s):
        a = policy(s)
        if sigma == 0.0:
            return a
        tick = s.t // period if held else s.t
        eps = jax.random.normal(jax.random.fold_in(s.key, tick), a.shape, a.dtype)
        return jnp.tanh(jnp.arctanh(jnp.clip(a, -0.999, 0.999)) + sigma * eps)

    return act


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="simple")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--log-stds", default="-2,-1,-0.5,0")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    env, policy = make_baseline("reach", args.scenario)
    rows = []
    cases = [(-math.inf, False)] + [(float(x), h) for x in args.log_stds.split(",") for h in (False, True)]
    hw = hardware()
    print(f"{hw['backend']} {hw['device']} ({hw['cpu']}, {hw['cpu_count']} cores), JAX {hw['jax']}; "
          f"scenario {args.scenario}, {args.episodes} layouts (seed {args.seed})")
    print(f"{'log_std':>8} {'noise':>9} {'completion %':>13} {'entangled %':>12} {'idle %':>7} {'wall s':>7}")
    for log_std, held in cases:
        sigma = 0.0 if log_std == -math.inf else math.exp(log_std)
        t0 = time.perf_counter()
        summ = summarize(evaluate_scripted(env, noisy(env, policy, sigma, held), args.episodes, args.seed))
        row = {"log_std": log_std, "sigma": sigma, "noise": "held" if held else "per step",
               "completion_rate": summ["completion_rate"][0], "entanglement_rate": summ["entanglement_rate"][0],
               "idle_rate": summ["idle_rate"][0], "wall_s": time.perf_counter() - t0}
        rows.append(row)
        print(f"{log_std:8.2f} {row['noise']:>9} {row['completion_rate']:13.1f} {row['entanglement_rate']:12.1f} "
              f"{row['idle_rate']:7.1f} {row['wall_s']:7.1f}", flush=True)
    if args.out:
        write_json(args.out, {"hardware": hardware(), "jax": jax.__version__, "scenario": args.scenario,
                              "episodes": args.episodes, "seed": args.seed, "rows": rows})
    return rows


if __name__ == "__main__":
    main()
