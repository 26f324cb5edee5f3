"""Seed confidence intervals (rliable's stratified bootstrap) against a percentile bootstrap
written out here, and their coverage on samples with a known mean; the vectorised per-column
bootstrap of training curves against the exact bootstrap distribution (every resample
enumerated) and against rliable."""

import itertools

import numpy as np
import pytest

from tamarl_jax.train.stats import column_mean_ci, mean_ci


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


def _exact_quantiles(x, probs):
    """Quantiles (smallest value whose CDF reaches p) of the mean of a resample of ``x`` with
    replacement, from all len(x)^len(x) equally likely resamples."""
    n = len(x)
    means = np.sort(np.array([np.mean(x[list(i)]) for i in itertools.product(range(n), repeat=n)]))
    cdf = np.arange(1, len(means) + 1) / len(means)
    return [means[np.searchsorted(cdf, p - 1e-12)] for p in probs]


def test_column_intervals_match_the_exact_bootstrap_distribution():
    rng = np.random.default_rng(5)
    five = rng.normal(80.0, 6.0, (5, 4))
    m, lo, hi = column_mean_ci(five, reps=20_000)
    np.testing.assert_allclose(m, five.mean(0), rtol=1e-12)
    for c in range(five.shape[1]):
        # 3,125 resamples enumerated; the Monte Carlo 2.5 % / 97.5 % points (standard error 0.11
        # points of probability at 20,000 resamples) lie between the exact 2 % and 3 % quantiles
        q2, q3, q97, q98 = _exact_quantiles(five[:, c], [0.02, 0.03, 0.97, 0.98])
        assert q2 <= lo[c] <= q3 and q97 <= hi[c] <= q98, (c, lo[c], hi[c], q2, q3, q97, q98)
    # with 3 runs each extreme resample (all three the same run) has probability 1/27 > 2.5 %:
    # the exact interval is [min, max]
    three = rng.normal(80.0, 6.0, (3, 50))
    _, lo3, hi3 = column_mean_ci(three)
    np.testing.assert_allclose(lo3, three.min(0), rtol=1e-14)
    np.testing.assert_allclose(hi3, three.max(0), rtol=1e-14)


def test_column_intervals_agree_with_rliable_and_handle_missing_runs():
    rng = np.random.default_rng(6)
    v = rng.normal(50.0, 10.0, (6, 3))
    m, lo, hi = column_mean_ci(v, reps=20_000, seed=1)
    for c in range(3):
        rm, rlo, rhi = mean_ci(v[:, c], reps=20_000)
        width = rhi - rlo
        assert m[c] == pytest.approx(rm, rel=1e-12)
        # two Monte Carlo estimates of the same quantiles: their difference has a standard
        # deviation of 0.55 % of the width and a mean of 0.15 % (48 pairs measured, 20,000 resamples)
        assert abs(lo[c] - rlo) < 0.03 * width and abs(hi[c] - rhi) < 0.03 * width, (c, lo[c], rlo, hi[c], rhi)
    # columns with missing runs: the interval is that of their finite runs; one finite run has no
    # width; none is NaN; the same seed gives the same bands
    w = np.concatenate([v, v], axis=1)
    w[[0, 2], 3] = np.nan
    w[:, 4] = np.nan
    w[1:, 5] = np.nan
    m2, lo2, hi2 = column_mean_ci(w, reps=20_000, seed=1)
    np.testing.assert_array_equal(np.stack([m2, lo2, hi2])[:, :3], np.stack([m, lo, hi]))
    sm, slo, shi = column_mean_ci(v[[1, 3, 4, 5], 0:1], reps=20_000, seed=1)
    assert (m2[3], lo2[3], hi2[3]) == (sm[0], slo[0], shi[0])
    assert np.isnan([m2[4], lo2[4], hi2[4]]).all()
    assert m2[5] == lo2[5] == hi2[5] == w[0, 5]
    again = column_mean_ci(w, reps=20_000, seed=1)
    np.testing.assert_array_equal(np.stack(again), np.stack([m2, lo2, hi2]))
    for bad, msg in ((dict(values=v[0]), "runs, columns"), (dict(values=v, confidence=1.0), "confidence"),
                     (dict(values=v, reps=0), "reps")):
        with pytest.raises(ValueError, match=msg):
            column_mean_ci(**bad)
