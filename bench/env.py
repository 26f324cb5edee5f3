"""Full environment steps per second (physics + topology + tasks + observations + auto-reset).

For each scenario and batch size B, times a jitted ``lax.scan`` of T steps of
``AutoResetWrapper(VmapWrapper(env))`` under uniform random actions generated inside the program,
and reports environment steps per second (B * T / seconds) and compile time; the same environment
on the reference physics model (``RodParams.reference()``, the earlier explicit 21-node model) is
timed in the same process and printed as a ratio.
With ``--seeds S`` it also times the training driver's situation: the same rollout of B envs
under a ``vmap`` over S seeds, where the lazy auto-reset's ``lax.cond`` is batched and both
branches (a fresh reset of every env) run on every step, against the reset pool (one fresh
episode per env drawn at the start of the T-step rollout, as ``MAPPOConfig.reset_pool`` = 1
does), printed as a ratio.
With ``--safety tp,pairs`` it also times the step with the safety layer (``tamarl_jax.safety``)
active in each listed constraint mode (lookahead horizon 1, contact on) against the same rollout
with the layer off, printed as a ratio.
Run: ``python bench/env.py [--scenarios simple,medium,complex] [--batch-sizes ...] [--seeds S]
[--safety tp,pairs,none] [--backup-tau 0.3] [--out f.json]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import csv_ints, hardware, time_compiled, write_json  # noqa: E402

from tamarl_jax.envs import make_env  # noqa: E402
from tamarl_jax.envs.wrappers import AutoResetWrapper, VmapWrapper  # noqa: E402
from tamarl_jax.physics import RodParams  # noqa: E402


def rollout_program(env, steps: int, safety=None):
    """jit of a T-step auto-resetting rollout of B envs under uniform random actions, passed
    through the safety layer of ``safety`` (a SafetyConfig) when given."""
    venv = AutoResetWrapper(VmapWrapper(env))
    n, a = env.n_arms, env.action_size
    layer = None
    if safety is not None:
        from tamarl_jax.safety import make_layer

        layer = jax.vmap(make_layer(env, safety))

    @jax.jit
    def run(keys):
        state = venv.reset(keys)

        def body(s, t):
            act = jax.random.uniform(jax.random.fold_in(keys[0], t), (keys.shape[0], n, a), minval=-1.0, maxval=1.0)
            if layer is not None:
                act, _ = layer(act, s.pipeline_state)
            s = venv.step(s, act)
            return s, s.reward.mean()

        state, r = jax.lax.scan(body, state, jnp.arange(steps))
        return r.sum() + state.metrics["nan"].sum()

    return run


def seed_vmap_program(env, steps: int, pool: bool):
    """jit(vmap over seeds) of a T-step auto-resetting rollout of B envs: lazy in-step reset, or
    a reset pool of one fresh episode per env drawn before the rollout."""
    venv = VmapWrapper(env)
    auto = AutoResetWrapper(venv)
    n, a = env.n_arms, env.action_size

    def run(keys):
        state = auto.reset(keys)
        p = auto.reset_pool(jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys), 1) if pool else None
        idx = jnp.zeros((keys.shape[0],), jnp.int32)

        def body(carry, t):
            s, idx = carry
            act = jax.random.uniform(jax.random.fold_in(keys[0], t), (keys.shape[0], n, a), minval=-1.0, maxval=1.0)
            em = s.info["episode_metrics"]
            nxt = venv.step(s, act)
            if pool:
                s, idx = auto.reset_done(nxt, em, pool=p, pool_index=idx)
            else:
                s = auto.reset_done(nxt, em)
            return (s, idx), s.reward.mean()

        (state, _), r = jax.lax.scan(body, (state, idx), jnp.arange(steps))
        return r.sum() + state.metrics["nan"].sum()

    return jax.jit(jax.vmap(run))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="simple,medium,complex")
    ap.add_argument("--batch-sizes", default="1,16,128")
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-reference", action="store_true", help="skip the reference physics model")
    ap.add_argument("--seeds", type=int, default=0, help="also time B envs under a vmap over this many seeds: "
                                                          "lazy reset against the reset pool")
    ap.add_argument("--safety", default="", help="also time the step with the safety layer active in these "
                                                  "constraint modes (comma-separated: tp, pairs, none)")
    ap.add_argument("--backup-tau", type=float, default=None,
                    help="the layer's backup stage bound (safety.backup_tau) in every timed mode "
                         "(default: SafetyConfig's)")
    args = ap.parse_args(argv)
    hw = hardware()
    print(f"# environment benchmark on {hw['device']} ({hw['backend']}), JAX {hw['jax']}, {hw['cpu_count']} CPU cores")
    print(f"{'scenario':>8} {'arms':>4} {'batch':>6} {'steps':>5} {'compile_s':>9} {'s/call':>8} {'env-steps/s':>12}"
          f" {'reference':>10} {'ratio':>6}")
    default, ref = dataclasses.asdict(RodParams()), dataclasses.asdict(RodParams.reference())
    ref_over = {k: v for k, v in ref.items() if v != default[k]}  # the reference preset as physics overrides
    rows = []
    for name in args.scenarios.split(","):
        env = make_env(name)
        run = rollout_program(env, args.steps)
        ref_run = None if args.no_reference else rollout_program(make_env(name, physics=ref_over), args.steps)
        for b in csv_ints(args.batch_sizes):
            keys = jax.random.split(jax.random.PRNGKey(0), b)
            compile_s, per_call = time_compiled(run, keys, repeats=3, min_seconds=0.0)
            rate = b * args.steps / per_call
            row = {"scenario": name, "n_arms": env.n_arms, "batch": b, "steps": args.steps, "compile_s": compile_s,
                   "seconds_per_call": per_call, "env_steps_per_s": rate, "substeps": env.p.n_substeps}
            tail = ""
            if ref_run is not None:
                _, ref_call = time_compiled(ref_run, keys, repeats=1, min_seconds=0.0)
                row["reference_env_steps_per_s"] = b * args.steps / ref_call
                row["ratio_vs_reference"] = rate / row["reference_env_steps_per_s"]
                tail = f" {row['reference_env_steps_per_s']:>10.0f} {row['ratio_vs_reference']:>5.1f}x"
            rows.append(row)
            print(f"{name:>8} {env.n_arms:>4} {b:>6} {args.steps:>5} {compile_s:>9.1f} {per_call:>8.3f} {rate:>12.0f}"
                  + tail, flush=True)
    seed_rows = []
    if args.seeds:
        print(f"# under a vmap over {args.seeds} seeds, {args.steps}-step rollouts: in-step lazy reset vs reset pool")
        print(f"{'scenario':>8} {'batch':>6} {'lazy env-steps/s':>16} {'pool env-steps/s':>16} {'ratio':>6}")
        for name in args.scenarios.split(","):
            env = make_env(name)
            lazy, pooled = seed_vmap_program(env, args.steps, False), seed_vmap_program(env, args.steps, True)
            for b in csv_ints(args.batch_sizes):
                keys = jax.vmap(lambda k: jax.random.split(k, b))(jax.random.split(jax.random.PRNGKey(1), args.seeds))
                total = args.seeds * b * args.steps
                _, t_lazy = time_compiled(lazy, keys, repeats=3, min_seconds=0.0)
                _, t_pool = time_compiled(pooled, keys, repeats=3, min_seconds=0.0)
                row = {"scenario": name, "seeds": args.seeds, "batch": b, "steps": args.steps,
                       "lazy_env_steps_per_s": total / t_lazy, "pool_env_steps_per_s": total / t_pool,
                       "ratio_pool_vs_lazy": t_lazy / t_pool}
                seed_rows.append(row)
                print(f"{name:>8} {b:>6} {row['lazy_env_steps_per_s']:>16.0f} {row['pool_env_steps_per_s']:>16.0f} "
                      f"{row['ratio_pool_vs_lazy']:>5.2f}x", flush=True)
    safety_rows = []
    if args.safety:
        from tamarl_jax.safety import SafetyConfig

        modes = args.safety.split(",")
        print(f"# safety layer active (lookahead 1 control step, contact on) vs off, {args.steps}-step rollouts")
        print(f"{'scenario':>8} {'batch':>6} {'constraint':>10} {'compile_s':>9} {'env-steps/s':>12} {'off':>10} {'ratio':>6}")
        for name in args.scenarios.split(","):
            env = make_env(name)
            off = rollout_program(env, args.steps)
            for mode in modes:
                kw = {} if args.backup_tau is None else {"backup_tau": args.backup_tau}
                run = rollout_program(env, args.steps, SafetyConfig(mode="active", constraint=mode, **kw))
                for b in csv_ints(args.batch_sizes):
                    keys = jax.random.split(jax.random.PRNGKey(0), b)
                    _, t_off = time_compiled(off, keys, repeats=3, min_seconds=0.0)
                    compile_s, t_on = time_compiled(run, keys, repeats=3, min_seconds=0.0)
                    row = {"scenario": name, "batch": b, "steps": args.steps, "constraint": mode, "compile_s": compile_s,
                           "env_steps_per_s": b * args.steps / t_on, "off_env_steps_per_s": b * args.steps / t_off,
                           "ratio_vs_off": t_off / t_on}
                    safety_rows.append(row)
                    print(f"{name:>8} {b:>6} {mode:>10} {compile_s:>9.1f} {row['env_steps_per_s']:>12.0f} "
                          f"{row['off_env_steps_per_s']:>10.0f} {row['ratio_vs_off']:>5.2f}x", flush=True)
    result = {"hardware": hw, "rows": rows, "seed_vmap_rows": seed_rows, "safety_rows": safety_rows}
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
