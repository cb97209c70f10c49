"""The report's statistics: bootstrap intervals (coverage, pairing, reproducibility) and verdicts."""

from __future__ import annotations

import numpy as np
import pytest

from tools.experiments.bootstrap import (
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    NA,
    TOO_FEW,
    Interval,
    _bc_percentiles,
    bootstrap,
    clean,
    combine,
    mean,
    spread,
    verdict,
)


def _diff(m):
    return m[0] - m[1]


@pytest.mark.parametrize("n", [10, 20])
def test_interval_of_a_median_covers_the_true_median_about_95_percent(n):
    rng = np.random.default_rng(1)
    reps, hits = 300, 0
    for _ in range(reps):
        x = rng.normal(0.0, 1.0, n)
        ci = bootstrap([x], lambda m: m[0], n_boot=1000, seed=int(rng.integers(1 << 30)))
        hits += ci.lo <= 0.0 <= ci.hi
    assert 0.88 <= hits / reps <= 0.995


def test_interval_of_a_difference_of_medians_covers_the_true_difference():
    rng = np.random.default_rng(2)
    reps, hits, widths = 300, 0, []
    for _ in range(reps):
        a, b = rng.normal(0.5, 1.0, 20), rng.exponential(1.0, 20)  # medians 0.5 and ln 2
        ci = bootstrap([a, b], _diff, n_boot=1000, seed=int(rng.integers(1 << 30)))
        hits += ci.lo <= 0.5 - np.log(2) <= ci.hi
        widths.append(ci.hi - ci.lo)
    assert 0.88 <= hits / reps <= 0.995
    assert 0.3 < np.median(widths) < 1.5  # neither degenerate nor useless


def test_verdicts_on_constructed_data_both_ways_and_straddling():
    rng = np.random.default_rng(3)
    high, low = rng.normal(0.7, 0.02, 10), rng.normal(0.4, 0.02, 10)
    above = bootstrap([high, low], _diff)
    assert above.estimate == pytest.approx(np.median(high) - np.median(low))
    assert verdict(above, ">", 0.0) == HOLDS
    assert verdict(bootstrap([low, high], _diff), ">", 0.0) == FAILS
    x = np.linspace(0.3, 0.5, 11)
    straddle = bootstrap([x, x[::-1]], _diff)  # equal medians, trial t of one is trial n - t of the other
    assert straddle.lo < 0 < straddle.hi
    assert verdict(straddle, ">", 0.0) == INCONCLUSIVE
    # "<=" reads the same interval the other way round
    assert verdict(above, "<=", 0.0) == FAILS and verdict(straddle, "<=", 0.0) == INCONCLUSIVE
    assert verdict(Interval(0.1, 0.05, 0.15, 10), "<=", 0.2) == HOLDS


def test_a_tie_up_to_rounding_is_neither_above_nor_below():
    tie = Interval(1e-16, 0.0, 2e-16, 10)
    assert verdict(tie, ">", 0.0) == FAILS and verdict(tie, "<", 0.0) == FAILS
    assert verdict(tie, ">=", 0.0) == HOLDS and verdict(tie, "<=", 0.0) == HOLDS


def test_paired_values_are_resampled_together():
    rng = np.random.default_rng(4)
    before = rng.uniform(0.2, 0.8, 9)
    runs = np.column_stack([before, before - 0.1])  # every run drops by exactly 0.1
    ci = bootstrap([runs], lambda m: m[0][:, 0] - m[0][:, 1])
    assert (ci.lo, ci.hi) == pytest.approx((0.1, 0.1))
    assert bootstrap([runs[:, 0], runs[:, 1]], _diff) == ci  # two groups of equal length: the same trials
    shuffled = bootstrap([runs[:, 0], rng.permutation(runs[:, 1])], _diff)  # trial order broken
    assert shuffled.hi - shuffled.lo > 0.1


def test_intervals_are_reproducible_and_missing_data_is_na():
    rng = np.random.default_rng(5)
    x, y = rng.normal(0.0, 1.0, 7), rng.normal(0.0, 1.0, 7)
    assert bootstrap([x, y], _diff) == bootstrap([x, y], _diff)
    assert bootstrap([x, y], _diff, mean, seed=1) != bootstrap([x, y], _diff, mean, seed=2)
    missing = bootstrap([x, np.array([])], _diff)
    assert not missing.ok and verdict(missing, ">", 0.0) == NA


def test_range_of_medians_and_cleaning():
    groups = [np.full(5, 0.3), np.full(5, 0.5), np.full(5, 0.35)]
    ci = bootstrap(groups, lambda m: spread(np.column_stack(m)))
    assert (ci.estimate, ci.lo, ci.hi) == pytest.approx((0.2, 0.2, 0.2))
    assert np.isnan(clean([0.1, None, float("nan"), 0.3])).tolist() == [False, True, True, False]
    pairs = clean([(0.1, 0.2), (0.3, None)])
    assert pairs.shape == (2, 2) and pairs[0].tolist() == [0.1, 0.2] and np.isnan(pairs[1]).all()


def test_conditions_sharing_their_seeds_are_resampled_together():
    # BEECLUST ignores the camera: its runs at two fields of view are the same simulations
    rng = np.random.default_rng(6)
    same = rng.uniform(0.3, 0.5, 10)
    ci = bootstrap([same, same.copy()], lambda m: spread(np.column_stack(m)))
    assert (ci.estimate, ci.lo, ci.hi) == (0.0, 0.0, 0.0)
    # of unequal length (a partial sweep) they are resampled independently
    ci = bootstrap([same, same[:9]], lambda m: spread(np.column_stack(m)))
    assert ci.hi > 0


def test_missing_trials_are_ignored():
    x = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    with_gap = np.append(x, np.nan)
    ci = bootstrap([with_gap], lambda m: m[0])
    assert ci.estimate == pytest.approx(0.3) and 0.1 <= ci.lo < ci.hi <= 0.5
    assert not bootstrap([np.full(4, np.nan)], lambda m: m[0]).ok


def test_bias_correction_moves_the_interval_with_the_estimate():
    boot = np.linspace(0.0, 1.0, 4001)
    lo, hi = _bc_percentiles(boot, 0.5, 0.95)
    assert (lo, hi) == pytest.approx((2.5, 97.5), abs=0.05)  # unbiased: the percentile interval
    lo, hi = _bc_percentiles(boot, 0.2, 0.95)  # the bootstrap sits above the estimate
    assert lo < 0.1 and hi < 80
    ci = bootstrap([np.full(5, 3.0)], lambda m: m[0])  # every resample equals the estimate
    assert (ci.lo, ci.hi) == (3.0, 3.0)


def test_combined_verdicts():
    assert combine([HOLDS, HOLDS]) == HOLDS
    assert combine([HOLDS, INCONCLUSIVE]) == INCONCLUSIVE
    assert combine([INCONCLUSIVE, FAILS]) == FAILS
    assert combine([HOLDS, NA]) == NA


def test_no_verdict_below_five_trials():
    """Finding 4: two trials (--quick) gave bold verdicts; below five the claim has too few trials."""
    rng = np.random.default_rng(7)
    for n, expected in ((2, TOO_FEW), (4, TOO_FEW), (5, HOLDS)):
        high, low = rng.normal(0.7, 0.01, n), rng.normal(0.3, 0.01, n)
        ci = bootstrap([high, low], _diff)
        assert ci.trials == n
        assert verdict(ci, ">", 0.0) == expected
    # a missing trial counts as missing: 5 rows of which one is NaN are 4 trials
    five = np.array([0.7, 0.71, 0.69, np.nan, 0.72])
    assert bootstrap([five, five - 0.4], _diff).trials == 4
    assert combine([HOLDS, TOO_FEW]) == TOO_FEW and combine([FAILS, TOO_FEW]) == TOO_FEW


def test_intervals_agree_with_scipy_bootstrap():
    """Cross-checked against scipy.stats.bootstrap (scipy is in the test extra only): a median's
    interval against scipy's BCa (on symmetric data the acceleration is about 0, so BCa is our BC)
    and a paired difference of medians against its percentile interval (an unbiased quantity,
    where BC is the percentile interval), within the resamples' Monte-Carlo error."""
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(11)
    for n in (10, 20, 40):
        x, y = rng.normal(0.5, 0.1, n), rng.normal(0.3, 0.1, n)
        ours = bootstrap([x], lambda m: m[0], n_boot=20000, seed=1)
        ref = stats.bootstrap((x,), np.median, n_resamples=20000, method="BCa", random_state=2)
        width = ref.confidence_interval.high - ref.confidence_interval.low
        assert ours.lo == pytest.approx(ref.confidence_interval.low, abs=0.15 * width)
        assert ours.hi == pytest.approx(ref.confidence_interval.high, abs=0.15 * width)
        # a difference of medians of independent groups (the same indices in both: paired, as ours)
        ours = bootstrap([x, y], _diff, n_boot=20000, seed=1)
        ref = stats.bootstrap(
            (x, y), lambda a, b: np.median(a) - np.median(b), n_resamples=20000, method="percentile",
            paired=True, vectorized=False, random_state=2,
        )  # fmt: skip
        width = ref.confidence_interval.high - ref.confidence_interval.low
        assert ours.lo == pytest.approx(ref.confidence_interval.low, abs=0.15 * width)
        assert ours.hi == pytest.approx(ref.confidence_interval.high, abs=0.15 * width)
