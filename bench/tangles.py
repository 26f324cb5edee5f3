"""When a trained policy tangles: every entanglement event of its evaluation episodes, with the
phase each arm of the tangled pair was in when it happened.

Runs one seed's deterministic policy from a run directory (its last checkpoint) on the run's
fixed evaluation layouts (behind the run's own safety layer with ``--layer``), records the
episodes, and for each entanglement event (a step at which the episode's entanglement flag
rises) takes the pair of largest |Lk| at that step and sorts each of its two arms into one phase:

  approach  a process is assigned to the arm and its tip is not yet within tolerance;
  holding   a process is assigned and the tip is within tolerance (the work counts);
  released  no process is assigned, and the arm had one within the last ``--window`` control
            steps (a process ended or was taken away: the arm is leaving its work point);
  idle      no process is assigned, nor was one in that window (an idle arm drifting).

The pair's phase is the two arms' phases, sorted ("approach+idle"). The summary counts events
per arm phase and per pair phase, and the JSON (``--out``) holds one record per event: episode,
control step, pair, |Lk|, the phases, and the tip speeds.
tests/test_tangles.py checks the sorting on constructed episodes.

    python bench/tangles.py --checkpoint RUN --episodes 64 [--seed-index 0] [--layer] [--out tangles.json]
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.common import hardware, write_json  # noqa: E402
from bench.unfinished import record_episodes  # noqa: E402

PHASES = ("approach", "holding", "released", "idle")


def record(directory: str, n_episodes: int, seed_index: int, layer: bool, eval_seed=None):
    """(env, final metrics, per-step records) of seed ``seed_index``'s deterministic policy
    (``bench.unfinished.record_episodes``)."""
    env, _, metrics, steps, _ = record_episodes(directory, n_episodes, seed_index, layer, lambda ps: dict(
        entangled=ps.topo.entangled, lk=ps.topo.lk, assignment=ps.tasks.assignment, held=ps.held, dist=ps.dist,
        tip_v=ps.rod.v[:, :, -1]), eval_seed)
    return env, metrics, steps


def arm_phase(assignment: np.ndarray, dist: np.ndarray, tol: float, t: int, arm: int, window: int) -> str:
    """The phase of ``arm`` at control step ``t`` from the episode's assignments (T, N) and
    tip-target distances (T, N) (see the module docstring)."""
    if assignment[t, arm] >= 0:
        return "holding" if dist[t, arm] <= tol else "approach"
    past = assignment[max(0, t - window):t, arm]
    return "released" if np.any(past >= 0) else "idle"


def events(env, metrics, steps, window: int) -> list[dict]:
    """One record per entanglement event of every episode."""
    tol = env.cfg.target_tolerance
    out = []
    for i in range(len(metrics["episode_entangled"])):
        ent = steps["entangled"][i].astype(bool)
        rising = np.nonzero(ent & ~np.concatenate([[False], ent[:-1]]))[0]
        for t in rising:
            lk = np.abs(steps["lk"][i][t])
            np.fill_diagonal(lk, 0.0)
            j, k = np.unravel_index(np.argmax(lk), lk.shape)
            j, k = int(min(j, k)), int(max(j, k))
            phases = [arm_phase(steps["assignment"][i], steps["dist"][i], tol, int(t), a, window) for a in (j, k)]
            speed = 1000 * np.linalg.norm(steps["tip_v"][i][t], axis=-1)
            out.append({"episode": i, "step": int(t), "pair": [j, k], "abs_lk": float(lk[j, k]),
                        "phases": phases, "pair_phase": "+".join(sorted(phases)),
                        "tip_speed_mm_s": [float(speed[j]), float(speed[k])]})
    return out


def summarise(recs: list[dict]) -> dict:
    arm = collections.Counter(p for r in recs for p in r["phases"])
    pair = collections.Counter(r["pair_phase"] for r in recs)
    return {"events": len(recs), "arm_phase": {p: arm.get(p, 0) for p in PHASES}, "pair_phase": dict(pair.most_common())}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a run directory of tamarl train")
    ap.add_argument("--episodes", type=int, default=64, help="evaluation layouts")
    ap.add_argument("--eval-seed", type=int, default=None, help="layout seed (default: the run's evaluation seed)")
    ap.add_argument("--seed-index", type=int, default=0, help="which of the run's seeds to evaluate")
    ap.add_argument("--window", type=int, default=20, help="control steps after a process within which an arm is 'released'")
    ap.add_argument("--layer", action="store_true", help="evaluate behind the run's own (active) safety layer")
    ap.add_argument("--out", default=None, help="JSON file for the records and the summary")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.window < 1:
        raise SystemExit("--episodes and --window must be at least 1")
    env, metrics, steps = record(args.checkpoint, args.episodes, args.seed_index, args.layer, args.eval_seed)
    recs = events(env, metrics, steps, args.window)
    summary = summarise(recs)
    summary.update(episodes=args.episodes, tangled_episodes=int(np.sum(metrics["episode_entangled"] > 0)),
                   completion=float(np.mean(metrics["completion_rate"])))
    print(f"# entanglement events, seed {args.seed_index}, {args.episodes} layouts, JAX {jax.__version__}, "
          f"{hardware()['device']}")
    for r in recs:
        print(f"episode {r['episode']:3d} step {r['step']:4d} pair {r['pair']} |Lk| {r['abs_lk']:.2f}  {r['pair_phase']}")
    print(summary)
    result = {"hardware": hardware(), "summary": summary, "records": recs}
    if args.out:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
