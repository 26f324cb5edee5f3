"""Confidence intervals over training seeds: rliable's stratified bootstrap (Agarwal et al.,
2021) of the mean of per-seed scores.

A score matrix is (runs, tasks): one row per training seed, one column per scenario (a single
column when one scenario is compared). The stratified bootstrap resamples the runs of each task
independently, with replacement; the interval is the percentile interval of the resampled mean
over runs and tasks.

``mean_ci`` calls rliable and serves the reported figures (final metrics, evaluation points).
``column_mean_ci`` is the same percentile bootstrap of one task, written out in NumPy for many
columns at once (a training curve's thousands of updates, where one rliable call per update
took minutes); it shares its resamples across the columns that have the same seeds.
"""

from __future__ import annotations

import warnings

import numpy as np


def mean_ci(scores, reps: int = 20_000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(mean, lower, upper) of ``scores`` ((runs,) or (runs, tasks)) with the ``confidence``
    stratified-bootstrap percentile interval of the mean, ``reps`` resamples, seeded."""
    from rliable import library as rly
    from rliable import metrics

    s = np.asarray(scores, np.float64)
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or s.shape[0] < 1 or not np.all(np.isfinite(s)):
        raise ValueError(f"scores must be a finite (runs,) or (runs, tasks) array, got shape {s.shape}")
    if s.shape[0] == 1:
        m = float(s.mean())
        return m, m, m
    # rliable draws part of its resampling from NumPy's global generator besides the RandomState
    # it is given: seed that too, for this call only, so the interval depends on ``seed`` alone
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch (under rliable) deprecates the RandomState that rliable passes
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            point, interval = rly.get_interval_estimates(
                {"x": s}, lambda x: np.array([metrics.aggregate_mean(x)]), reps=reps,
                confidence_interval_size=confidence, random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def column_mean_ci(values, reps: int = 2_000, confidence: float = 0.95, seed: int = 0,
                   block: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, lower, upper), each (U,), of every column of ``values`` (S runs, U columns): the
    mean over the column's finite entries and the ``confidence`` percentile-bootstrap interval of
    that mean, ``reps`` resamples of those runs with replacement (the single-task case of
    ``mean_ci``), seeded by ``seed`` and the number of finite entries. A column with one finite
    entry has no width; one with none is NaN. Columns are processed ``block`` at a time (memory
    ``reps`` x ``block`` x S floats)."""
    v = np.asarray(values, np.float64)
    if v.ndim != 2:
        raise ValueError(f"values must be a (runs, columns) array, got shape {v.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if reps < 1 or block < 1:
        raise ValueError(f"reps and block must be >= 1, got {reps} and {block}")
    ok = np.isfinite(v)
    out = np.full((3, v.shape[1]), np.nan)
    q = 100.0 * np.array([(1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0])
    patterns, inverse = np.unique(ok.T, axis=0, return_inverse=True)
    for p, mask in enumerate(patterns):
        k = int(mask.sum())
        cols = np.flatnonzero(inverse.reshape(-1) == p)
        if k == 0:
            continue
        sub = v[mask][:, cols]  # (k, C)
        out[0, cols] = sub.mean(0)
        if k == 1:
            out[1, cols] = out[2, cols] = sub[0]
            continue
        # one set of resamples for every column with these runs, drawn from (seed, k) alone: a
        # column's band depends on its own finite values, not on the other columns
        idx = np.random.default_rng([seed, k]).integers(0, k, (reps, k))
        for b in range(0, len(cols), block):
            means = sub[:, b:b + block][idx].mean(1)  # (reps, C_block)
            out[1:, cols[b:b + block]] = np.percentile(means, q, axis=0)
    return out[0], out[1], out[2]
