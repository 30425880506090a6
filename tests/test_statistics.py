"""The seed statistics of docs/study.md section 12 on hand-made E arrays."""

import numpy as np
import pytest
from scipy import stats

from gaitlib.evaluation import statistics as st


def test_the_mean_gets_students_t_interval():
    errors = [1.31, 1.58, 1.48, 1.54, 1.40]
    interval = st.seed_mean(errors)
    assert interval.value == pytest.approx(np.mean(errors))
    assert interval.n_seeds == 5 and interval.has_ci
    low, high = stats.t.interval(0.95, 4, loc=np.mean(errors), scale=stats.sem(errors))
    assert (interval.ci_low, interval.ci_high) == pytest.approx((low, high))
    assert st.seed_sd(errors) == pytest.approx(np.std(errors, ddof=1))
    assert st.seed_mean(errors) == interval  # no resampling: the same arrays give the same interval


def test_fiellers_interval_is_where_the_paired_t_test_does_not_reject():
    """At each bound theta, the t test of mean(a - theta b) = 0 sits exactly at p = 0.05; inside it is above."""
    a = np.array([1.00, 1.12, 0.93, 1.05, 0.97])
    b = np.array([1.40, 1.61, 1.38, 1.55, 1.47])
    low, high = st.fieller_interval(a, b)
    for theta in (low, high):
        assert stats.ttest_1samp(a - theta * b, 0.0).pvalue == pytest.approx(0.05, abs=1e-9)
    assert stats.ttest_1samp(a - a.mean() / b.mean() * b, 0.0).pvalue > 0.05
    r = st.reduction(a, b)
    assert (r.ci_low, r.ci_high) == pytest.approx((1 - high, 1 - low))


def test_against_a_constant_fieller_is_the_scaled_t_interval():
    a = np.array([1.0, 1.1, 0.9, 1.05])
    low, high = st.fieller_interval(a, np.full(4, 2.0))
    t_low, t_high = st.t_interval(a)
    assert (low, high) == pytest.approx((t_low / 2.0, t_high / 2.0))


def test_intervals_are_vectorised_over_a_batch():
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 0.1, (7, 5)), rng.normal(1.3, 0.1, (7, 5))
    low, high = st.fieller_interval(a, b)
    one_by_one = [tuple(map(float, st.fieller_interval(x, y))) for x, y in zip(a, b)]
    assert low.shape == (7,) and all((lo, hi) == pytest.approx(one) for lo, hi, one in zip(low, high, one_by_one))
    t_low, _ = st.t_interval(a)
    assert t_low == pytest.approx([float(st.t_interval(x)[0]) for x in a])


def test_a_denominator_not_clear_of_zero_gives_no_interval():
    low, high = st.fieller_interval(np.array([1.0, 1.2, 0.8]), np.array([-1.0, 1.0, 0.1]))
    assert np.isnan(low) and np.isnan(high)


def test_a_clear_difference_is_called():
    better = [1.00, 1.05, 0.95, 1.02, 0.98]
    worse = [1.50, 1.58, 1.44, 1.52, 1.47]
    r = st.reduction(better, worse)
    assert r.value == pytest.approx(1 - np.mean(better) / np.mean(worse))
    assert r.ci_low > 0  # the CI excludes 0
    assert st.verdict_in_range(r, 0) == "holds"
    assert st.verdict_in_range(st.reduction(worse, better), 0) == "does not hold"
    assert st.probability_of_improvement(better, worse) == 1.0


def test_noise_is_not_called():
    a = [1.0, 1.6, 0.9, 1.5, 1.2]
    b = [1.1, 1.2, 1.4, 1.3, 1.0]
    r = st.reduction(a, b)
    assert r.ci_low < 0 < r.ci_high  # the CI straddles 0
    assert st.verdict_in_range(r, 0) == "inconclusive"
    assert 0 < st.probability_of_improvement(a, b) < 1


def test_the_interval_is_paired_over_seeds():
    """Seed effects shared by A and B cancel in a paired comparison, so A's constant 10 % gain is certain."""
    shared = np.array([1.0, 2.0, 0.5, 1.5, 3.0])
    r = st.reduction(0.9 * shared, shared)
    assert r.value == pytest.approx(0.1)
    assert r.ci_low == pytest.approx(0.1) and r.ci_high == pytest.approx(0.1)


def test_a_single_seed_has_no_interval():
    interval = st.seed_mean([1.2])
    assert interval.n_seeds == 1 and not interval.has_ci
    assert np.isnan(interval.ci_low) and np.isnan(interval.ci_high)  # never a zero-width interval
    assert "1 seed: no CI" in interval.text()
    assert st.verdict_in_range(st.reduction([1.0], [2.0]), 0) == "inconclusive"
    assert np.isnan(st.seed_sd([1.2]))


def test_a_baseline_pairs_with_every_seed():
    r = st.reduction([1.0, 1.1, 0.9, 1.0], 2.0)
    assert r.value == pytest.approx(0.5) and r.n_seeds == 4 and r.ci_low < 0.5 < r.ci_high
    matrix = np.array([[1.0, 1.2, 1.1], [0.8, 1.0, 0.9]])  # (models, seeds)
    assert st.mean_reduction(matrix, 2.0).value == pytest.approx(1 - matrix.mean() / 2.0)


def test_mismatched_seeds_are_refused():
    with pytest.raises(ValueError, match="one E per seed"):
        st.reduction([1.0, 1.1, 1.2], [1.0, 1.1])


def test_ties_count_half():
    assert st.probability_of_improvement([1.0, 2.0], [1.0, 2.0]) == pytest.approx(0.5)


@pytest.mark.parametrize("verdicts, expected", [
    (["holds", "holds"], "holds"),
    (["holds", "inconclusive"], "inconclusive"),
    (["holds", "does not hold", "inconclusive"], "does not hold"),
    (["holds", "not run"], "not run"),
    ([], "not run"),
])
def test_a_claim_is_the_conjunction_of_its_checks(verdicts, expected):
    assert st.combine_verdicts(verdicts) == expected


def test_ranges():
    inside = st.Interval(0.4, 0.3, 0.5, 5)
    assert st.verdict_in_range(inside, 0.25, 0.55) == "holds"
    assert st.verdict_in_range(inside, 0.6, 0.9) == "does not hold"
    assert st.verdict_in_range(inside, 0.45, 0.9) == "inconclusive"


def test_too_few_seeds_never_decide(monkeypatch):
    better, worse = [1.00, 1.05], [1.50, 1.58]
    r = st.reduction(better, worse)
    assert r.has_ci and r.ci_low > 0 and r.n_seeds == 2
    assert st.verdict_in_range(r, 0) == ("holds" if r.n_seeds >= st.MIN_SEEDS else "inconclusive")
    monkeypatch.setattr(st, "MIN_SEEDS", 3)  # the same interval, under a rule that asks for one seed more
    assert st.verdict_in_range(r, 0) == "inconclusive"
    assert st.verdict_in_range(st.reduction([1.0], [1.5]), 0) == "inconclusive"  # one seed: no interval


def test_the_verdict_is_the_one_on_the_seeds_that_trained():
    assert st.paired_verdict("inconclusive", "does not hold") == "does not hold; on all seeds: inconclusive"
    assert st.paired_verdict("holds", "holds") == "holds"
    assert st.base_verdict("does not hold; on all seeds: inconclusive") == "does not hold"
    assert st.combine_verdicts(["holds", "does not hold; on all seeds: holds"]) == "does not hold"


def test_nothing_to_pair_gives_no_statistic():
    r = st.reduction([], [1.0, 2.0])
    assert r.n_seeds == 0 and np.isnan(r.value) and st.verdict_in_range(r, 0) == "not run"


def test_a_direction_claim_needs_the_whole_ci_above_zero():
    """r > 0 is not shown by a CI that reaches 0; a CI wholly at or below 0 shows it does not hold."""
    touching = st.Interval(0.05, 0.0, 0.1, 5)
    assert st.verdict_in_range(touching, 0) == "holds"                      # r >= 0: the closed range
    assert st.verdict_in_range(touching, 0, open_low=True) == "inconclusive"  # r > 0
    assert st.verdict_in_range(st.Interval(0.01, 0.001, 0.1, 5), 0, open_low=True) == "holds"
    assert st.verdict_in_range(st.Interval(-0.05, -0.1, 0.0, 5), 0, open_low=True) == "does not hold"
