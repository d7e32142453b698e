"""Statistics of a study (rliable's, vectorised and seeded): IQM, mean, median, optimality
gap, probability of improvement, and their stratified bootstrap intervals.

They follow ``rliable.metrics`` (``aggregate_iqm`` / ``aggregate_mean`` /
``aggregate_median`` / ``aggregate_optimality_gap`` / ``probability_of_improvement``) and
``rliable.library`` (``StratifiedBootstrap``, ``StratifiedIndependentBootstrap``,
``get_interval_estimates(method="percentile")``, ``create_performance_profile``), and the
tests check them against rliable's own functions. They are computed here, vectorised over
bootstrap replications with numpy, rather than by calling ``rliable.library``, for two
reasons: ``rliable`` 1.2 pins ``arch < 8``, whose import fails under pandas 3 (which lingam
brings in), and its bootstrap draws indices from numpy's *global* random state, so its
``random_state`` argument does not make an interval reproducible; here every interval is a
pure function of the scores, ``reps`` and ``seed``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Aggregate metrics, in the order of the report's columns.
METRICS: tuple[str, ...] = ("iqm", "mean", "median", "optimality_gap")


def _trimmed_mean_last(x: np.ndarray[Any, Any], proportion: float = 0.25) -> np.ndarray[Any, Any]:
    """scipy.stats.trim_mean over the last axis: ``int(proportion * n)`` values cut at each end."""
    n = x.shape[-1]
    k = int(proportion * n)
    if n - 2 * k <= 0:
        raise ValueError(f"cannot trim {k} values from each end of {n}")
    out: np.ndarray[Any, Any] = np.sort(x, axis=-1)[..., k : n - k].mean(axis=-1)
    return out


def _as_matrix(scores: Any, name: str = "scores") -> np.ndarray[Any, Any]:
    """A (runs, tasks) float matrix (a 1-D array is one task); finite values only."""
    a = np.asarray(scores, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty (runs, tasks) matrix, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds non-finite values: {a[~np.isfinite(a)][:5].tolist()}")
    return a


def iqm(scores: Any) -> float:
    """Interquartile mean of all runs and tasks (``rliable.metrics.aggregate_iqm``).

    The 25% trimmed mean of the pooled values, with scipy's convention
    (``scipy.stats.trim_mean(x, 0.25)``): ``int(0.25 * N)`` values are cut from each end,
    no fractional weighting (N = 10: the mean of the middle 6).

    >>> iqm([0, 1, 2, 3, 4, 5, 6, 100])  # N = 8: the mean of 2, 3, 4, 5
    3.5
    """
    return float(_trimmed_mean_last(_as_matrix(scores).ravel()))


def aggregate_mean(scores: Any) -> float:
    """Mean over tasks of the per-task mean over runs (``rliable.metrics.aggregate_mean``)."""
    return float(_as_matrix(scores).mean(axis=0).mean())


def aggregate_median(scores: Any) -> float:
    """Median over tasks of the per-task mean over runs (``rliable.metrics.aggregate_median``);
    for one task it is that task's mean."""
    return float(np.median(_as_matrix(scores).mean(axis=0)))


def optimality_gap(scores: Any, gamma: float = 1.0) -> float:
    """``gamma - mean(min(score, gamma))`` over runs and tasks (``aggregate_optimality_gap``):
    how far the runs stay below the threshold ``gamma`` (1 = solved / expert)."""
    return float(gamma - np.minimum(_as_matrix(scores), gamma).mean())


def _batched_metrics(samples: np.ndarray[Any, Any], metrics: Sequence[str]) -> np.ndarray[Any, Any]:
    """Metrics of a batch of (runs, tasks) matrices ``samples[..., runs, tasks]`` -> ``(..., k)``."""
    out = []
    for name in metrics:
        if name == "iqm":
            out.append(_trimmed_mean_last(samples.reshape(*samples.shape[:-2], -1)))
        elif name == "mean":
            out.append(samples.mean(axis=-2).mean(axis=-1))
        elif name == "median":
            out.append(np.median(samples.mean(axis=-2), axis=-1))
        elif name == "optimality_gap":
            out.append(1.0 - np.minimum(samples, 1.0).reshape(*samples.shape[:-2], -1).mean(axis=-1))
        else:
            raise ValueError(f"unknown metric {name!r}; choose from {METRICS}")
    return np.stack(out, axis=-1)


def stratified_bootstrap(scores: Any, reps: int = 2000, seed: int = 0) -> np.ndarray[Any, Any]:
    """Stratified bootstrap resamples of a (runs, tasks, ...) array: ``(reps, runs, tasks, ...)``.

    Within each task the runs are drawn with replacement (``rliable.library.StratifiedBootstrap``
    with ``task_bootstrap=False``); a run keeps its trailing axes (e.g. its whole
    evaluation curve) together. The draws come from ``numpy.random.default_rng(seed)``.
    """
    a = np.asarray(scores, dtype=float)
    if a.ndim < 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"scores must have shape (runs, tasks, ...) with runs, tasks >= 1, got {a.shape}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    rng = np.random.default_rng(seed)
    runs, tasks = a.shape[:2]
    idx = rng.integers(0, runs, size=(reps, runs, tasks))
    out: np.ndarray[Any, Any] = a[idx, np.arange(tasks)[None, None, :]]
    return out


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap confidence interval ``[low, high]``."""

    point: float
    low: float
    high: float

    def __str__(self) -> str:
        return self.format()

    def format(self, digits: int = 2) -> str:
        """``point [low, high]``; ``–`` when the point is not finite."""
        if not math.isfinite(self.point):
            return "–"
        return f"{self.point:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def contains(self, value: float) -> bool:
        """Whether ``low <= value <= high``."""
        return self.low <= value <= self.high


#: The interval of a metric that was not computed (every bound nan).
NAN_INTERVAL = Interval(math.nan, math.nan, math.nan)


def _percentile_ci(samples: np.ndarray[Any, Any], size: float) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """The percentile interval of bootstrap samples (axis 0), as arch's ``method="percentile"``."""
    if not 0.0 < size < 1.0:
        raise ValueError(f"confidence interval size must be in (0, 1), got {size}")
    tail = 100.0 * (1.0 - size) / 2.0
    low, high = np.percentile(samples, [tail, 100.0 - tail], axis=0)
    return low, high


def interval_estimates(scores: Any, metrics: Sequence[str] = METRICS, reps: int = 2000, seed: int = 0,
                       size: float = 0.95) -> dict[str, Interval]:
    """Each metric of a (runs, tasks) score matrix with its stratified bootstrap CI.

    As ``rliable.library.get_interval_estimates(..., method="percentile")`` for one
    algorithm: the point is the metric of the data, the interval the ``size`` percentile
    interval of the metric over ``reps`` stratified resamples (seeded by ``seed``).
    """
    a = _as_matrix(scores)
    point = _batched_metrics(a, metrics)
    low, high = _percentile_ci(_batched_metrics(stratified_bootstrap(a, reps, seed), metrics), size)
    return {m: Interval(float(point[i]), float(low[i]), float(high[i])) for i, m in enumerate(metrics)}


def aggregate(score_dict: Mapping[str, Any], reps: int = 2000, seed: int = 0, metrics: Sequence[str] = METRICS,
              size: float = 0.95) -> dict[str, dict[str, Interval]]:
    """IQM, mean, median and optimality gap with 95% stratified bootstrap CIs per algorithm.

    ``score_dict`` maps an algorithm to its (runs, tasks) score matrix (algorithms may have
    different numbers of runs; the tasks must be the same columns for a comparison to mean
    anything). Returns ``{algo: {metric: Interval}}``.
    """
    if not score_dict:
        raise ValueError("score_dict is empty: no algorithm to aggregate")
    return {algo: interval_estimates(s, metrics, reps, seed, size) for algo, s in score_dict.items()}


def _poi_batched(x: np.ndarray[Any, Any], y: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """P(X > Y) of batches ``x[..., nx, tasks]``, ``y[..., ny, tasks]`` -> ``(...,)``."""
    diff = x[..., :, None, :] - y[..., None, :, :]  # (..., nx, ny, tasks)
    per_task = ((diff > 0).astype(float) + 0.5 * (diff == 0)).mean(axis=(-3, -2))
    out: np.ndarray[Any, Any] = per_task.mean(axis=-1)
    return out


def probability_of_improvement(x: Any, y: Any) -> float:
    """P(X > Y): the chance that a run of X beats a run of Y on a task, averaged over tasks.

    Per task, the Mann-Whitney U statistic of X against Y over the ``n_x * n_y`` pairs, ties
    counting 1/2 (``rliable.metrics.probability_of_improvement``). ``x`` is (runs_x, tasks),
    ``y`` (runs_y, tasks).

    >>> probability_of_improvement([1.0, 2.0, 3.0], [2.0, 0.0])
    0.75
    """
    a, b = _as_matrix(x, "x"), _as_matrix(y, "y")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must have the same tasks (columns): {a.shape[1]} != {b.shape[1]}")
    return float(_poi_batched(a, b))


def probability_of_improvement_interval(x: Any, y: Any, reps: int = 2000, seed: int = 0,
                                        size: float = 0.95) -> Interval:
    """P(X > Y) with its CI: X's and Y's runs resampled independently within each task
    (``rliable.library.StratifiedIndependentBootstrap``), percentile interval."""
    a, b = _as_matrix(x, "x"), _as_matrix(y, "y")
    point = probability_of_improvement(a, b)
    xs = stratified_bootstrap(a, reps, seed)
    ys = stratified_bootstrap(b, reps, seed + 1)
    low, high = _percentile_ci(_poi_batched(xs, ys), size)
    return Interval(point, float(low), float(high))


def mean_difference_interval(x: Any, y: Any, reps: int = 2000, seed: int = 0, size: float = 0.95, *,
                             relative: bool = False) -> Interval:
    """``mean(X) - mean(Y)``, or with ``relative`` ``mean(X) / mean(Y) - 1`` (0.1: X's mean
    10% above Y's), with its CI.

    X's and Y's runs (1-D, one task) are resampled independently, with the draws of
    :func:`probability_of_improvement_interval` (seeds ``seed`` and ``seed + 1``);
    percentile interval. A relative difference means nothing where Y's mean is 0 or its
    resamples change sign: then the interval is :data:`NAN_INTERVAL`.

    >>> round(mean_difference_interval([110.0, 120.0], [100.0, 100.0], reps=10, relative=True).point, 6)
    0.15
    >>> mean_difference_interval([0.5, 0.7], [0.2, 0.2], reps=10).format(1)
    '0.4 [0.3, 0.5]'
    """
    a, b = _as_matrix(x, "x"), _as_matrix(y, "y")
    if a.shape[1] != 1 or b.shape[1] != 1:
        raise ValueError(f"x and y must be the runs of one task (1-D), got shapes {a.shape} and {b.shape}")
    xm = stratified_bootstrap(a, reps, seed).mean(axis=(1, 2))
    ym = stratified_bootstrap(b, reps, seed + 1).mean(axis=(1, 2))
    return _difference(float(a.mean()), float(b.mean()), xm, ym, size, relative)


def paired_difference_interval(x: Any, y: Any, reps: int = 2000, seed: int = 0, size: float = 0.95, *,
                               relative: bool = False) -> Interval:
    """The mean per-seed difference ``mean(X_k - Y_k)`` of runs paired by seed (``x[k]`` and
    ``y[k]`` ran with the same seed), or with ``relative`` that over ``mean(Y)``
    (``mean(X) / mean(Y) - 1``, the same point as :func:`mean_difference_interval`'s), with
    its CI from the bootstrap of the seeds: each replication draws seeds with replacement
    (``numpy.random.default_rng(seed)``) and keeps each seed's pair together, so the
    interval reflects the spread of the differences, not of each arm; percentile interval.
    A relative difference whose Y resamples change sign is :data:`NAN_INTERVAL`.

    >>> paired_difference_interval([5.0, 6.0, 7.0], [4.0, 5.0, 6.0], reps=50).format(1)  # every seed +1
    '1.0 [1.0, 1.0]'
    """
    a, b = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"x and y must be the runs of the same seeds (equal lengths >= 1), got {a.size} and {b.size}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("x and y must be finite")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    idx = np.random.default_rng(seed).integers(0, a.size, size=(reps, a.size))
    xm, ym = a[idx].mean(axis=1), b[idx].mean(axis=1)
    return _difference(float(a.mean()), float(b.mean()), xm, ym, size, relative)


def probability_of_improvement_tasks(xs: Sequence[Any], ys: Sequence[Any], reps: int = 2000, seed: int = 0,
                                     size: float = 0.95) -> Interval:
    """P(X > Y) averaged over tasks whose numbers of runs may differ from task to task.

    ``xs[k]`` and ``ys[k]`` are the runs of X and Y on task k (1-D). The point is the mean
    of the per-task :func:`probability_of_improvement`; each bootstrap replication resamples
    X's and Y's runs independently within every task (the stratified independent
    bootstrap), so no task has to drop runs to fit a runs x tasks matrix.
    """
    if len(xs) != len(ys) or not xs:
        raise ValueError(f"need the same non-zero number of tasks for X and Y, got {len(xs)} and {len(ys)}")
    points, samples = [], []
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        a, b = _as_matrix(x, f"xs[{k}]"), _as_matrix(y, f"ys[{k}]")
        points.append(probability_of_improvement(a, b))
        samples.append(_poi_batched(stratified_bootstrap(a, reps, seed + 2 * k),
                                    stratified_bootstrap(b, reps, seed + 2 * k + 1)))
    low, high = _percentile_ci(np.mean(samples, axis=0), size)
    return Interval(float(np.mean(points)), float(low), float(high))


def iqm_curve(scores: Any, reps: int = 2000, seed: int = 0, size: float = 0.95
              ) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """IQM at every evaluation step with pointwise CIs, from a (runs, tasks, steps) array.

    Returns ``(point, low, high)``, each of length ``steps`` (rliable's sample-efficiency
    curves: ``get_interval_estimates`` of the per-step IQM).
    """
    a = np.asarray(scores, dtype=float)
    if a.ndim != 3 or not np.isfinite(a).all():
        raise ValueError(f"scores must be a finite (runs, tasks, steps) array, got shape {a.shape}")
    runs, tasks, steps = a.shape
    point = _trimmed_mean_last(np.moveaxis(a, -1, 0).reshape(steps, -1))
    idx = np.random.default_rng(seed).integers(0, runs, size=(reps, runs, tasks))  # as stratified_bootstrap
    low, high = np.empty(steps), np.empty(steps)
    chunk = max(1, 4_000_000 // (reps * runs * tasks))  # bounded memory on long curves
    for start in range(0, steps, chunk):
        part = np.ascontiguousarray(a[:, :, start : start + chunk])
        boot = part[idx, np.arange(tasks)[None, None, :]]  # (reps, runs, tasks, chunk)
        flat = np.moveaxis(boot, -1, 1).reshape(reps, part.shape[-1], -1)
        low[start : start + chunk], high[start : start + chunk] = _percentile_ci(_trimmed_mean_last(flat), size)
    return point, low, high


def score_distribution(scores: Any, taus: Any) -> np.ndarray[Any, Any]:
    """Performance profile: the fraction of all runs x tasks with score > tau, per tau
    (``rliable.library.create_performance_profile`` with ``use_score_distribution=True``)."""
    a = _as_matrix(scores)
    t = np.asarray(taus, dtype=float)
    out: np.ndarray[Any, Any] = (a.ravel()[None, :] > t[:, None]).mean(axis=1)
    return out


def performance_profile(scores: Any, taus: Any, reps: int = 2000, seed: int = 0, size: float = 0.95
                        ) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """The score distribution at ``taus`` with its stratified bootstrap CI: ``(point, low, high)``."""
    a = _as_matrix(scores)
    t = np.asarray(taus, dtype=float)
    boot = stratified_bootstrap(a, reps, seed).reshape(reps, -1)
    samples = (boot[:, None, :] > t[None, :, None]).mean(axis=2)
    low, high = _percentile_ci(samples, size)
    return score_distribution(a, t), low, high


def _difference(point_x: float, point_y: float, xm: np.ndarray[Any, Any], ym: np.ndarray[Any, Any], size: float,
                relative: bool) -> Interval:
    """``point_x - point_y`` (or ``point_x / point_y - 1`` with ``relative``) with the
    percentile interval of the bootstrap means ``xm``, ``ym``; a relative difference whose
    ``ym`` change sign is :data:`NAN_INTERVAL`."""
    if not relative:
        low, high = _percentile_ci(xm - ym, size)
        return Interval(point_x - point_y, float(low), float(high))
    if point_y == 0.0 or not np.all(np.sign(ym) == np.sign(point_y)):
        return NAN_INTERVAL
    low, high = _percentile_ci(xm / ym - 1.0, size)
    return Interval(point_x / point_y - 1.0, float(low), float(high))
