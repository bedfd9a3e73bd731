"""The report's statistics against hand-computed values and scipy's own routines."""

import numpy as np
import pytest
import scipy.stats

from deepnoma import stats

# ---------------------------------------------------------------------- one method


def test_t_interval_uses_the_student_t_quantile():
    mean, half = stats.t_interval([1.0, 2.0, 3.0])
    # s = 1, n = 3, t_{0.975, 2} = 4.302652729749464
    assert mean == 2.0 and half == pytest.approx(4.302652729749464 / 3**0.5, rel=1e-12)
    assert stats.t_interval([5.0]) == (5.0, None)  # one seed: no interval, not a zero one
    # Along an axis, as the learning-curve bands use it: each column on its own.
    centre, halves = stats.t_interval(np.array([[1.0, 4.0], [3.0, 4.0]]))
    np.testing.assert_allclose(centre, [2.0, 4.0])
    # column 0: s = sqrt(2), n = 2, t_{0.975, 1} = 12.706: 12.706 * sqrt(2) / sqrt(2)
    np.testing.assert_allclose(halves, [12.706204736174698, 0.0])
    assert stats.t_interval(np.ones((1, 4)))[1] is None


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (4, 5, 0.3755, 0.9638)],
)
def test_wilson_interval_matches_the_textbook_values(k, n, lo, hi):
    a, b = stats.wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=5e-5) and b == pytest.approx(hi, abs=5e-5)


# ---------------------------------------------------------------------- aggregates


SCORES = np.array([[0.1, 0.9], [0.4, 0.7], [0.2, 1.0], [0.3, 0.6]])  # [R=4 runs, T=2 tasks]


def test_aggregates_of_a_small_score_matrix_by_hand():
    tasks = stats.as_tasks(SCORES)
    # All eight sorted: 0.1 0.2 | 0.3 0.4 0.6 0.7 | 0.9 1.0: the IQM is the middle four's mean.
    assert stats.iqm(tasks) == pytest.approx((0.3 + 0.4 + 0.6 + 0.7) / 4)
    # Task means 0.25 and 0.8.
    assert stats.mean(tasks) == pytest.approx(0.525)
    assert stats.median(tasks) == pytest.approx(0.525)
    assert stats.median(stats.as_tasks([[0.0], [0.2], [0.9]])) == pytest.approx(0.2)
    assert stats.optimality_gap(tasks) == pytest.approx(1 - 0.525)
    # A run above the optimum counts as at it: 1 - mean(0.5, 1.0).
    assert stats.optimality_gap([np.array([0.5, 1.5])]) == pytest.approx(0.25)
    # Five values: 25% of 5 rounds down to one cut at each end.
    assert stats.iqm([np.array([0.0, 1.0, 2.0, 3.0, 100.0])]) == pytest.approx(2.0)


def test_normalized_score_puts_the_random_policy_at_0_and_the_optimum_at_1():
    assert stats.normalized_score(30.0, random=30.0, optimum=50.0) == 0.0
    assert stats.normalized_score(50.0, random=30.0, optimum=50.0) == 1.0
    np.testing.assert_allclose(
        stats.normalized_score(np.array([40.0, 49.0]), 30.0, 50.0), [0.5, 0.95]
    )
    with pytest.raises(ValueError, match="equal to the random policy"):
        stats.normalized_score(1.0, random=2.0, optimum=2.0)


def test_score_profile_and_probability_of_improvement_by_hand():
    taus = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(
        stats.score_profile([np.array([0.1, 0.5, 0.9])], taus), [1, 1 / 3, 0]
    )
    # Two tasks weigh the same whatever their runs: (1/2 + 1) / 2 at tau = 0.5.
    two = [np.array([0.2, 0.8]), np.array([0.9, 0.7, 0.6])]
    assert stats.score_profile(two, np.array([0.5]))[0] == pytest.approx(0.75)
    # X = 1, 2, 3 against Y = 2, 0: 1 > 0, 2 = 2 (a half), 2 > 0, 3 > 2, 3 > 0: 4.5 of 6 pairs.
    x, y = np.array([1.0, 2.0, 3.0]), np.array([2.0, 0.0])
    assert stats.probability_of_improvement([x], [y]) == pytest.approx(0.75)
    u = scipy.stats.mannwhitneyu(x, y).statistic
    assert stats.probability_of_improvement([x], [y]) == pytest.approx(u / 6)
    # Averaged over tasks: a second task where X always loses gives (0.75 + 0) / 2.
    assert stats.probability_of_improvement(
        [x, np.array([0.0])], [y, np.array([1.0])]
    ) == pytest.approx(0.375)
    with pytest.raises(ValueError, match="tasks"):
        stats.probability_of_improvement([x], [y, y])


def test_the_bootstrap_interval_of_one_task_is_scipys_own():
    x = np.array([0.93, 0.97, 0.99, 0.95, 0.80])
    for ours, theirs in (
        (stats.mean, np.mean),
        (stats.iqm, lambda v, axis=-1: scipy.stats.trim_mean(v, 0.25, axis=axis)),
    ):
        low, high = stats.bootstrap_interval(ours, [[x]], seed=7, n_resamples=999)
        ref = scipy.stats.bootstrap(
            (x,), theirs, n_resamples=999, method="percentile", rng=np.random.default_rng(7)
        ).confidence_interval
        assert (low, high) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_the_bootstrap_is_stratified_over_tasks():
    # Task A's runs are 0 and 1, task B's 10 and 11. Resampled within each task, a task's mean
    # is its low run, the middle or its high run with chances 1/4, 1/2, 1/4, so the mean of the
    # two task means is 5 (1/16 of resamples) up to 6 (1/16): the 95% percentile interval is
    # exactly [5, 6]. Pooling the four runs would reach down to 0.
    tasks = [np.array([0.0, 1.0]), np.array([10.0, 11.0])]
    low, high = stats.bootstrap_interval(stats.mean, [tasks], seed=0, n_resamples=4000)
    assert (low, high) == (5.0, 6.0)
    # Two seeds of one learner: the mean of a resample is a, (a + b) / 2 or b, and the
    # interval is [min, max] (what the report's tiny sweep is checked against).
    low, high = stats.bootstrap_interval(stats.iqm, [[np.array([0.97, 0.91])]], 1, 4000)
    assert (low, high) == pytest.approx((0.91, 0.97))


def test_vector_statistics_and_single_runs():
    taus = np.linspace(0, 1, 5)
    x = [np.array([0.1, 0.5, 0.9, 0.7])]
    low, high = stats.bootstrap_interval(lambda t: stats.score_profile(t, taus), [x], 0, 500)
    assert low.shape == high.shape == (5,)
    point = stats.score_profile(x, taus)
    assert np.all(low <= point + 1e-12) and np.all(point <= high + 1e-12)
    # One run of a task: nothing to resample, so no interval (n/a), but a point estimate.
    est = stats.aggregate_estimates(np.array([[0.9]]), seed=0, n_resamples=100)
    assert set(est) == {"iqm", "median", "mean", "optimality_gap"}
    assert est["iqm"] == stats.Estimate(0.9, None, None)
    assert est["optimality_gap"].point == pytest.approx(0.1)
    with pytest.raises(ValueError, match="finite"):
        stats.as_tasks(np.array([[np.nan]]))
