"""Learning at equal env steps for variants of one training config (a hyperparameter sweep).

Each variant is the config with some fields replaced, written as ``tamarl train``'s dotted
overrides and parsed by the same code (``run.<name>``, ``scheduler.<name>``, ``safety.<name>``,
``env.<path>``; a bare name is a field of the algorithm's own section, ``mappo`` or
``offpolicy``; values parsed as YAML; ``algo=<name>`` switches the algorithm, its section of the
config file then applying), trained for ``--steps`` env steps per seed with the same seeds, and
evaluated every ``--eval-every`` updates on the config's fixed layouts. Prints the
deterministic and stochastic evaluation completion and entanglement of every variant at
every evaluation, with the throughput, and writes them as JSON (``--out``) and CSV
(``--csv``). The first variant is the reference: the table gives each variant's final
completion minus the reference's. Runs unchanged on CPU or GPU; on a GPU the config's shape (for
the CPU config: 2 seeds x 64 envs) runs many times faster than on the CPU, so the sweep answers
which settings learn fastest per env step at the CPU's shape.

    python bench/sweep.py --config simple --steps 400000 --eval-every 50 \\
        --variants "base;init_log_std=-1;lr=1e-3;epochs=8;ent_coef=0.01" --out sweep.json
    python bench/sweep.py --config simple --steps 51200 --eval-every 0 \\
        --variants "algo=ta_mappo;algo=maddpg;algo=masac;algo=ta_masac" --out algos.json
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from bench.common import hardware, write_json
from tamarl_jax.algos import registry
from tamarl_jax.train import load_config, run_training


def split_top(text: str) -> list[str]:
    """``text`` split at the commas outside brackets ("a=1,hidden=[64,64]" -> two parts)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return parts + [cur]


def parse_variant(text: str, config: str):
    """(name, algorithm config, RunConfig) of one ``field=value,...`` variant ("base": unchanged):
    ``config`` with the parts applied as the CLI's dotted overrides (``train.config``), a bare
    field name standing for the algorithm's own section (``lr=1e-3`` is ``mappo.lr=1e-3`` for
    the on-policy algorithms), ``algo=<name>`` switching the algorithm first, ``scenario=<name>``
    the scenario."""
    parts = [p.strip() for p in split_top(text) if p.strip() and p.strip() != "base"]
    algo = next((p.split("=", 1)[1].strip() for p in parts if p.startswith("algo=")), None)
    section = registry.config_section(algo or load_config(config)[0].algo)
    top = lambda p: p.split("=", 1)[0].strip() in ("algo", "scenario") or "." in p.split("=", 1)[0]
    dotted = [p if top(p) else f"{section}.{p}" for p in parts]
    try:
        mcfg, rcfg = load_config(config, overrides=dotted)
    except ValueError as e:
        raise SystemExit(f"--variants {text!r}: {e}") from None
    return text.strip() or "base", mcfg, rcfg


def _safety_text(c: dict) -> str:
    """The safety layer's intervention (det. / sto.) and backup rates of an evaluation row, where
    it ran."""
    if not np.isfinite(c["intervention_det"]):
        return ""
    return (f"  intervention det {c['intervention_det']:.1f}% sto {c['intervention_sto']:.1f}%"
            f"  backup det {c['backup_det']:.1f}%")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="simple", help="training YAML path or shipped config name")
    ap.add_argument("--variants", default="base", help="';'-separated variants, each 'field=value,...' or 'base'")
    ap.add_argument("--steps", type=int, default=400_000, help="env steps per seed of every variant")
    ap.add_argument("--eval-every", type=int, default=50, help="updates between evaluations (0: the final one only)")
    ap.add_argument("--seeds", type=int, default=0, help="seeds trained together (0: the config's)")
    ap.add_argument("--max-wall-s", type=float, default=0.0,
                    help="wall budget of each variant, compile included (0: none); a variant it stops is "
                         "evaluated where it stopped and reported with the env steps it reached")
    ap.add_argument("--out", help="write results JSON here")
    ap.add_argument("--csv", help="write one row per variant and evaluation here")
    args = ap.parse_args(argv)
    rcfg0 = load_config(args.config)[1]
    if rcfg0.devices == "auto":  # before hardware() starts JAX's backends
        from tamarl_jax.train.sharding import request_host_devices

        request_host_devices()
    hw = hardware()
    print(f"hardware: {hw}")
    rows, runs = [], []
    for text in [v for v in args.variants.split(";") if v.strip()]:
        name, mcfg, rcfg = parse_variant(text, args.config)
        per_update = mcfg.env_steps_per_update
        updates = -(-args.steps // per_update)
        mcfg = dataclasses.replace(mcfg, num_updates=updates)
        rcfg = dataclasses.replace(rcfg, eval_every=args.eval_every, gif=False, max_wall_s=args.max_wall_s,
                                   seeds=args.seeds or rcfg.seeds)
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="sweep-") as out:
            res = run_training(mcfg, rcfg, out, log=lambda s: None)
            with open(os.path.join(out, "evals.csv")) as f:
                evals = list(csv.DictReader(f))
        wall = time.perf_counter() - t0
        by_update = {}
        for e in evals:
            by_update.setdefault(int(e["update"]), []).append(e)
        curve = []
        for u, es in sorted(by_update.items()):
            mean = lambda k: float(np.mean([float(e[k]) for e in es]))
            # the safety layer's figures, where the evaluation ran it (NaN otherwise)
            opt = lambda k: mean(k) if all(e.get(k) not in (None, "") for e in es) else float("nan")
            curve.append({"variant": name, "update": u, "env_steps_per_seed": u * per_update,
                          "completion_det": mean("completion_rate"), "completion_sto": mean("stochastic_completion_rate"),
                          "entangled_det": mean("entanglement_rate"), "entangled_sto": mean("stochastic_entanglement_rate"),
                          "idle_det": mean("idle_rate"), "reward_det": mean("eval_reward"),
                          "intervention_det": opt("intervention_rate"), "intervention_sto": opt("stochastic_intervention_rate"),
                          "backup_det": opt("backup_rate"),
                          "completion_det_seeds": " ".join(f"{float(e['completion_rate']):.1f}" for e in es)})
        rows.extend(curve)
        done = int(res.get("updates", updates))
        stopped = f" (stopped by --max-wall-s after {done} of {updates})" if done < updates else ""
        runs.append({"variant": name, "updates": done, "planned_updates": updates, "wall_s": wall, "final": curve[-1]})
        print(f"{name}: {done} updates{stopped}, {wall:.0f} s in all ({rcfg.seeds * done * per_update / wall:,.0f} env "
              f"steps/s with evaluations and compile)", flush=True)
        for c in curve:
            print(f"  update {c['update']:5d} ({c['env_steps_per_seed']:>9,} env steps/seed): completion det "
                  f"{c['completion_det']:5.1f}%  sto {c['completion_sto']:5.1f}%  entangled det {c['entangled_det']:5.1f}%  "
                  f"sto {c['entangled_sto']:5.1f}%  idle det {c['idle_det']:5.1f}%" + _safety_text(c), flush=True)
    ref = runs[0]["final"]
    print(f"final evaluation, against the first variant ({runs[0]['variant']}):")
    for r in runs:
        f = r["final"]
        print(f"  {r['variant']:40s} completion det {f['completion_det']:5.1f}% ({f['completion_det'] - ref['completion_det']:+5.1f})"
              f"  sto {f['completion_sto']:5.1f}% ({f['completion_sto'] - ref['completion_sto']:+5.1f})  entangled det "
              f"{f['entangled_det']:5.1f}%  idle det {f['idle_det']:5.1f}%  per seed {f['completion_det_seeds']}"
              + _safety_text(f))
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    write_json(args.out, {"hardware": hw, "args": vars(args), "runs": runs, "curves": rows})


if __name__ == "__main__":
    main()
