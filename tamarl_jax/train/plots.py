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


def _per_update(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean over seeds, std over seeds) of ``key`` per update, NaN-aware."""
    updates = sorted({int(r["update"]) for r in rows})
    ui = {u: i for i, u in enumerate(updates)}
    seeds = sorted({int(r["seed"]) for r in rows})
    val = np.full((len(seeds), len(updates)), np.nan)
    steps = np.zeros(len(updates))
    for r in rows:
        val[seeds.index(int(r["seed"])), ui[int(r["update"])]] = float(r[key])
        steps[ui[int(r["update"])]] = float(r["env_steps"])
    ok = ~np.all(np.isnan(val), axis=0)
    with np.errstate(all="ignore"):
        return steps[ok], np.nanmean(val[:, ok], 0), np.nanstd(val[:, ok], 0)


def compare_runs(path: str, run_dirs: list[str], labels: list[str] | None = None) -> dict:
    """PNG comparing training runs (directories written by ``run_training``): the full-reward
    return of the training episodes (``episode_return_eval``: the same reward for every method,
    topological penalty included, so runs with and without ``topology_reward`` compare) and the
    evaluation completion rate [%] against env steps per seed, mean +- one std over seeds.
    Returns, per label, the final evaluation means (completion %, reward, entanglement %)."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or [os.path.basename(os.path.normpath(d)) for d in run_dirs]
    if len(labels) != len(run_dirs):
        raise ValueError(f"labels: {len(labels)} given for {len(run_dirs)} run directories")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    summary = {}
    for d, lab in zip(run_dirs, labels):
        for f in ("metrics.csv", "evals.csv"):
            if not os.path.exists(os.path.join(d, f)):
                raise FileNotFoundError(f"{d}: no {f} (not a finished tamarl train output directory)")
        x, m, s = _per_update(_read_csv(os.path.join(d, "metrics.csv")), "episode_return_eval")
        (line,) = a1.plot(x, m, label=lab)
        a1.fill_between(x, m - s, m + s, alpha=0.25, color=line.get_color())
        ev = _read_csv(os.path.join(d, "evals.csv"))
        xs = np.array([float(e["env_steps"]) for e in ev])
        comp = np.array([json.loads(e["completion_rate"]) for e in ev], float)
        cm, cs = comp.mean(1), comp.std(1)
        a2.errorbar(xs, cm, yerr=cs, marker="o", capsize=3, label=lab, color=line.get_color())
        last = ev[-1]
        summary[lab] = {k: float(np.mean(json.loads(last[k]))) for k in ("completion_rate", "eval_reward",
                                                                       "entanglement_rate")}
    a1.set_xlabel("env steps per seed")
    a1.set_ylabel("episode return, full reward")
    a1.set_title("training episodes (mean +- std over seeds)")
    a2.set_xlabel("env steps per seed")
    a2.set_ylabel("task completion [%]")
    a2.set_title("evaluation on fixed layouts")
    for a in (a1, a2):
        a.legend()
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return summary
