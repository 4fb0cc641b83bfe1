"""Tests for evf_rl.evaluation.statistics: paired bootstrap intervals and the share of the oracle's gain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evf_rl.evaluation.statistics import PairedDifference, paired_bootstrap_ci, share_of_gain


def test_constant_difference_gives_zero_width_interval():
    b = np.array([20.0, 25.0, 18.0, 30.0, 22.0])
    r = paired_bootstrap_ci(b + 1.0, b, num_resamples=500)
    assert isinstance(r, PairedDifference)
    assert r.mean == r.ci_low == r.ci_high == 1.0
    assert (r.n, r.se, r.num_resamples, r.confidence) == (5, 0.0, 500, 0.95)
    assert set(r.to_dict()) == {"mean", "ci_low", "ci_high", "n", "se", "confidence", "num_resamples", "method"}
    assert r.method == "percentile"
    bca = paired_bootstrap_ci(b + 1.0, b, num_resamples=500, method="bca")  # no spread: the same point
    assert (bca.ci_low, bca.ci_high, bca.method) == (1.0, 1.0, "bca")


def test_small_sample_matches_direct_numpy_computation():
    a = np.array([31.2, 29.8, 33.1, 30.4, 28.9, 32.0, 30.7])
    b = np.array([30.1, 30.0, 31.5, 29.2, 29.3, 30.4, 29.9])
    d = a - b  # 1.1, -0.2, 1.6, 1.2, -0.4, 1.6, 0.8
    r = paired_bootstrap_ci(a, b, num_resamples=2000, confidence=0.9, seed=7)
    assert r.mean == pytest.approx(5.7 / 7)
    assert r.se == pytest.approx(np.std(d, ddof=1) / math.sqrt(7))
    idx = np.random.default_rng(7).integers(0, 7, size=(2000, 7))
    lo, hi = np.quantile(d[idx].mean(1), [0.05, 0.95])
    assert (r.ci_low, r.ci_high) == (pytest.approx(lo, abs=1e-12), pytest.approx(hi, abs=1e-12))
    assert r.ci_low < r.mean < r.ci_high
    # deterministic given the seed, different with another
    assert paired_bootstrap_ci(a, b, num_resamples=2000, confidence=0.9, seed=7) == r
    other = paired_bootstrap_ci(a, b, num_resamples=2000, confidence=0.9, seed=8)
    assert (other.ci_low, other.ci_high) != (r.ci_low, r.ci_high) and other.mean == r.mean
    # swapping the arguments mirrors the interval
    m = paired_bootstrap_ci(b, a, num_resamples=2000, confidence=0.9, seed=7)
    assert (m.mean, m.ci_low, m.ci_high) == pytest.approx((-r.mean, -r.ci_high, -r.ci_low))


def test_two_clips_by_hand():
    # d = (0, 2): a resample's mean is 0 (both clip 0), 1 (mixed) or 2 (both clip 1)
    r = paired_bootstrap_ci([1.0, 3.0], [1.0, 1.0], num_resamples=4000, confidence=0.5, seed=0)
    assert r.mean == 1.0 and r.se == pytest.approx(1.0)
    assert 0.0 <= r.ci_low <= 1.0 <= r.ci_high <= 2.0


def test_blocked_resampling_is_deterministic_for_large_n():
    rng = np.random.default_rng(0)
    a, b = rng.normal(1, 1, 5000), rng.normal(0, 1, 5000)
    r1 = paired_bootstrap_ci(a, b, num_resamples=1200, seed=3)  # 2**22 // 5000 = 838 rows per block
    r2 = paired_bootstrap_ci(a, b, num_resamples=1200, seed=3)
    assert r1 == r2 and r1.ci_low < r1.mean < r1.ci_high
    assert r1.ci_high - r1.ci_low == pytest.approx(2 * 1.96 * r1.se, rel=0.15)


def test_coverage_sanity():
    # 95 % intervals of the mean of n = 40 normal differences: coverage near 0.95 (bootstrap is a
    # little optimistic at small n)
    rng = np.random.default_rng(123)
    hits = 0
    trials = 300
    for t in range(trials):
        b = rng.normal(30.0, 3.0, 40)
        a = b + 0.5 + rng.normal(0.0, 1.0, 40)  # true mean difference 0.5
        r = paired_bootstrap_ci(a, b, num_resamples=1000, seed=t)
        hits += r.ci_low <= 0.5 <= r.ci_high
    assert 0.88 <= hits / trials <= 0.99


@pytest.mark.parametrize(
    "a, b, match",
    [
        ([1.0, 2.0, 3.0], [1.0, 2.0], "same shape"),
        ([1.0], [2.0], "at least 2"),
        ([1.0, float("nan")], [1.0, 2.0], "non-finite"),
        ([1.0, 2.0], [1.0, float("inf")], "non-finite"),
        ([[1.0, 2.0]], [[1.0, 2.0]], "1-d"),
    ],
)
def test_errors(a, b, match):
    with pytest.raises(ValueError, match=match):
        paired_bootstrap_ci(a, b)


def _skewed_pairs() -> tuple[np.ndarray, np.ndarray]:
    """30 clips whose differences are right-skewed (exponential): where BCa and percentile part."""
    rng = np.random.default_rng(5)
    b = rng.normal(30.0, 2.0, 30)
    return b + rng.exponential(1.0, 30), b


def test_percentile_and_bca_intervals_equal_scipy_bootstrap():
    """scipy.stats.bootstrap with rng=default_rng(seed) draws its resample indices as rng.integers(0, n,
    (R, n)), the draw this module makes for R * n <= 2**22, and takes linear-interpolated quantiles, so on the
    same seed both intervals agree to float rounding (1e-10 on values ~1; BCa's normal quantiles come from
    the standard library instead of scipy.special). On independent resamples they agree to Monte Carlo error:
    an endpoint's sd is sqrt(0.025 * 0.975 / R) / phi(1.96) * se ~= 0.038 se at R = 5000, 0.053 se for a
    difference of two, so 0.25 se is ~5 sd."""
    stats = pytest.importorskip("scipy.stats")
    a, b = _skewed_pairs()
    d = a - b
    R = 5000

    def scipy_ci(method, seed=11, paired=False):
        if paired:  # scipy resamples the pairs' indices with the same draw
            res = stats.bootstrap((a, b), lambda x, y, axis: np.mean(x - y, axis=axis), paired=True, n_resamples=R,
                                  method=method, confidence_level=0.95, rng=np.random.default_rng(seed))
        else:
            res = stats.bootstrap((d,), np.mean, n_resamples=R, method=method, confidence_level=0.95,
                                  rng=np.random.default_rng(seed))
        return res.confidence_interval.low, res.confidence_interval.high

    for method, ours in (("percentile", "percentile"), ("BCa", "bca")):
        r = paired_bootstrap_ci(a, b, num_resamples=R, seed=11, method=ours)
        for paired in (False, True):
            assert (r.ci_low, r.ci_high) == pytest.approx(scipy_ci(method, paired=paired), abs=1e-10), (method, paired)
        lo, hi = scipy_ci(method, seed=12)  # other resamples
        assert abs(r.ci_low - lo) < 0.25 * r.se and abs(r.ci_high - hi) < 0.25 * r.se
    percentile = paired_bootstrap_ci(a, b, num_resamples=R, seed=11)
    bca = paired_bootstrap_ci(a, b, num_resamples=R, seed=11, method="bca")
    assert bca.ci_low > percentile.ci_low and bca.ci_high > percentile.ci_high  # right skew: BCa shifts up
    assert bca.mean == percentile.mean and percentile == paired_bootstrap_ci(a, b, num_resamples=R, seed=11,
                                                                             method="percentile")


def test_bad_options():
    with pytest.raises(ValueError, match="method: expected 'percentile' or 'bca', got 'BCa'"):
        paired_bootstrap_ci([1.0, 2.0], [0.0, 0.0], method="BCa")
    with pytest.raises(ValueError, match="num_resamples"):
        paired_bootstrap_ci([1.0, 2.0], [0.0, 0.0], num_resamples=0)
    with pytest.raises(ValueError, match="confidence"):
        paired_bootstrap_ci([1.0, 2.0], [0.0, 0.0], confidence=1.0)


def test_share_of_gain():
    savp = np.array([20.0, 22.0, 25.0, 21.0, 23.0, 24.0])
    oracle = savp + np.array([2.0, 2.2, 1.8, 2.1, 1.9, 2.0])
    evf = savp + 0.5 * (oracle - savp)  # exactly half the oracle's gain on every clip
    s = share_of_gain(evf, savp, oracle, num_resamples=500, seed=1)
    assert s.share == pytest.approx(0.5) and s.ci_low == pytest.approx(0.5) and s.ci_high == pytest.approx(0.5)
    assert s.gain == pytest.approx(1.0) and s.oracle_gain == pytest.approx(2.0)
    assert s.stable and s.oracle_gain_ci_low > 0 and s.n == 6
    # the denominator's interval is paired_bootstrap_ci(oracle, savp) with the same seed
    d = paired_bootstrap_ci(oracle, savp, num_resamples=500, seed=1)
    assert (s.oracle_gain_ci_low, s.oracle_gain_ci_high) == pytest.approx((d.ci_low, d.ci_high))
    # an oracle no better than SAVP: the share is unresolved
    flat = share_of_gain(evf, savp, savp + np.array([0.1, -0.1, 0.1, -0.1, 0.1, -0.1]), num_resamples=500)
    assert not flat.stable
    zero = share_of_gain(evf, savp, savp, num_resamples=100)
    assert math.isnan(zero.share) and math.isnan(zero.ci_low)


def test_r_squared_per_column_by_hand():
    from evf_rl.evaluation.statistics import r_squared

    truth = np.array([[0.0, 1.0], [2.0, 3.0]])  # each column's variance: 1
    np.testing.assert_allclose(r_squared(truth, truth), [1.0, 1.0])
    np.testing.assert_allclose(r_squared([[1.0, 2.0], [1.0, 2.0]], truth), [0.0, 0.0])  # predicting the mean
    np.testing.assert_allclose(r_squared([[2.0, 1.0], [0.0, 3.0]], truth), [-3.0, 1.0])  # MSE 4 on column 0
    with pytest.raises(ValueError, match=r"of one shape, got \(2, 2\) and \(2, 1\)"):
        r_squared(truth, truth[:, :1])
