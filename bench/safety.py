"""The safety layer on constructed and scripted tangles, and the accuracy and cost of its risk model.

1. Risk-model accuracy: on states of the blind reach controller's episodes (simple scenario),
   each proposed action a0 is perturbed (a = clip(a0 + N(0, sigma^2))) and the linearised
   prediction r(a0) + J (a - a0) of every pair's |Lk| after one control step is compared with the
   realised |Lk| of the environment's own step under a: sign agreement and Spearman rank
   correlation of predicted against realised change from the current state, for the max pair
   (the "tp" constraint) and for all pairs, per lookahead candidate (contact on / off), with the
   cost of one linearisation per env step.
2. The wrap scenario (two arms driven to wind around each other, 300 control steps): the layer
   off, in monitor mode and active (tp and pairs): max |Lk|, entanglement events, intervention
   rate, mean correction.
3. The blind scripted controller (``reach``) on the fixed evaluation layouts of a scenario:
   entanglement, completion, idle and intervention rate, off / monitor / active.

Run: ``python bench/safety.py [--scenario simple] [--episodes 64] [--parts accuracy,wrap,reach] [--modes "off;monitor;tp;pairs,tau=0.3"] [--out f.json]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import hardware, write_json  # noqa: E402

from tamarl_jax import physics as P  # noqa: E402
from tamarl_jax.envs import eval_layouts, make_env  # noqa: E402
from tamarl_jax.envs.scripted import reach_policy, wrap_policy  # noqa: E402
from tamarl_jax.safety import CONSTRAINTS, SafetyConfig, make_layer  # noqa: E402
from tamarl_jax.safety.risk import linearise, lookahead_params, pair_linking  # noqa: E402
from tamarl_jax.train.evaluate import evaluate_scripted, summarize  # noqa: E402

MODES = "off;monitor;tp;pairs"


def parse_modes(spec: str) -> list[tuple[str, dict]]:
    """``--modes`` -> [(label, SafetyConfig kwargs)]: entries separated by ";", each "off",
    "monitor" or an active constraint ("tp" / "pairs" / "none") followed by ",field=value"
    overrides of SafetyConfig, e.g. "off;pairs,tau=0.3,horizon=2;none,backup_tau=0.3"."""
    types = {f.name: str(f.type) for f in dataclasses.fields(SafetyConfig)}
    out = []
    for entry in filter(None, (e.strip() for e in spec.split(";"))):
        head, *rest = entry.split(",")
        kw = {"off": {}, "monitor": {"mode": "monitor"}}.get(head)
        if kw is None:
            if head not in CONSTRAINTS:
                raise SystemExit(f"--modes: an entry starts with off, monitor or one of {CONSTRAINTS}, got {head!r}")
            kw = {"mode": "active", "constraint": head}
        for item in rest:
            k, _, v = item.partition("=")
            if k not in types:
                raise SystemExit(f"--modes: {k!r} is not a SafetyConfig field ({sorted(types)})")
            t = "float" if "float" in types[k] else types[k]
            kw[k] = {"float": float, "int": int, "bool": lambda x: x.lower() in ("1", "true", "on")}.get(t, str)(v)
        out.append((entry if head in ("off", "monitor") else "active " + entry, kw))
    return out


def spearman(x, y) -> float:
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def accuracy(scenario: str, n_layouts: int, sigma: float, every: int, seed: int = 3) -> list[dict]:
    env = make_env(scenario)
    pol = reach_policy(env)
    layouts = eval_layouts(env, n_layouts, 12345)
    keys = jax.random.split(jax.random.PRNGKey(12346), n_layouts)
    T = env.max_episode_steps

    def episode(layout, key):
        s = env.reset_to(layout, key)
        return jax.lax.scan(lambda s, _: (env.step(s, pol(s.pipeline_state)), s.pipeline_state), s, None, T)[1]

    states = jax.jit(jax.vmap(episode))(layouts, keys)
    states = jax.tree.map(lambda x: x[:, ::every].reshape((-1,) + x.shape[2:]), states)
    n = jax.tree.leaves(states)[0].shape[0]
    rows = []
    for contact in (True, False):
        p = lookahead_params(env.p, contact)

        def one(es, k):
            a0 = pol(es)
            a = jnp.clip(a0 + sigma * jax.random.normal(k, a0.shape), -1.0, 1.0)
            r0, J, _ = linearise(p, es.rod, a0, es.layout.obstacles, es.layout.workspace, 1, 1.0)
            pred = r0 + J @ (a - a0).reshape(-1)
            now = jnp.abs(pair_linking(es.rod.x))
            real = jnp.abs(pair_linking(P.step(env.p, es.rod, a, es.layout.obstacles, es.layout.workspace)[0].x))
            return pred - now, real - now, r0

        ks = jax.random.split(jax.random.PRNGKey(seed), n)
        f = jax.jit(jax.vmap(one))
        t0 = time.perf_counter()
        jax.block_until_ready(f(states, ks))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        pred, real, r0 = jax.block_until_ready(f(states, ks))
        per = (time.perf_counter() - t0) / n
        pred, real = np.asarray(pred), np.asarray(real)
        i = np.argmax(np.asarray(r0), axis=1)          # the tp constraint's pair: largest predicted |Lk| at a0
        top_p, top_r = pred[np.arange(n), i], real[np.arange(n), i]
        moving = np.abs(real) > 1e-4
        row = {"lookahead_contact": contact, "states": int(n), "sigma": sigma,
               "sign_agreement_max_pair": float(np.mean(np.sign(top_p[moving[np.arange(n), i]]) ==
                                                        np.sign(top_r[moving[np.arange(n), i]]))),
               "spearman_max_pair": spearman(top_p, top_r),
               "sign_agreement_pairs": float(np.mean(np.sign(pred[moving]) == np.sign(real[moving]))),
               "spearman_pairs": spearman(pred.ravel(), real.ravel()),
               "seconds_per_linearisation": per, "compile_s": compile_s}
        rows.append(row)
        print(f"  lookahead contact {'on ' if contact else 'off'}: {n} states, sign agreement max pair "
              f"{row['sign_agreement_max_pair']:.3f} / all pairs {row['sign_agreement_pairs']:.3f}, Spearman "
              f"{row['spearman_max_pair']:.3f} / {row['spearman_pairs']:.3f}, {1e3 * per:.2f} ms per linearisation "
              f"(compile {compile_s:.0f} s)", flush=True)
    return rows


def wrap(modes, steps: int = 300) -> list[dict]:
    env = make_env("simple", n_arms=2, n_targets=1, mount_spacing=0.1, obstacles={"count": 0})
    pol = wrap_policy(env, period_steps=200)
    rows = []
    for label, kw in modes:
        layer = make_layer(env, SafetyConfig(**kw))

        def body(s, _):
            a, info = layer(pol(s.pipeline_state), s.pipeline_state)
            s2 = env.step(s, a)
            return s2, (s2.metrics["max_abs_lk"], info.moved, info.correction, info.backup)

        t0 = time.perf_counter()
        s, (lk, moved, corr, backup) = jax.block_until_ready(
            jax.jit(lambda k: jax.lax.scan(body, env.reset(k), None, steps))(jax.random.PRNGKey(0)))
        m = s.metrics
        row = {"mode": label, "max_abs_lk": float(np.max(lk)), "events": int(m["episode_entangle_events"]),
               "entangled_steps": int(m["episode_entangled_steps"]),
               "intervention_rate": 100 * float(np.mean(moved)), "mean_correction": float(np.mean(corr)),
               "backup_rate": 100 * float(np.mean(backup)), "seconds": time.perf_counter() - t0}
        rows.append(row)
        print(f"  wrap, {label:>12}: max |Lk| {row['max_abs_lk']:.3f}, events {row['events']}, entangled steps "
              f"{row['entangled_steps']}, intervention {row['intervention_rate']:.1f} %, correction "
              f"{row['mean_correction']:.3f}, backup {row['backup_rate']:.1f} % ({row['seconds']:.0f} s with compile)",
              flush=True)
    return rows


def reach(modes, scenario: str, episodes: int, seed: int = 12345) -> list[dict]:
    env = make_env(scenario)
    pol = reach_policy(env)
    rows = []
    for label, kw in modes:
        t0 = time.perf_counter()
        s = summarize(evaluate_scripted(env, pol, episodes, seed, SafetyConfig(**kw)))
        row = {"mode": label, **{k: v[0] for k, v in s.items()}, "seconds": time.perf_counter() - t0}
        rows.append(row)
        print(f"  reach on {scenario}, {label:>12}: entanglement {row['entanglement_rate']:.1f} % "
              f"({row['entangle_events']:.3f} events/episode), completion {row['completion_rate']:.1f} %, idle "
              f"{row['idle_rate']:.1f} %, intervention {row.get('intervention_rate', 0.0):.1f} %, backup "
              f"{row.get('backup_rate', 0.0):.1f} % ({row['seconds']:.0f} s)", flush=True)
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="simple")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--parts", default="accuracy,wrap,reach")
    ap.add_argument("--accuracy-layouts", type=int, default=4)
    ap.add_argument("--sigma", type=float, default=0.3)
    ap.add_argument("--modes", default=MODES, help="layer settings of the wrap and reach parts (see parse_modes)")
    ap.add_argument("--layout-seed", type=int, default=12345, help="seed of the reach part's evaluation layouts")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    hw = hardware()
    print(f"# safety layer on {hw['device']} ({hw['backend']}), JAX {hw['jax']}, {hw['cpu_count']} CPU cores; "
          f"scenario {args.scenario}, {args.episodes} evaluation layouts")
    parts = args.parts.split(",")
    modes = parse_modes(args.modes)
    out = {"hardware": hw, "scenario": args.scenario, "episodes": args.episodes}
    if "accuracy" in parts:
        print("# risk model: predicted vs realised change of |Lk| over one control step")
        out["accuracy"] = accuracy(args.scenario, args.accuracy_layouts, args.sigma, every=10)
    if "wrap" in parts:
        print("# wrap scenario (2 arms, 300 control steps)")
        out["wrap"] = wrap(modes)
    if "reach" in parts:
        print("# blind scripted controller")
        out["layout_seed"] = args.layout_seed
        out["reach"] = reach(modes, args.scenario, args.episodes, args.layout_seed)
    write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
