"""Seed confidence intervals (rliable's stratified bootstrap) against a percentile bootstrap
written out here, and their coverage on samples with a known mean."""

import numpy as np
import pytest

from tamarl_jax.train.stats import mean_ci


def _percentile_bootstrap(s, reps, rng):
    """Resample the runs of each task with replacement; percentile interval of the mean."""
    runs, tasks = s.shape
    means = np.empty(reps)
    for r in range(reps):
        idx = rng.integers(0, runs, (runs, tasks))
        means[r] = np.take_along_axis(s, idx, axis=0).mean()
    return np.percentile(means, [2.5, 97.5])


def test_interval_matches_a_written_out_stratified_bootstrap():
    rng = np.random.default_rng(3)
    s = rng.normal(50.0, 10.0, (6, 2))
    m, lo, hi = mean_ci(s, reps=20_000)
    ref_lo, ref_hi = _percentile_bootstrap(s, 20_000, np.random.default_rng(4))
    assert m == pytest.approx(s.mean())
    # both are Monte Carlo estimates of the same quantiles (measured: 0.3 % of the width apart)
    width = ref_hi - ref_lo
    assert abs(lo - ref_lo) < 0.01 * width and abs(hi - ref_hi) < 0.01 * width
    assert lo < m < hi
    # the same interval whatever NumPy's global generator did before, which it leaves as it was
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    assert mean_ci(s, reps=20_000) == (m, lo, hi)
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_coverage_of_the_mean_on_normal_samples_is_near_nominal():
    """95 % intervals from 5 runs cover the true mean about 84 % of the time: the percentile
    bootstrap under-covers at n = 5 (sqrt((n - 1) / n) too narrow, normal instead of t quantiles).
    120 trials: +-3 binomial standard deviations (0.033) around 0.84."""
    rng = np.random.default_rng(0)
    hits = 0
    trials = 120
    for _ in range(trials):
        _, lo, hi = mean_ci(rng.normal(1.0, 1.0, 5), reps=1_000, seed=int(rng.integers(1 << 30)))
        hits += lo <= 1.0 <= hi
    assert 0.74 <= hits / trials <= 0.94


def test_bad_scores_are_rejected_and_one_run_has_no_width():
    with pytest.raises(ValueError, match="finite"):
        mean_ci([1.0, np.nan])
    assert mean_ci([3.0]) == (3.0, 3.0, 3.0)
