"""What the full TA model's additions cost the training program: env steps per second of the
main job's config (without its residual policy and its layer) with the safety layer's backup
stage in the loop and the executed action's likelihood (``shield``), the cost
critic and Lagrange multiplier (``cost``), the warm start's DAPG term (``dapg``), and all of
them, each against the plain config, measured side by side in one process (same chunk of
updates, same seeds and envs; one warm-up call, then ``--repeats`` timed calls, the median).
The warm start's recording and cloning run once, in the first call; their time is reported
separately (``init_s``, against the plain config's).

    python bench/full_model.py --config simple --updates 10 --out full_model.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax

from bench.common import hardware, write_json
from tamarl_jax.train import build, load_config

# the main job's config without its residual policy and its layer: the base every variant adds to
BASE = ["mappo.residual=none", "safety.mode=off"]
SHIELD = ["safety.mode=active", "safety.constraint=none", "safety.backup_tau=0.4", "mappo.learn_from=executed",
          "mappo.dual_clip=3.0"]
COST = ["cost.kind=entangle", "cost.budget=0.05"]
WARM = ["pretrain.demonstrator=reach", "pretrain.backup_tau=0.4", "pretrain.decisions=80"]
DAPG = WARM + ["pretrain.aux_coef=1.0", "pretrain.aux_batch=256"]
VARIANTS = {"plain": [], "shield": SHIELD, "cost": COST, "warm start": WARM, "dapg": DAPG,
            "shield + cost + warm start": SHIELD + COST + WARM}


def measure(config: str, overrides: list[str], updates: int, repeats: int) -> dict:
    mcfg, rcfg = load_config(config, overrides=BASE + overrides + [f"mappo.num_updates={updates}"])
    keys = jax.random.split(jax.random.PRNGKey(0), rcfg.seeds)
    b = build(mcfg)
    sh = b.shardings(keys, 1)
    t0 = time.perf_counter()
    state = jax.block_until_ready(b.init_on(sh)(keys))
    init_s = time.perf_counter() - t0
    compiled = b.chunk(updates, sh).lower(state).compile()
    state, _ = jax.block_until_ready(compiled(state))
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(compiled(state))
        walls.append(time.perf_counter() - t0)
    wall = statistics.median(walls)
    steps = rcfg.seeds * mcfg.env_steps_per_update * updates
    return {"overrides": overrides, "seeds": rcfg.seeds, "num_envs": mcfg.num_envs, "updates": updates,
            "init_s": init_s, "wall_s": wall, "env_steps_per_s": steps / wall}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="simple", help="training config (the main job's by default)")
    ap.add_argument("--updates", type=int, default=10, help="updates per timed chunk")
    ap.add_argument("--repeats", type=int, default=3, help="timed chunks per variant (the median is reported)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names of " + ", ".join(VARIANTS))
    ap.add_argument("--out", default=None, help="JSON file of the results")
    args = ap.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",")]
    bad = [v for v in names if v not in VARIANTS]
    if bad or "plain" not in names:
        raise SystemExit(f"--variants must name 'plain' and only {list(VARIANTS)}, got {bad or names}")
    hw = hardware()
    print(f"# {hw['device']} x{hw['n_devices']}, JAX {hw['jax']}, config {args.config}, {args.updates} updates per chunk")
    rows = {v: measure(args.config, VARIANTS[v], args.updates, args.repeats) for v in names}
    base = rows["plain"]
    print(f"{'variant':28s} {'env steps/s':>12s} {'vs plain':>9s} {'first call s':>13s}")
    for v, r in rows.items():
        r["ratio"] = r["env_steps_per_s"] / base["env_steps_per_s"]
        print(f"{v:28s} {r['env_steps_per_s']:12,.0f} {r['ratio']:8.2f}x {r['init_s']:13.1f}")
    result = {"hardware": hw, "config": args.config, "rows": rows}
    if args.out:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
