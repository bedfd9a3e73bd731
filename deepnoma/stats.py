"""The statistics of the report, each implemented once, on scipy.

Intervals of one method:

* ``t_interval`` — mean and half-width of the Student-t confidence interval over seeds (or over
  the points of a learning curve, seed by seed); ``None`` for fewer than two values.
* ``wilson_interval`` — the Wilson score interval of a success rate (``scipy.stats.binomtest``).

Aggregates over runs and scenarios (tasks), after the protocol of Agarwal et al., "Deep
Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS 2021), the one the
``rliable`` library implements: scores are first normalized per task (``normalized_score``:
0 = the random policy, 1 = the task's optimum), then

* ``iqm`` — the interquartile mean: the mean of the middle 50% of all runs' scores
  (``scipy.stats.trim_mean`` cutting 25% at each end), robust to outlier seeds;
* ``mean`` and ``median`` — of the per-task mean scores;
* ``optimality_gap`` — how far runs fall short of the optimum on average,
  ``1 - mean(min(score, 1))``: 0 = every run at the optimum, 1 = at the random policy;
* ``score_profile`` — the performance profile: the fraction of runs whose score exceeds each
  threshold ``tau`` (averaged over tasks);
* ``probability_of_improvement`` — ``P(X > Y)`` for a run of learner X and one of learner Y on
  the same task (ties count one half), the Mann-Whitney U statistic over ``n * m``, averaged
  over tasks;

each with a stratified percentile bootstrap confidence interval (``bootstrap_interval``):
every task's runs are resampled with replacement on their own (the tasks are kept, the seeds
within each are resampled), through ``scipy.stats.bootstrap`` with one sample per task.

Scores of several tasks come as a ``[R, T]`` array (``R`` runs of each of ``T`` tasks) or as a
sequence of ``T`` one-dimensional arrays when tasks have different numbers of runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

__all__ = [
    "AGGREGATES",
    "CONFIDENCE",
    "N_RESAMPLES",
    "Estimate",
    "aggregate_estimates",
    "as_tasks",
    "bootstrap_interval",
    "iqm",
    "mean",
    "median",
    "normalized_score",
    "optimality_gap",
    "probability_of_improvement",
    "score_profile",
    "t_interval",
    "wilson_interval",
]

CONFIDENCE = 0.95
"""Confidence level of every interval in the report."""
N_RESAMPLES = 10_000
"""Bootstrap resamples of each interval (the percentile interval's quantiles settle well within
0.01 of a normalized score at this count)."""

Tasks = list[np.ndarray]
"""Scores of each task: ``T`` arrays ``[..., R_t]`` (runs on the last axis)."""


# --------------------------------------------------------------------------------------------
# One method: intervals over seeds
# --------------------------------------------------------------------------------------------


def t_interval(
    values: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE, axis: int = 0
) -> tuple[float | np.ndarray, float | np.ndarray | None]:
    """Mean and half-width of the two-sided Student-t confidence interval along ``axis``.

    The half-width is ``t_{(1+c)/2, n-1} * s / sqrt(n)`` with ``s`` the sample standard deviation
    (``ddof=1``) and the quantile from ``scipy.stats.t.ppf``.

    Args:
        values: ``[n, ...]`` values (e.g. one per seed; the other axes are kept, e.g. the
            points of a learning curve).
        confidence: The interval's confidence level.
        axis: The axis of the ``n`` values.

    Returns:
        The mean and the half-width, floats for 1-D input and arrays otherwise; the half-width is
        None for fewer than two values (no interval can be given).
    """
    x = np.asarray(values, dtype=np.float64)
    n = x.shape[axis]
    centre = x.mean(axis=axis)
    half = None
    if n >= 2:
        q = float(_st.t.ppf(0.5 + confidence / 2, df=n - 1))
        half = q * x.std(axis=axis, ddof=1) / math.sqrt(n)
    if x.ndim == 1:
        return float(centre), None if half is None else float(half)
    return centre, half


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``successes / n``, as fractions.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0/n or n/n
    (Wilson 1927; ``scipy.stats.binomtest(...).proportion_ci(method="wilson")``).

    Args:
        successes: Successes (e.g. seeds that ended above every cluster).
        n: Trials; 0 gives the whole range (0, 1).
        confidence: The interval's confidence level.

    Returns:
        ``(low, high)``.
    """
    if n == 0:
        return 0.0, 1.0
    ci = _st.binomtest(int(successes), int(n)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


# --------------------------------------------------------------------------------------------
# Aggregates over runs and tasks (Agarwal et al. 2021)
# --------------------------------------------------------------------------------------------


def normalized_score(
    score: float | np.ndarray, random: float, optimum: float
) -> float | np.ndarray:
    """``(score - random) / (optimum - random)``: 0 = the random policy, 1 = the optimum.

    Raises:
        ValueError: If ``optimum`` equals ``random`` (nothing to normalize by).
    """
    span = float(optimum) - float(random)
    if not math.isfinite(span) or span == 0.0:
        raise ValueError(
            f"cannot normalize by an optimum ({optimum!r}) equal to the random policy's score "
            f"({random!r})"
        )
    if np.ndim(score) == 0:
        return (float(score) - random) / span
    return (np.asarray(score, dtype=np.float64) - random) / span


def as_tasks(scores: np.ndarray | Sequence[np.ndarray]) -> Tasks:
    """``scores`` as a list of per-task 1-D float arrays (``[R, T]`` -> its ``T`` columns).

    Raises:
        ValueError: For no task, a task without runs or a non-finite score.
    """
    if isinstance(scores, np.ndarray) and scores.ndim == 2:
        tasks = [scores[:, t] for t in range(scores.shape[1])]
    elif isinstance(scores, np.ndarray) and scores.ndim == 1:
        tasks = [scores]
    else:
        tasks = [np.asarray(t, dtype=np.float64).reshape(-1) for t in scores]
    tasks = [np.asarray(t, dtype=np.float64) for t in tasks]
    if not tasks or any(t.size == 0 for t in tasks):
        raise ValueError("give at least one run of each task")
    if not all(np.all(np.isfinite(t)) for t in tasks):
        raise ValueError("scores must be finite")
    return tasks


def _task_means(tasks: Tasks) -> np.ndarray:
    return np.stack([t.mean(axis=-1) for t in tasks], axis=-1)


def iqm(tasks: Tasks) -> np.ndarray:
    """Interquartile mean of every run of every task: the 25%-trimmed mean of all scores.

    Args:
        tasks: ``T`` arrays ``[..., R_t]``.

    Returns:
        ``[...]``.
    """
    return _st.trim_mean(np.concatenate(tasks, axis=-1), 0.25, axis=-1)


def mean(tasks: Tasks) -> np.ndarray:
    """Mean over tasks of each task's mean score (``[...]``)."""
    return _task_means(tasks).mean(axis=-1)


def median(tasks: Tasks) -> np.ndarray:
    """Median over tasks of each task's mean score (``[...]``; with one task, its mean)."""
    return np.median(_task_means(tasks), axis=-1)


def optimality_gap(tasks: Tasks, target: float = 1.0) -> np.ndarray:
    """``target - mean(min(score, target))`` over every run of every task (``[...]``).

    Runs above the target count as at it: the gap measures shortfall only.
    """
    return target - np.minimum(np.concatenate(tasks, axis=-1), target).mean(axis=-1)


AGGREGATES: dict[str, Callable[[Tasks], np.ndarray]] = {
    "iqm": iqm,
    "median": median,
    "mean": mean,
    "optimality_gap": optimality_gap,
}
"""The four aggregate metrics of the protocol, by the names the report uses."""


def score_profile(tasks: Tasks, thresholds: np.ndarray) -> np.ndarray:
    """The performance profile: the fraction of runs with a score above each threshold.

    Args:
        tasks: ``T`` arrays ``[..., R_t]``.
        thresholds: ``[K]`` normalized-score thresholds ``tau``.

    Returns:
        ``[K, ...]`` mean over tasks of the fraction of the task's runs scoring above ``tau``.
    """
    taus = np.asarray(thresholds, dtype=np.float64)
    per_task = [(t[..., None, :] > taus[:, None]).mean(axis=-1) for t in tasks]  # [..., K]
    return np.moveaxis(np.mean(per_task, axis=0), -1, 0)


def probability_of_improvement(x_tasks: Tasks, y_tasks: Tasks) -> np.ndarray:
    """``P(X > Y)``: a run of X beats a run of Y on the same task, averaged over tasks.

    Per task it is the Mann-Whitney U statistic of X over ``n * m`` (every pair of runs
    compared, ties counting one half), as ``scipy.stats.mannwhitneyu`` computes it.

    Args:
        x_tasks: ``T`` arrays ``[..., n_t]`` (learner X).
        y_tasks: ``T`` arrays ``[..., m_t]`` (learner Y), the same tasks in the same order.

    Returns:
        ``[...]`` in [0, 1]; 0.5 when neither is better.
    """
    if len(x_tasks) != len(y_tasks):
        raise ValueError(f"X has {len(x_tasks)} tasks but Y has {len(y_tasks)}")
    per_task = []
    for x, y in zip(x_tasks, y_tasks, strict=True):
        diff = x[..., :, None] - y[..., None, :]
        per_task.append(((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-2, -1)))
    return np.mean(per_task, axis=0)


def bootstrap_interval(
    statistic: Callable[..., np.ndarray],
    groups: Sequence[Tasks],
    seed: int,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Stratified percentile bootstrap interval of ``statistic(*groups)``.

    Every task of every group is one sample of ``scipy.stats.bootstrap`` (``method=
    "percentile"``, vectorized), so each task's runs are resampled with replacement on their
    own: the tasks stay as they are and the seeds within each are resampled (Agarwal et al.
    2021, the ``StratifiedBootstrap`` of ``rliable``).

    Args:
        statistic: Called with one list of task arrays ``[B, R_t]`` per group; returns
            ``[B]`` (or ``[K, B]`` for a vector of ``K`` values, e.g. ``score_profile``).
        groups: One ``Tasks`` per argument of ``statistic`` (two for
            ``probability_of_improvement``).
        seed: Seed of the resampling generator (``numpy.random.default_rng(seed)``).
        n_resamples: Resamples.
        confidence: The interval's confidence level.

    Returns:
        ``(low, high)`` (scalars or ``[K]``), or None where a task has fewer than two runs
        (no seed to resample: the interval is not available).
    """
    sizes = [len(task) for tasks in groups for task in tasks]
    if min(sizes) < 2:
        return None
    flat = tuple(task for tasks in groups for task in tasks)

    def split(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        out, at = [], 0
        for tasks in groups:
            out.append([np.moveaxis(s, axis, -1) for s in samples[at : at + len(tasks)]])
            at += len(tasks)
        return statistic(*out)

    res = _st.bootstrap(
        flat,
        split,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return np.asarray(res.confidence_interval.low), np.asarray(res.confidence_interval.high)


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its confidence interval (``low``/``high`` None: not available)."""

    point: float
    low: float | None
    high: float | None

    def as_dict(self) -> dict[str, float | None]:
        """``{"point": ..., "low": ..., "high": ...}`` for JSON."""
        return {"point": self.point, "low": self.low, "high": self.high}


def aggregate_estimates(
    scores: np.ndarray | Sequence[np.ndarray],
    seed: int,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
) -> dict[str, Estimate]:
    """IQM, median, mean and optimality gap of one learner's normalized scores, with intervals.

    Args:
        scores: ``[R, T]`` normalized scores (or ``T`` arrays of each task's runs).
        seed: Seed of the bootstrap (the same for every metric, so their resamples agree).
        n_resamples: Bootstrap resamples.
        confidence: Confidence level.

    Returns:
        Metric name (``AGGREGATES``) -> its estimate; intervals are None where a task has a
        single run.
    """
    tasks = as_tasks(scores)
    out = {}
    for name, fn in AGGREGATES.items():
        ci = bootstrap_interval(fn, [tasks], seed, n_resamples, confidence)
        low, high = (None, None) if ci is None else (float(ci[0]), float(ci[1]))
        out[name] = Estimate(float(fn(tasks)), low, high)
    return out
