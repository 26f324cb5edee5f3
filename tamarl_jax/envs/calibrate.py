"""Calibration of the WARNING status on data: per-step topology traces of the scripted baselines
and, for candidate (tp_warning, c1), the SAFE share of a non-tangling controller's steps and the
lead time by which WARNING precedes each entanglement event of a tangling controller.

The status of a step is ENTANGLED when some pair is entangled (|Lk| >= lk_entangled, held until
it drops below lk_release), else WARNING when
TP = max|Lk| + tanh(|Br| / c1) >= tp_warning, else SAFE (topology.risk). The lead time of an event
(a step that is ENTANGLED after one that is not) is the length, in seconds, of the run of WARNING
steps right before it (0 when the step before was SAFE).

``python -m tamarl_jax.envs.calibrate --scenario simple --episodes 64`` prints the table and
writes JSON.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from tamarl_jax.envs.arms_env import eval_layouts
from tamarl_jax.envs.metrics import entangle_onsets
from tamarl_jax.envs.scripted import make_baseline


def traces(env, policy, n_episodes: int, seed: int) -> dict:
    """Per-step numpy traces (E, T) of a scripted ``policy`` on ``n_episodes`` evaluation layouts:
    ``lk`` max |Lk| over pairs, ``br`` |Br| (letters), ``ent`` I_entangled, ``valid`` steps up to
    and including the episode's first done."""
    layouts = eval_layouts(env, n_episodes, seed)
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), n_episodes)

    def episode(layout, key):
        s = env.reset_to(layout, key)

        def body(s, _):
            s2 = env.step(s, policy(s.pipeline_state))
            m = s2.metrics
            return s2, (m["max_abs_lk"], m["braid_length"], m["entangled"], s2.done)

        return jax.lax.scan(body, s, None, length=env.max_episode_steps)[1]

    lk, br, ent, done = map(np.asarray, jax.jit(jax.vmap(episode))(layouts, keys))
    t = np.arange(lk.shape[1])[None]
    first = np.where(done.any(1), done.argmax(1), lk.shape[1] - 1)
    return {"lk": lk, "br": br, "ent": ent > 0, "valid": t <= first[:, None]}


def warning_status(tr: dict, tp_warning: float, c1: float) -> np.ndarray:
    """(E, T) bool: step is WARNING or worse under (tp_warning, c1)."""
    return tr["ent"] | (tr["lk"] + np.tanh(tr["br"] / c1) >= tp_warning)


def lead_times(tr: dict, tp_warning: float, c1: float, dt: float) -> np.ndarray:
    """Lead time [s] of every entanglement event in the traces (see the module docstring)."""
    warn = warning_status(tr, tp_warning, c1)
    out = []
    for e in range(tr["ent"].shape[0]):
        ent, w, valid = tr["ent"][e], warn[e], tr["valid"][e]
        for t in np.nonzero(np.asarray(entangle_onsets(ent)) & valid)[0]:
            k = t
            while k > 0 and w[k - 1] and not ent[k - 1]:
                k -= 1
            out.append((t - k) * dt)
    return np.asarray(out)


def safe_share(tr: dict, tp_warning: float, c1: float) -> float:
    """Share of the valid steps of event-free episodes that are SAFE."""
    clean = ~np.any(tr["ent"] & tr["valid"], axis=1)
    mask = tr["valid"] & clean[:, None]
    return float(np.mean(~warning_status(tr, tp_warning, c1)[mask])) if mask.any() else float("nan")


def calibration_table(safe_tr: dict, tangle_tr: dict, dt: float, tp_values, c1_values, min_lead: float = 0.5):
    """Rows (tp_warning, c1, SAFE share of ``safe_tr``'s event-free episodes, share of
    ``tangle_tr``'s events with lead time >= ``min_lead`` s, median lead time s, events)."""
    rows = []
    for c1 in c1_values:
        for tp in tp_values:
            lead = lead_times(tangle_tr, tp, c1, dt)
            rows.append({"tp_warning": float(tp), "c1": float(c1), "safe_share": safe_share(safe_tr, tp, c1),
                         "lead_ok": float(np.mean(lead >= min_lead)) if lead.size else float("nan"),
                         "lead_median_s": float(np.median(lead)) if lead.size else float("nan"),
                         "events": int(lead.size)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="simple")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--out", default=None, help="write the table as JSON here")
    args = ap.parse_args(argv)
    env_b, blind = make_baseline("reach", args.scenario)
    env_a, aware = make_baseline("no_cross", args.scenario)
    tangle = traces(env_b, blind, args.episodes, args.seed)
    safe = traces(env_a, aware, args.episodes, args.seed)
    rows = calibration_table(safe, tangle, env_b.control_dt, np.round(np.arange(0.3, 1.31, 0.1), 2), (5.0, 10.0, 20.0))
    print(f"{args.scenario}: {args.episodes} layouts (seed {args.seed}); SAFE share on no_cross event-free episodes, "
          f"lead >= 0.5 s share on reach events")
    print(f"{'tp_warning':>10s} {'c1':>5s} {'safe':>6s} {'lead_ok':>8s} {'lead_med_s':>10s} {'events':>6s}")
    for r in rows:
        print(f"{r['tp_warning']:10.2f} {r['c1']:5.0f} {r['safe_share']:6.3f} {r['lead_ok']:8.3f} {r['lead_median_s']:10.2f} {r['events']:6d}")
    cfg = env_b.topo_cfg
    lead = lead_times(tangle, cfg.tp_warning, cfg.c1, env_b.control_dt)
    dist = {q: float(np.percentile(lead, q)) for q in (0, 10, 25, 50, 75, 90, 100)} if lead.size else {}
    print(f"scenario config (tp_warning {cfg.tp_warning}, c1 {cfg.c1}): SAFE share {safe_share(safe, cfg.tp_warning, cfg.c1):.3f}; "
          f"lead times of {lead.size} events [s], percentiles " + ", ".join(f"p{q} {v:.2f}" for q, v in dist.items()))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"scenario": args.scenario, "episodes": args.episodes, "seed": args.seed, "rows": rows,
                       "config": {"tp_warning": cfg.tp_warning, "c1": cfg.c1, "lead_times_s": lead.tolist()}}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
