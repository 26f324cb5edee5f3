"""Where a trained policy's untangled episodes lose their work: every process left unfinished at
the end of an evaluation episode without an entanglement event, sorted into one of four kinds.

Runs one seed's deterministic policy from a run directory (its last checkpoint) on the run's
fixed evaluation layouts, records the episodes, and for each unfinished process of an untangled
episode takes the task's arm at the window's end (the last ``--last`` control steps):

  waiting  no arm assigned (the process waits for its latency or for a free arm);
  working  the arm held its tip within tolerance on more than 10 % of those steps;
  near     it did not, and the tip ended within 2 tolerances (m) of the target;
  far      it did not, and the tip ended farther away.

For near and far it also reports the tip's mean speed over those steps (mm/s), the arm's
smallest surface gap to another arm and to an obstacle at the end (mm), and whether the target
lies nearer another arm's mount than the arm's own (a neighbour-sector target), all in the
JSON (``--out``). docs/training.md quotes it for the one-hour policy; tests/test_unfinished.py
checks the sorting on constructed episodes.

    python bench/unfinished.py --checkpoint RUN --episodes 64 [--seed-index 0] [--layer] [--out unfinished.json]
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.common import hardware, write_json  # noqa: E402
from tamarl_jax.envs.arms_env import eval_layouts  # noqa: E402
from tamarl_jax.train.evaluate import _episode_fn, _policy, _schedule  # noqa: E402
from tamarl_jax.train import sharding as shd  # noqa: E402
from tamarl_jax.train.programs import host  # noqa: E402
from tamarl_jax.train.runner import restore_run  # noqa: E402

WORKING_SHARE = 0.1  # share of the last steps with the tip held within tolerance that counts as being worked
NEAR_TOLERANCES = 2.0  # a tip within this many tolerances of its target at the end is "near"


def record_episodes(directory: str, n_episodes: int, seed_index: int, layer: bool, fields, eval_seed=None):
    """(env, layouts, final metrics, per-step records ``fields(pipeline states)``, the
    checkpoint's update) of seed ``seed_index``'s deterministic policy from the last checkpoint in
    ``directory`` on ``n_episodes`` evaluation layouts (of ``eval_seed``, default the run's),
    behind the run's own active safety layer where ``layer``, all as numpy arrays with the episode
    axis first. bench/tangles.py records its episodes with it too."""
    _, step, mcfg, rcfg, b, state = restore_run(directory)
    if not 0 <= seed_index < rcfg.seeds:
        raise SystemExit(f"--seed-index must be in [0, {rcfg.seeds - 1}] for this run, got {seed_index}")
    params = jax.tree.map(lambda x: x[seed_index], shd.on_one_device(state.params))
    trainer, env = b.trainer, b.trainer.env
    seed = rcfg.eval_seed if eval_seed is None else eval_seed
    layouts = eval_layouts(env, n_episodes, seed)
    ep_keys = jax.random.split(jax.random.PRNGKey(seed + 1), n_episodes)
    safety = mcfg.safety if layer and mcfg.safety.mode == "active" else None
    episode = _episode_fn(env, _policy(trainer), layouts, ep_keys, safety, _schedule(trainer), trainer.hold,
                          trainer.action_filter)

    def one(layout, key):
        metrics, ps = episode((params, jnp.bool_(False)), layout, key)
        return metrics, fields(ps)

    metrics, steps = jax.jit(jax.vmap(one))(layouts, ep_keys)
    return env, host(layouts), host(metrics), host(steps), step


def record(directory: str, n_episodes: int, seed_index: int, layer: bool = False):
    """``record_episodes`` with the fields the sorting reads."""
    return record_episodes(directory, n_episodes, seed_index, layer, lambda ps: dict(
        current=ps.tasks.current, assignment=ps.tasks.assignment, dist=ps.dist, x=ps.rod.x, v=ps.rod.v))


def classify(env, layouts, metrics, steps, last: int) -> list[dict]:
    """One record per unfinished process of every untangled, incomplete episode (see the module
    docstring for the kinds and the units)."""
    n_proc = np.asarray(env.spec.n_processes)
    tol, r = env.cfg.target_tolerance, env.p.radius
    out = []
    for i in np.nonzero((metrics["completion_rate"] < 1.0) & (metrics["episode_entangled"] <= 0))[0]:
        current, assignment, dist = steps["current"][i], steps["assignment"][i], steps["dist"][i]
        x, v = steps["x"][i], steps["v"][i]
        for k in np.nonzero(current[-1] < n_proc)[0]:
            rec = {"episode": int(i), "task": int(k)}
            arms = np.nonzero(assignment[-1] == k)[0]
            if not len(arms):
                out.append({**rec, "kind": "waiting"})
                continue
            a = int(arms[0])
            held = (assignment[-last:, a] == k) & (dist[-last:, a] <= tol)
            rec.update(arm=a, tip_distance_m=float(dist[-1, a]))
            if held.mean() > WORKING_SHARE:
                out.append({**rec, "kind": "working"})
                continue
            others = np.delete(x[-1], a, axis=0).reshape(-1, 3)
            gap_arm = np.min(np.linalg.norm(x[-1, a][:, None] - others[None], axis=-1)) - 2 * r
            ob = layouts.obstacles
            centre, radius, active = (np.asarray(getattr(ob, f))[i] for f in ("center", "radius", "active"))
            gap_ob = np.linalg.norm(x[-1, a][:, None] - centre[None], axis=-1) - radius[None] - r
            gap_ob = float(np.min(np.where(active[None], gap_ob, np.inf)))
            mounts = np.asarray(layouts.mounts)[i]
            horiz = np.linalg.norm((np.asarray(layouts.targets)[i][k] - mounts)[:, :2], axis=-1)
            out.append({**rec, "kind": "near" if dist[-1, a] <= NEAR_TOLERANCES * tol else "far",
                        "tip_speed_mm_s": float(1000 * np.linalg.norm(v[-last:, a, -1], axis=-1).mean()),
                        "gap_to_arm_mm": float(1000 * gap_arm), "gap_to_obstacle_mm": 1000 * gap_ob,
                        "neighbour_sector": bool(np.argmin(horiz) != a)})
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a run directory of tamarl train")
    ap.add_argument("--episodes", type=int, default=64, help="evaluation layouts (the run's evaluation seed)")
    ap.add_argument("--seed-index", type=int, default=0, help="which of the run's seeds to evaluate")
    ap.add_argument("--last", type=int, default=80, help="control steps at the window's end that are examined")
    ap.add_argument("--layer", action="store_true", help="evaluate behind the run's own (active) safety layer")
    ap.add_argument("--out", default=None, help="JSON file for the records and the summary")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.last < 1:
        raise SystemExit("--episodes and --last must be at least 1")
    env, layouts, metrics, steps, step = record(args.checkpoint, args.episodes, args.seed_index, args.layer)
    recs = classify(env, layouts, metrics, steps, args.last)
    stuck = [r for r in recs if r["kind"] in ("near", "far")]
    summary = {kind: sum(r["kind"] == kind for r in recs) for kind in ("waiting", "working", "near", "far")}
    summary.update(
        incomplete_untangled_episodes=len({r["episode"] for r in recs}),
        episodes=args.episodes, checkpoint_step=int(step), unfinished=len(recs),
        neighbour_sector=sum(r["neighbour_sector"] for r in stuck),
        within_10mm_of_an_arm=sum(r["gap_to_arm_mm"] <= 10.0 for r in stuck),
        within_10mm_of_an_obstacle=sum(r["gap_to_obstacle_mm"] <= 10.0 for r in stuck))
    if stuck:
        speeds = [r["tip_speed_mm_s"] for r in stuck]
        summary.update(tip_speed_mm_s_min=min(speeds), tip_speed_mm_s_max=max(speeds))
    print(f"# unfinished processes of untangled episodes, seed {args.seed_index}, {args.episodes} layouts, "
          f"JAX {jax.__version__}, {hardware()['device']}")
    for r in recs:
        extra = "" if r["kind"] not in ("near", "far") else (
            f"  d {r['tip_distance_m']:.3f} m  tip {r['tip_speed_mm_s']:.0f} mm/s  gap arm {r['gap_to_arm_mm']:.1f} mm"
            f"  gap obstacle {r['gap_to_obstacle_mm']:.0f} mm  neighbour sector {int(r['neighbour_sector'])}")
        print(f"episode {r['episode']:3d} task {r['task']} {r['kind']:8s}{extra}")
    print(summary)
    result = {"hardware": hardware(), "summary": summary, "records": recs}
    if args.out:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
