"""Result files of a run: per-update CSV, JSON summary, reward curve across seeds."""

from __future__ import annotations

import csv
import json

import numpy as np


def write_csv(path: str, rows: list[dict]) -> None:
    """One row per (update, seed) with every logged metric."""
    if not rows:
        return
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def write_json(path: str, payload: dict) -> None:
    with open(path, "w") as f:
        json.dump(payload, f, indent=2, allow_nan=True)


def reward_curve(path: str, rows: list[dict], key: str = "episode_return", title: str = "") -> None:
    """PNG of ``key`` against env steps: mean across seeds +- one std (NaN entries, updates
    in which no episode ended, are skipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, mean, std = _per_update(rows, key)
    n_seeds = len({int(r["seed"]) for r in rows})
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.plot(x, mean, label=f"mean of {n_seeds} seeds")
    ax.fill_between(x, mean - std, mean + std, alpha=0.3, label="+- 1 std")
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel(key)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _read_csv(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _seed_matrix(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps (U,), values (S, U) of ``key`` per seed and update, NaN where missing), over the
    updates where some seed has a finite value."""
    updates = sorted({int(r["update"]) for r in rows})
    ui = {u: i for i, u in enumerate(updates)}
    seeds = sorted({int(r["seed"]) for r in rows})
    val = np.full((len(seeds), len(updates)), np.nan)
    steps = np.zeros(len(updates))
    for r in rows:
        val[seeds.index(int(r["seed"])), ui[int(r["update"])]] = float(r[key])
        steps[ui[int(r["update"])]] = float(r["env_steps"])
    ok = np.isfinite(val).any(axis=0)
    return steps[ok], val[:, ok]


def _per_update(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean over seeds, std over seeds) of ``key`` per update, NaN-aware."""
    steps, val = _seed_matrix(rows, key)
    with np.errstate(all="ignore"):
        return steps, np.nanmean(val, 0), np.nanstd(val, 0)


def _per_update_ci(rows: list[dict], key: str, reps: int = 2_000) -> tuple[np.ndarray, ...]:
    """(env steps, mean over seeds, lower, upper 95 % bootstrap bounds over seeds) of ``key`` per
    update, over the seeds with a finite value at that update."""
    from tamarl_jax.train.stats import column_mean_ci

    steps, val = _seed_matrix(rows, key)
    return (steps, *column_mean_ci(val, reps=reps))


def read_evals(path: str) -> list[dict]:
    """The evaluations of a run's evals.csv, in order: {"update", "env_steps", metric: [value per
    seed]}. The file holds one row per (update, seed); files of earlier versions, with one row per
    update and the per-seed values as JSON lists, read the same."""
    rows = _read_csv(path)
    if rows and "seed" not in rows[0]:
        return [{k: (json.loads(v) if v.startswith("[") else float(v)) for k, v in r.items()} for r in rows]
    out: dict[int, dict] = {}
    for r in rows:
        e = out.setdefault(int(r["update"]), {"update": int(r["update"]), "env_steps": float(r["env_steps"])})
        for k, v in r.items():
            if k not in ("update", "env_steps", "seed"):
                e.setdefault(k, []).append(float(v))
    return [out[u] for u in sorted(out)]


FINAL_METRICS = (("completion_rate", "completion"), ("entanglement_rate", "entanglement"), ("idle_rate", "idle"))


def compare_runs(path: str, run_dirs: list[str], labels: list[str] | None = None) -> dict:
    """PNG comparing training runs (directories written by ``run_training``): the full-reward
    return of the training episodes (``episode_return_eval``: the same reward for every method,
    topological penalty included, so runs with and without ``topology_reward`` compare) and the
    evaluation completion rate [%] against env steps per seed, each the mean over seeds with its
    95 % stratified-bootstrap confidence band; bars of the final evaluation's completion,
    entanglement and idle rates [%] and reward with their intervals. Returns, per label, the
    final evaluation's {metric: mean} and {metric + "_ci": [lower, upper]} for completion_rate,
    entanglement_rate, idle_rate and eval_reward, and the seed count."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tamarl_jax.train.stats import mean_ci

    labels = labels or [os.path.basename(os.path.normpath(d)) for d in run_dirs]
    if len(labels) != len(run_dirs):
        raise ValueError(f"labels: {len(labels)} given for {len(run_dirs)} run directories")
    fig, ((a1, a2), (a3, a4)) = plt.subplots(2, 2, figsize=(11, 8), dpi=100)
    summary = {}
    width = 0.8 / len(run_dirs)
    for i, (d, lab) in enumerate(zip(run_dirs, labels)):
        for f in ("metrics.csv", "evals.csv"):
            if not os.path.exists(os.path.join(d, f)):
                raise FileNotFoundError(f"{d}: no {f} (not a finished tamarl train output directory)")
        x, m, lo, hi = _per_update_ci(_read_csv(os.path.join(d, "metrics.csv")), "episode_return_eval")
        (line,) = a1.plot(x, m, label=lab)
        color = line.get_color()
        a1.fill_between(x, lo, hi, alpha=0.25, color=color)
        ev = read_evals(os.path.join(d, "evals.csv"))
        xs = np.array([float(e["env_steps"]) for e in ev])
        comp = np.array([mean_ci(e["completion_rate"], reps=2_000) for e in ev]).reshape(-1, 3)
        a2.plot(xs, comp[:, 0], marker="o", label=lab, color=color)
        a2.fill_between(xs, comp[:, 1], comp[:, 2], alpha=0.25, color=color)
        last = ev[-1]
        res = {"seeds": len(last["completion_rate"])}
        for k in [k for k, _ in FINAL_METRICS] + ["eval_reward"]:
            mk, lk, hk = mean_ci(last[k])
            res[k], res[k + "_ci"] = mk, [lk, hk]
        summary[lab] = res
        pos = np.arange(len(FINAL_METRICS)) + (i - (len(run_dirs) - 1) / 2) * width
        means = np.array([res[k] for k, _ in FINAL_METRICS])
        err = np.abs(np.array([res[k + "_ci"] for k, _ in FINAL_METRICS]).T - means)
        a3.bar(pos, means, width, yerr=err, capsize=3, label=lab, color=color)
        a4.bar([i], [res["eval_reward"]], 0.6, yerr=np.abs(np.array(res["eval_reward_ci"])[:, None] - res["eval_reward"]),
               capsize=3, label=lab, color=color)
    a1.set_xlabel("env steps per seed")
    a1.set_ylabel("episode return, full reward")
    a1.set_title("training episodes (mean, 95 % CI over seeds)")
    a2.set_xlabel("env steps per seed")
    a2.set_ylabel("task completion [%]")
    a2.set_title("evaluation on fixed layouts (deterministic policy)")
    a3.set_xticks(np.arange(len(FINAL_METRICS)), [t for _, t in FINAL_METRICS])
    a3.set_ylabel("% (episodes; processes; arm-steps)")
    a3.set_title("final evaluation (mean, 95 % CI over seeds)")
    # the run labels would overlap side by side: more than 3, or about 60 characters together
    slant = len(labels) > 3 or sum(map(len, labels)) > 60
    a4.set_xticks(np.arange(len(labels)), labels, rotation=25 if slant else 0, ha="right" if slant else "center")
    a4.set_ylabel("evaluation reward (full)")
    a4.set_title("final evaluation reward")
    for a in (a1, a2, a3):
        a.legend()
    for a in (a1, a2, a3, a4):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return summary
