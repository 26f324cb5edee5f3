"""Confidence intervals over training seeds: rliable's stratified bootstrap (Agarwal et al.,
2021) of the mean of per-seed scores.

A score matrix is (runs, tasks): one row per training seed, one column per scenario (a single
column when one scenario is compared). The stratified bootstrap resamples the runs of each task
independently, with replacement; the interval is the percentile interval of the resampled mean
over runs and tasks.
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
