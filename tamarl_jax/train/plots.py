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

    updates = sorted({r["update"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    val = np.full((len(seeds), len(updates)), np.nan)
    steps = np.zeros(len(updates))
    ui = {u: i for i, u in enumerate(updates)}
    for r in rows:
        val[seeds.index(r["seed"]), ui[r["update"]]] = r[key]
        steps[ui[r["update"]]] = r["env_steps"]
    ok = ~np.all(np.isnan(val), axis=0)
    with np.errstate(all="ignore"):
        mean = np.nanmean(val[:, ok], axis=0)
        std = np.nanstd(val[:, ok], axis=0)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.plot(steps[ok], mean, label=f"mean of {len(seeds)} seeds")
    ax.fill_between(steps[ok], mean - std, mean + std, alpha=0.3, label="+- 1 std")
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel(key)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
