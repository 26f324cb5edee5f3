"""Trained policies and the scripted controllers on held-out layouts, with 95 % intervals over
seeds: the benchmark behind the learning claims.

Each ``--group NAME=DIR[,DIR...]`` pools the seeds of one or more run directories of the same
config (seed sets trained as separate runs) and evaluates each run's last checkpoint through its
own evaluation safety layer (``tamarl eval``) on ``--episodes`` layouts of ``--layout-seed``,
deterministic and stochastic. ``--baselines`` adds scripted controllers on the same layouts:
``reach`` (blind), ``shape_check`` and ``no_cross`` (topology-aware scheduler rules), each
without a layer, and ``NAME+backup`` behind the backup stage at |Lk| 0.4. The table gives, per
group, the mean over seeds with rliable's stratified-bootstrap 95 % interval of completion and of
the tangled share (episodes with an entanglement event), for both policies; a scripted controller
is one deterministic figure.

    python bench/heldout.py --group "residual TA-MAPPO=runs/a,runs/b" --baselines reach,reach+backup \
        --episodes 64 --layout-seed 31337 --out heldout.json
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from bench.common import hardware, write_json
from tamarl_jax.safety import SafetyConfig
from tamarl_jax.train.evaluate import evaluate_scripted, summarize
from tamarl_jax.train.runner import evaluate_checkpoint
from tamarl_jax.train.stats import mean_ci

BACKUP = SafetyConfig(mode="active", constraint="none", backup_tau=0.4, eval_monitor=False)
KEYS = ("completion_rate", "entanglement_rate", "stochastic_completion_rate", "stochastic_entanglement_rate")


def group_scores(dirs: list[str], episodes: int, seed: int) -> dict:
    """{metric: per-seed values pooled over the runs} of the deterministic and stochastic policy."""
    out = {k: [] for k in KEYS}
    out["updates"], out["env_steps"] = [], []
    for d in dirs:
        res = evaluate_checkpoint(d, episodes, seed, log=lambda _: None)
        for k in KEYS:
            out[k] += [float(v) for v in np.atleast_1d(res[k])]
        out["updates"].append(int(res["update"]))
    return out


def baseline(name: str, scenario: str, episodes: int, seed: int) -> dict:
    from tamarl_jax.envs.scripted import make_baseline

    ctrl, _, layer = name.partition("+")
    env, policy = make_baseline(ctrl, scenario)
    m = summarize(evaluate_scripted(env, policy, episodes, seed, BACKUP if layer == "backup" else None))
    return {"completion_rate": float(m["completion_rate"][0]), "entanglement_rate": float(m["entanglement_rate"][0])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--group", action="append", default=[], help="NAME=DIR[,DIR...] (repeatable)")
    ap.add_argument("--baselines", default="", help="comma-separated: reach, shape_check, no_cross, each +backup")
    ap.add_argument("--scenario", default="simple", help="scenario of the baselines")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--layout-seed", type=int, required=True, help="a layout seed never used to choose anything")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    hw = hardware()
    print(f"# {hw['device']}, JAX {hw['jax']}: {args.episodes} layouts of seed {args.layout_seed}")
    rows = {}
    for g in args.group:
        name, _, dirs = g.partition("=")
        if not dirs:
            raise SystemExit(f"--group must be NAME=DIR[,DIR...], got {g!r}")
        sc = group_scores(dirs.split(","), args.episodes, args.layout_seed)
        row = {"seeds": len(sc["completion_rate"]), "per_seed": sc}
        for k in KEYS:
            row[k] = mean_ci(np.asarray(sc[k]))
        rows[name] = row
        fmt = lambda k: f"{row[k][0]:5.1f} [{row[k][1]:5.1f}, {row[k][2]:5.1f}]"
        print(f"{name:34s} {row['seeds']} seeds  det: completion {fmt('completion_rate')} % tangled "
              f"{fmt('entanglement_rate')} %   stoch: completion {fmt('stochastic_completion_rate')} % tangled "
              f"{fmt('stochastic_entanglement_rate')} %", flush=True)
    for b in [b for b in args.baselines.split(",") if b]:
        r = baseline(b, args.scenario, args.episodes, args.layout_seed)
        rows[b] = r
        print(f"{b:34s} scripted: completion {r['completion_rate']:5.1f} % tangled {r['entanglement_rate']:5.1f} %",
              flush=True)
    result = {"hardware": hw, "episodes": args.episodes, "layout_seed": args.layout_seed, "rows": rows}
    if args.out:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
