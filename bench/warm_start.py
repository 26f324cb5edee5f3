"""How good the demonstration warm start is before any RL: the deterministic completion and
tangled share of the cloned policy, against its demonstrator held the same way, on the fixed
evaluation layouts of a training config, for several cloning settings.

For each setting (``--rounds`` x ``--epochs``) it builds the config's training program with that
warm start, runs its first call (recording, cloning, DAgger rounds), and evaluates the initial
policy behind the config's own safety layer; the demonstrator's row is the reach controller with
its action held for the config's ``action_repeat`` steps behind the same layer.

    python bench/warm_start.py --config simple --rounds 1,4 --epochs 20,100 --episodes 16 --out warm.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax
import jax.numpy as jnp

from bench.common import csv_ints, hardware, write_json
from tamarl_jax.algos import registry
from tamarl_jax.envs import eval_layouts
from tamarl_jax.envs.scripted import reach_policy
from tamarl_jax.train.config import load_config
from tamarl_jax.train.evaluate import _episode_fn, _policy

BASE = ["mappo.residual=none", "pretrain.demonstrator=reach", "pretrain.backup_tau=0.4", "pretrain.decisions=80", "safety.mode=active",
        "safety.constraint=none", "safety.backup_tau=0.4"]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="simple")
    ap.add_argument("--rounds", default="1,4", help="comma-separated pretrain.rounds")
    ap.add_argument("--epochs", default="20", help="comma-separated pretrain.epochs")
    ap.add_argument("--episodes", type=int, default=16, help="evaluation layouts")
    ap.add_argument("--layout-seed", type=int, default=12345)
    ap.add_argument("--overrides", default="", help="';'-separated extra dotted overrides")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    extra = [o for o in args.overrides.split(";") if o]
    hw = hardware()
    print(f"# {hw['device']}, JAX {hw['jax']}, config {args.config}, {args.episodes} layouts of seed {args.layout_seed}")
    rows = []
    demo_done = False
    for rounds in csv_ints(args.rounds):
        for epochs in csv_ints(args.epochs):
            mcfg, _ = load_config(args.config, overrides=BASE + extra + [f"pretrain.rounds={rounds}",
                                                                         f"pretrain.epochs={epochs}"])
            tr = registry.make_train(mcfg)
            env = tr.env
            layouts = eval_layouts(env, args.episodes, args.layout_seed)
            keys = jax.random.split(jax.random.PRNGKey(args.layout_seed + 1), args.episodes)
            if not demo_done:
                reach = reach_policy(env)
                ep = _episode_fn(env, lambda _, s: reach(s.pipeline_state), layouts, keys, mcfg.safety, None, tr.hold)
                m = jax.jit(lambda: jax.vmap(lambda l, k: ep(None, l, k)[0])(layouts, keys))()
                rows.append({"policy": f"reach, held {tr.hold}, behind the layer",
                             "completion": float(m["completion_rate"].mean()),
                             "tangled": float(m["episode_entangled"].mean())})
                print(rows[-1], flush=True)
                demo_done = True
            ep = _episode_fn(env, _policy(tr), layouts, keys, mcfg.safety, None, tr.hold)
            run = jax.jit(lambda p: jax.vmap(lambda l, k: ep((p, jnp.bool_(False)), l, k)[0])(layouts, keys))
            t0 = time.perf_counter()
            ts = jax.block_until_ready(jax.jit(tr.init)(jax.random.PRNGKey(0)))
            init_s = time.perf_counter() - t0
            m = run(ts.params)
            rows.append({"policy": "clone", "rounds": rounds, "epochs": epochs, "init_s": init_s,
                         **{k: float(v) for k, v in ts.pretrain_info.items()},
                         "completion": float(m["completion_rate"].mean()),
                         "tangled": float(m["episode_entangled"].mean())})
            print(rows[-1], flush=True)
    result = {"hardware": hw, "config": args.config, "rows": rows}
    if args.out:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
