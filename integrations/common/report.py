"""The study report: per-task scores, rliable's aggregates with stratified bootstrap CIs.

A study is algorithms x tasks x seeds of training runs; this module reads their logs and
writes ``<name>.md``, ``<name>.csv`` and plots with the statistics of Agarwal et al.,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS 2021) and
their library ``rliable``:

* **score per task**: the success rate on tasks whose evaluation reports one, the return
  normalised as ``(R - random) / (expert - random)`` where reference returns are given
  (they win over the success rate: the user asked for them), else the raw return;
* **final score** (the last evaluation step every run of the task reached) and **AUC
  score** (area under the evaluation curve over those steps divided by their span, the
  time-averaged score);
* **aggregates** over runs and tasks: IQM, mean, median (of task means) and optimality
  gap, each with a 95% percentile interval of the stratified bootstrap (runs resampled with
  replacement within each task); across tasks only for success / normalised scores (raw
  returns of different tasks are never averaged);
* **probability of improvement** ``P(X > Y)`` (Mann-Whitney U over ``n_x * n_y`` pairs,
  ties count 1/2, averaged over tasks; scale-free, so it is aggregated over every task) with
  its interval from the independent stratified bootstrap of X's and Y's runs;
* **sample-efficiency curves** (IQM against environment steps with pointwise CI bands) and
  **performance profiles** (the fraction of runs with score above tau, with CI bands);
* the share of **uniform causal fits** (ACE's entropy is SAC's when every weight is 1)
  and of skipped fits per (task, algo), from each run's ``train.csv``.

The statistics follow ``rliable.metrics`` (``aggregate_iqm`` / ``aggregate_mean`` /
``aggregate_median`` / ``aggregate_optimality_gap`` / ``probability_of_improvement``) and
``rliable.library`` (``StratifiedBootstrap``, ``StratifiedIndependentBootstrap``,
``get_interval_estimates(method="percentile")``, ``create_performance_profile``) and the
tests check them against rliable's own functions. They are computed here, vectorised over
bootstrap replications with numpy, rather than by calling ``rliable.library``, for two
reasons: ``rliable`` 1.2 pins ``arch < 8``, whose import fails under pandas 3 (which lingam
brings in), and its bootstrap draws indices from numpy's *global* random state, so its
``random_state`` argument does not make an interval reproducible; here every interval is a
pure function of the scores, ``reps`` and ``seed``.

Run folders are ``<out>/<env-slug>/<algo>/seed_<seed>/`` with ``eval.csv``
(``step,return_mean,...,success_rate``), ``train.csv`` and ``config.json`` (``env``,
``algo``, ``seed``); only those three small files are needed, so a report can be rebuilt
from committed logs.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Aggregate metrics, in the order of the report's columns.
METRICS: tuple[str, ...] = ("iqm", "mean", "median", "optimality_gap")
#: Score kinds that are comparable across tasks (0 = nothing, 1 = solved / expert).
COMPARABLE: tuple[str, ...] = ("success", "normalised")
#: How the report names each score kind.
KINDS: dict[str, str] = {"success": "success rate", "normalised": "normalised return", "return": "raw return"}
#: A fit whose weights are all within this of 1 is uniform (ACE's entropy is SAC's).
UNIFORM_TOL = 1e-6


# ----------------------------------------------------------------------------- statistics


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


_NAN = Interval(math.nan, math.nan, math.nan)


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


# ----------------------------------------------------------------------------- parsing


def parse_refs(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Reference returns per task: ``["HalfCheetah-v5:random=-280,expert=12000"]`` ->
    ``{"HalfCheetah-v5": (-280.0, 12000.0)}``.

    The task may be omitted (``"random=0,expert=1"``): it is stored under ``"*"`` and used
    for every task without its own entry. Raises ValueError naming the bad item.

    >>> parse_refs(["HalfCheetah-v5:random=-280,expert=12000", "random=0,expert=1"])
    {'HalfCheetah-v5': (-280.0, 12000.0), '*': (0.0, 1.0)}
    """
    refs: dict[str, tuple[float, float]] = {}
    for item in items:
        task, sep, spec = item.rpartition(":")
        task = task.strip() if sep else "*"
        if sep and not task:
            raise ValueError(f"--ref {item!r}: empty task name before ':'")
        values: dict[str, float] = {}
        for part in spec.split(","):
            key, eq, value = part.partition("=")
            key = key.strip()
            if not eq or key not in ("random", "expert"):
                raise ValueError(f"--ref {item!r}: expected 'random=<number>,expert=<number>', got {part!r}")
            if key in values:
                raise ValueError(f"--ref {item!r}: {key!r} given twice")
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"--ref {item!r}: {key}={value!r} is not a number") from None
            if not math.isfinite(values[key]):
                raise ValueError(f"--ref {item!r}: {key}={value!r} is not finite")
        if set(values) != {"random", "expert"}:
            raise ValueError(f"--ref {item!r}: needs both random= and expert=, got {sorted(values)}")
        if values["expert"] == values["random"]:
            raise ValueError(f"--ref {item!r}: expert equals random ({values['random']}), nothing to normalise by")
        if task in refs:
            raise ValueError(f"--ref {item!r}: task {task!r} given twice")
        refs[task] = (values["random"], values["expert"])
    return refs


def parse_compare(items: Sequence[str]) -> list[tuple[str, str]]:
    """Pairs for P(X > Y): ``["ace:sac", "causal-sac:sac"]`` -> ``[("ace", "sac"), ("causal-sac", "sac")]``.

    Repeated pairs are kept once. Raises ValueError naming the bad item.
    """
    pairs: list[tuple[str, str]] = []
    for item in items:
        x, sep, y = item.partition(":")
        x, y = x.strip(), y.strip()
        if not sep or not x or not y or ":" in y:
            raise ValueError(f"--compare {item!r}: expected '<algo X>:<algo Y>', e.g. 'ace:sac'")
        if x == y:
            raise ValueError(f"--compare {item!r}: compares {x!r} with itself")
        if (x, y) not in pairs:
            pairs.append((x, y))
    return pairs


# ----------------------------------------------------------------------------- run logs


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _num(value: str | None) -> float:
    try:
        return float(value) if value not in (None, "") else math.nan
    except ValueError:
        return math.nan


@dataclass
class RunLog:
    """The logs of one run: its evaluations and the last state of its causal counters."""

    env: str
    algo: str
    seed: int
    path: Path
    steps: np.ndarray[Any, Any]
    returns: np.ndarray[Any, Any]
    success: np.ndarray[Any, Any]
    train: list[dict[str, str]] = field(default_factory=list)


def env_slug(env: str) -> str:
    """The run folder's name of an environment (``metaworld/reach`` -> ``metaworld-reach``)."""
    return env.replace("/", "-")


def find_runs(out: Path) -> list[RunLog]:
    """Every run under ``out`` (folders holding ``eval.csv``), with env / algo / seed from
    its ``config.json`` or else from the path ``<env-slug>/<algo>/seed_<seed>/``."""
    out = Path(out)
    if not out.is_dir():
        raise FileNotFoundError(f"no run folder {out}")
    runs: list[RunLog] = []
    from_path: list[bool] = []
    for path in sorted(out.rglob("eval.csv")):
        folder = path.parent
        config: dict[str, Any] = {}
        if (folder / "config.json").is_file():
            try:
                config = json.loads((folder / "config.json").read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(f"{folder / 'config.json'} is not valid JSON: {exc}") from None
        env, algo, seed = config.get("env"), config.get("algo"), config.get("seed")
        if env is None or algo is None or seed is None:
            if not folder.name.startswith("seed_") or folder.parent == out:
                raise ValueError(f"{folder}: no env/algo/seed in config.json and the path is not "
                                 f"<env>/<algo>/seed_<seed>/")
            try:
                seed = int(folder.name[5:]) if seed is None else seed
            except ValueError:
                raise ValueError(f"{folder}: cannot read a seed from {folder.name!r}") from None
            algo = folder.parent.name if algo is None else algo
            env = folder.parent.parent.name if env is None else env
        from_path.append("env" not in config)
        key = (str(env), str(algo), int(seed))
        rows = _read_csv(path)
        steps = np.array([_num(r.get("step")) for r in rows])
        keep = np.isfinite(steps)
        runs.append(RunLog(
            env=key[0], algo=key[1], seed=key[2], path=folder, steps=steps[keep].astype(np.int64),
            returns=np.array([_num(r.get("return_mean")) for r in rows])[keep],
            success=np.array([_num(r.get("success_rate")) for r in rows])[keep],
            train=_read_csv(folder / "train.csv")))
    if not runs:
        raise FileNotFoundError(f"no runs under {out}: no */eval.csv found (expected <env>/<algo>/seed_<seed>/eval.csv)")
    # a run without config.json knows only its env's folder name: give it the env name of
    # the runs whose config.json has one with that folder name
    named = {env_slug(e): e for e in {r.env for r, p in zip(runs, from_path, strict=True) if not p}}
    for run, p in zip(runs, from_path, strict=True):
        if p and run.env in named:
            run.env = named[run.env]
    keys = [(r.env, r.algo, r.seed) for r in runs]
    for key in set(keys):
        if keys.count(key) > 1:
            raise ValueError(f"run {key} found twice: " + ", ".join(str(r.path) for r in runs if (r.env, r.algo, r.seed) == key))
    return runs


def _last(rows: Sequence[Mapping[str, str]], column: str) -> float:
    """The last non-empty value of ``column`` (nan if none)."""
    for row in reversed(rows):
        v = _num(row.get(column))
        if math.isfinite(v):
            return v
    return math.nan


def _weight_columns(rows: Sequence[Mapping[str, str]]) -> list[str]:
    cols = list(rows[0].keys()) if rows else []
    return sorted((c for c in cols if c.startswith("causal_weight_")), key=lambda c: int(c.rsplit("_", 1)[1]))


def uniform_fits(train: Sequence[Mapping[str, str]]) -> dict[str, Any]:
    """Uniform and skipped causal fits of one run from its ``train.csv`` rows.

    Returns ``{"fits", "uniform", "skipped", "spread", "source"}``. With the logged counters
    (``causal/uniform_fits``, ``causal_fits`` or ``causal/fits``; ``causal/skipped_fits`` or ``causal_skips``)
    their last values are used (``source="counter"``). Otherwise the fits are detected in
    the logged rows (``source="rows"``): a row where ``causal_fits`` grew shows the newest
    fit's weights, uniform when every ``causal_weight_<i>`` is within 1e-6 of 1; fits that a
    later fit replaced before the next row are not seen, so ``fits`` counts the seen ones.
    Without even ``causal_fits`` (an agent that logs only its weights), a fit is a change of
    the logged weights (``source="weight changes"``): the changes seen and those to all 1;
    a uniform fit that follows a uniform one cannot be seen there.
    With the counters but no fit count (logs written before the agents logged ``causal/fits``), ``uniform`` and
    ``skipped`` are the counters and ``fits`` is nan (``source="counter, no fit count"``).
    Runs without causal columns (plain SAC) give ``source="none"`` and nan counts.
    ``spread`` is max/min of the last logged weights (``causal/weight_spread`` if logged).
    """
    out: dict[str, Any] = {"fits": math.nan, "uniform": math.nan, "skipped": math.nan, "spread": math.nan,
                           "source": "none"}
    if not train:
        return out
    wcols = _weight_columns(train)
    fits = _last(train, "causal_fits")
    if not math.isfinite(fits):
        fits = _last(train, "causal/fits")  # the reference agents log the count under causal/
    skipped = _last(train, "causal/skipped_fits")
    if not math.isfinite(skipped):
        skipped = _last(train, "causal_skips")
    spread = _last(train, "causal/weight_spread")
    if not math.isfinite(spread) and wcols:
        for row in reversed(train):
            w = np.array([_num(row.get(c)) for c in wcols])
            if np.isfinite(w).all() and w.min() > 0:
                spread = float(w.max() / w.min())
                break
    out["spread"] = spread
    uniform = _last(train, "causal/uniform_fits")
    if math.isfinite(uniform) and math.isfinite(fits):
        out.update(fits=fits, uniform=uniform, skipped=skipped if math.isfinite(skipped) else 0.0, source="counter")
        return out
    if math.isfinite(uniform):
        # the reference agents log the uniform / skipped counters but not the number of fits:
        # the counters are exact, the number of fits is unknown (nan), never guessed
        out.update(uniform=uniform, skipped=skipped if math.isfinite(skipped) else 0.0, source="counter, no fit count")
        return out
    if not wcols:
        return out
    if not math.isfinite(fits):
        # no fit counter (an agent that logs only its weights): a fit shows as a change of
        # the logged weights; a uniform fit after a uniform one (or before any change) is
        # invisible, so this counts the changes seen
        changes = n_uniform = 0
        prev: np.ndarray[Any, Any] | None = None
        for row in train:
            w = np.array([_num(row.get(c)) for c in wcols])
            if not np.isfinite(w).all():
                continue
            if prev is not None and np.any(np.abs(w - prev) > UNIFORM_TOL):
                changes += 1
                n_uniform += int(np.all(np.abs(w - 1.0) <= UNIFORM_TOL))
            prev = w
        out.update(fits=float(changes), uniform=float(n_uniform), skipped=skipped if math.isfinite(skipped) else 0.0,
                   source="weight changes")
        return out
    seen = n_uniform = 0
    previous = 0.0
    for row in train:
        count = _num(row.get("causal_fits"))
        if not math.isfinite(count) or count <= previous:
            continue
        previous = count
        w = np.array([_num(row.get(c)) for c in wcols])
        if not np.isfinite(w).all():
            continue
        seen += 1
        n_uniform += int(np.all(np.abs(w - 1.0) <= UNIFORM_TOL))
    out.update(fits=float(seen), uniform=float(n_uniform), skipped=skipped if math.isfinite(skipped) else 0.0,
               source="rows")
    return out


# ----------------------------------------------------------------------------- the study's scores


def time_average(steps: np.ndarray[Any, Any], values: np.ndarray[Any, Any]) -> float:
    """Area under the curve divided by its step span (the value itself for one point)."""
    if len(steps) == 0:
        return math.nan
    if len(steps) == 1:
        return float(values[0])
    return float(np.trapezoid(values, steps) / (steps[-1] - steps[0]))


@dataclass
class TaskScores:
    """The runs of one task on its common evaluation steps."""

    env: str
    kind: str  # "success", "normalised" or "return"
    steps: np.ndarray[Any, Any]
    #: algo -> (seeds, curves (runs, steps) of the score, raw returns (runs, steps), success (runs, steps))
    algos: dict[str, tuple[list[int], np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]]
    runs: dict[str, list[RunLog]]

    def final(self, algo: str) -> np.ndarray[Any, Any]:
        return self.algos[algo][1][:, -1]

    def auc(self, algo: str) -> np.ndarray[Any, Any]:
        return np.array([time_average(self.steps, c) for c in self.algos[algo][1]])


def _ref_for(env: str, refs: Mapping[str, tuple[float, float]]) -> tuple[float, float] | None:
    for key in (env, env_slug(env), "*"):
        if key in refs:
            return refs[key]
    return None


def build_tasks(runs: Sequence[RunLog], refs: Mapping[str, tuple[float, float]], notes: list[str]) -> list[TaskScores]:
    """Group runs by task, truncate them to the task's common steps and score them."""
    by_env: dict[str, list[RunLog]] = {}
    for run in runs:
        by_env.setdefault(run.env, []).append(run)
    unused = set(refs) - {"*"} - {k for env in by_env for k in (env, env_slug(env))}
    if unused:
        notes.append(f"--ref given for tasks without runs (ignored): {', '.join(sorted(unused))}.")
    tasks: list[TaskScores] = []
    for env, env_runs in by_env.items():
        empty = [r for r in env_runs if len(r.steps) == 0]
        for r in empty:
            notes.append(f"{env}: {r.algo} seed {r.seed} has no evaluation yet ({r.path / 'eval.csv'}); left out.")
        env_runs = [r for r in env_runs if len(r.steps)]
        if not env_runs:
            continue
        common = sorted(set.intersection(*(set(r.steps.tolist()) for r in env_runs)))
        if not common:
            notes.append(f"{env}: its runs share no evaluation step; task left out.")
            continue
        last = common[-1]
        if any(len(r.steps) > len(common) for r in env_runs):
            limiting = [r for r in env_runs if len(set(r.steps.tolist())) == len(common)]
            names = [f"{r.algo} seed {r.seed} ({len(r.steps)} evals to step {int(r.steps.max()):,})" for r in limiting]
            if len(names) > 6:
                names = [*names[:6], f"{len(names) - 6} more"]
            others = max(int(r.steps.max()) for r in env_runs)
            notes.append(f"{env}: runs have different evaluation steps (up to step {others:,}); all runs of the task "
                         f"are truncated to the {len(common)} steps they share (to step {last:,}), "
                         + (f"set by {', '.join(names)}." if names else "as their evaluation grids differ."))
        steps = np.asarray(common, dtype=np.int64)

        def on_common(r: RunLog, values: np.ndarray[Any, Any], steps: np.ndarray[Any, Any] = steps) -> np.ndarray[Any, Any]:
            index = {int(s): i for i, s in enumerate(r.steps.tolist())}
            return np.array([values[index[int(s)]] for s in steps])

        returns = {id(r): on_common(r, r.returns) for r in env_runs}
        success = {id(r): on_common(r, r.success) for r in env_runs}
        ref = _ref_for(env, refs)
        has_success = [np.isfinite(success[id(r)]).all() for r in env_runs]
        if ref is not None:
            kind = "normalised"
            if any(has_success):
                notes.append(f"{env}: scored by the normalised return (--ref given), not by its success rate.")
        elif all(has_success):
            kind = "success"
        else:
            kind = "return"
            if any(has_success):
                missing = [f"{r.algo} seed {r.seed}" for r, ok in zip(env_runs, has_success, strict=True) if not ok]
                notes.append(f"{env}: success rate missing (nan) at some common steps in {len(missing)} of "
                             f"{len(env_runs)} runs ({', '.join(missing)}); the task is scored by its raw return.")
        bad = [f"{r.algo} seed {r.seed}" for r in env_runs if not np.isfinite(returns[id(r)]).all()]
        if bad and kind != "success":
            notes.append(f"{env}: non-finite evaluation return in {', '.join(bad)}; those runs are left out.")
        algos: dict[str, tuple[list[int], np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]] = {}
        kept: dict[str, list[RunLog]] = {}
        for r in sorted(env_runs, key=lambda r: (r.algo, r.seed)):
            if kind != "success" and not np.isfinite(returns[id(r)]).all():
                continue
            kept.setdefault(r.algo, []).append(r)
        for algo, rs in kept.items():
            ret = np.stack([returns[id(r)] for r in rs])
            suc = np.stack([success[id(r)] for r in rs])
            if kind == "success":
                score = suc
            elif kind == "normalised":
                assert ref is not None
                score = (ret - ref[0]) / (ref[1] - ref[0])
            else:
                score = ret
            algos[algo] = ([r.seed for r in rs], score, ret, suc)
        if algos:
            counts = {a: len(v[0]) for a, v in algos.items()}
            if len(set(counts.values())) > 1:
                notes.append(f"{env}: algorithms have different numbers of seeds ("
                             + ", ".join(f"{a} {n}" for a, n in counts.items()) + ").")
            tasks.append(TaskScores(env, kind, steps, algos, kept))
    if not tasks:
        raise ValueError("no task has evaluations that every one of its runs reached; nothing to report")
    return tasks


# ----------------------------------------------------------------------------- the report


def _mean_std(values: np.ndarray[Any, Any]) -> tuple[float, float]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _digits(kind: str) -> int:
    return 1 if kind == "return" else 2


def _cell_stats(scores: np.ndarray[Any, Any], kind: str, reps: int, seed: int) -> dict[str, Interval]:
    metrics = METRICS if kind in COMPARABLE else ("iqm", "mean", "median")
    stats = interval_estimates(scores[:, None], metrics, reps, seed)
    return {m: stats.get(m, _NAN) for m in METRICS}


def _aggregate_matrix(tasks: Sequence[TaskScores], algo: str, which: str, notes: list[str] | None
                      ) -> tuple[np.ndarray[Any, Any], list[list[int]]] | None:
    """(runs, tasks) matrix of ``algo`` over ``tasks``; tasks must share the number of runs,
    so each task keeps its first ``min`` seeds (noted)."""
    if not all(algo in t.algos for t in tasks):
        return None
    cols = [t.final(algo) if which == "final" else t.auc(algo) for t in tasks]
    seeds = [t.algos[algo][0] for t in tasks]
    n = min(len(c) for c in cols)
    if notes is not None and len({len(c) for c in cols}) > 1:
        notes.append(f"aggregate of {algo}: tasks have different numbers of seeds ("
                     + ", ".join(f"{t.env} {len(c)}" for t, c in zip(tasks, cols, strict=True))
                     + f"); each task's {n} lowest seeds are used (rliable needs a runs x tasks matrix).")
    return np.stack([c[:n] for c in cols], axis=1), [s[:n] for s in seeds]


def _csv_columns() -> list[str]:
    cols = ["env", "algo", "score", "tasks", "seeds", "seed_list", "final_step", "evals"]
    for p in ("final", "auc"):
        cols += [f"{p}_mean", f"{p}_std"]
        for m in METRICS:
            cols += [f"{p}_{m}", f"{p}_{m}_low", f"{p}_{m}_high"]
    cols += ["final_return_mean", "final_return_std", "final_success_mean", "final_success_std", "final_per_seed",
             "causal_fits", "uniform_fits", "uniform_share", "skipped_fits", "weight_spread", "uniform_source"]
    return cols


def _put(row: dict[str, Any], prefix: str, stats: Mapping[str, Interval]) -> None:
    for m, iv in stats.items():
        row[f"{prefix}_{m}"], row[f"{prefix}_{m}_low"], row[f"{prefix}_{m}_high"] = iv.point, iv.low, iv.high


def _causal_summary(runs: Sequence[RunLog]) -> dict[str, Any]:
    per_run = [uniform_fits(r.train) for r in runs]
    sources = sorted({p["source"] for p in per_run if p["source"] != "none"})
    counted = [p for p in per_run if p["source"] != "none"]
    if not counted:
        return {"causal_fits": math.nan, "uniform_fits": math.nan, "uniform_share": math.nan,
                "skipped_fits": math.nan, "weight_spread": math.nan, "uniform_source": "none"}
    fits = sum(p["fits"] for p in counted)
    uniform = sum(p["uniform"] for p in counted)
    spreads = [p["spread"] for p in counted if math.isfinite(p["spread"])]
    return {"causal_fits": fits, "uniform_fits": uniform, "uniform_share": uniform / fits if fits else math.nan,
            "skipped_fits": sum(p["skipped"] for p in counted),
            "weight_spread": float(np.mean(spreads)) if spreads else math.nan,
            "uniform_source": "+".join(sources) + (f" ({len(counted)} of {len(runs)} runs)" if len(counted) < len(runs) else "")}


def _uniform_cell(row: Mapping[str, Any]) -> str:
    if row["uniform_source"] == "none":
        return "–"
    fits, uniform, skipped = row["causal_fits"], row["uniform_fits"], row["skipped_fits"]
    spread = row.get("weight_spread", math.nan)
    tail = f"; {int(skipped)} skipped" + (f"; max/min w {spread:.2f}" if math.isfinite(spread) else "")
    if not math.isfinite(fits):  # counters without a fit count
        return f"{int(uniform)} uniform (fits not counted){tail}"
    share = f"{uniform / fits:.0%}" if fits else "–"
    return f"{int(uniform)} of {int(fits)} ({share}){tail}"


def _score_axis(ax: Any, kind: str, group: Sequence[TaskScores]) -> None:
    """The y axis of a curve panel: a success rate on [0, 1] only (no negative success
    rates), a raw return with its zero line (the reference an untrained or
    do-nothing policy sits near on locomotion tasks); and, when every run of every arm has
    the same value at every evaluation (lines drawn on top of each other), a note saying so."""
    if all(t.kind == "success" for t in group):
        ax.set_ylim(0.0, 1.0)
        for line in ax.get_lines():
            line.set_clip_on(False)  # a curve at exactly 0 or 1 stays visible on the frame
    elif all(t.kind == "return" for t in group):
        ax.axhline(0.0, color="black", lw=0.8, ls="--", label="return 0", gid="zero_line")
    values = np.concatenate([t.algos[a][1].ravel() for t in group for a in t.algos])
    if values.size and np.all(values == values[0]):
        ax.text(0.5, 0.5, f"every run of every arm: {values[0]:g} at every evaluation", transform=ax.transAxes,
                ha="center", va="center", fontsize=8, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def _plot(tasks: Sequence[TaskScores], comparable: Sequence[TaskScores], algos: Sequence[str], results: Path,
          name: str, reps: int, seed: int, notes: list[str]) -> list[Path]:
    """``<name>.png`` (IQM curves with CI bands) and ``<name>_profiles.png`` (performance profiles)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        notes.append("matplotlib is not installed: no plots.")
        return []
    colors = {a: f"C{i}" for i, a in enumerate(algos)}
    panels: list[tuple[str, str, list[TaskScores]]] = [(t.env, KINDS[t.kind], [t]) for t in tasks]
    agg_steps: np.ndarray[Any, Any] | None = None
    if len(comparable) >= 2:
        shared = sorted(set.intersection(*(set(t.steps.tolist()) for t in comparable)))
        if len(shared) >= 2:
            agg_steps = np.asarray(shared)
            panels.append((f"aggregate of {len(comparable)} tasks", "score",
                           list(comparable)))
        else:
            notes.append("no aggregate IQM curve: the comparable tasks share fewer than 2 evaluation steps.")
    paths: list[Path] = []
    # sample-efficiency curves
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    for ax, (title, kind, group) in zip(axes[0], panels, strict=True):
        for algo in algos:
            if not all(algo in t.algos for t in group):
                continue
            if len(group) == 1:
                steps, curves = group[0].steps, group[0].algos[algo][1][:, None, :]
            else:
                assert agg_steps is not None
                steps = agg_steps
                cols = []
                for t in group:
                    pos = np.searchsorted(t.steps, agg_steps)
                    cols.append(t.algos[algo][1][:, pos])
                n = min(len(c) for c in cols)
                curves = np.stack([c[:n] for c in cols], axis=1)
            point, low, high = iqm_curve(curves, reps, seed)
            if len(group) == 1:  # one task: each seed's own curve, faint, under the IQM
                for run in curves[:, 0, :]:
                    ax.plot(steps, run, color=colors[algo], lw=0.6, alpha=0.3, gid=f"seed_{algo}")
            ax.plot(steps, point, color=colors[algo], lw=1.8, label=f"{algo} (IQM of {curves.shape[0]} runs)",
                    gid=f"iqm_{algo}")
            ax.fill_between(steps, low, high, color=colors[algo], alpha=0.2, linewidth=0)
        _score_axis(ax, kind, group)
        ax.set_title(f"{title}: IQM of {kind}", fontsize=9)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(kind)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{', '.join(algos)}: IQM over runs (x tasks), thin lines: single runs, band: 95% stratified "
                 f"bootstrap CI ({reps} reps)", fontsize=9)
    fig.tight_layout()
    paths.append(results / f"{name}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    # performance profiles of the final scores
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    for ax, (title, kind, group) in zip(axes[0], panels, strict=True):
        mats = {a: mat[0] for a in algos if (mat := _aggregate_matrix(group, a, "final", None)) is not None}
        if not mats:
            continue
        values = np.concatenate([m.ravel() for m in mats.values()])
        lo, hi = float(values.min()), float(values.max())
        if all(t.kind in COMPARABLE for t in group):  # scores on [0, 1]: show the whole range
            lo, hi = min(lo, 0.0), max(hi, 1.0)
        taus = np.linspace(lo, hi, 81) if hi > lo else np.array([lo - 0.5, lo, lo + 0.5])
        for algo, m in mats.items():
            point, low, high = performance_profile(m, taus, reps, seed)
            ax.plot(taus, point, color=colors[algo], label=f"{algo} (n={m.shape[0]})")
            ax.fill_between(taus, low, high, color=colors[algo], alpha=0.2, linewidth=0)
        ax.set_title(f"{title}: final {kind}", fontsize=9)
        ax.set_xlabel("score threshold tau")
        ax.set_ylabel("fraction of runs with score > tau")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("performance profiles (score distributions), band: 95% CI", fontsize=9)
    fig.tight_layout()
    paths.append(results / f"{name}_profiles.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def write_report(out: Path, results: Path, *, name: str = "study", refs: Mapping[str, tuple[float, float]] | None = None,
                 compare: Sequence[tuple[str, str]] = (), header: str = "", reps: int = 2000, seed: int = 0,
                 plots: bool = True, envs: Sequence[str] | None = None, algos: Sequence[str] | None = None
                 ) -> dict[str, Any]:
    """Read every run under ``out`` and write ``<name>.md``, ``<name>.csv``,
    ``<name>_improvement.csv`` and the plots into ``results``.

    Args:
        out: root of the run folders (``<env-slug>/<algo>/seed_<seed>/eval.csv``).
        results: folder of the report files (created).
        name: stem of the report files.
        refs: ``{task: (random, expert)}`` reference returns (see :func:`parse_refs`).
        compare: ``(X, Y)`` pairs for P(X > Y) (see :func:`parse_compare`).
        header: markdown placed at the top (the study's command, say).
        reps: bootstrap replications of every interval.
        seed: seed of the bootstrap draws.
        plots: also write the PNGs (needs matplotlib).
        envs, algos: report only these tasks / algorithms (None: every run under ``out``;
            a study folder can hold runs of earlier studies).

    Returns:
        A summary: ``{"md", "csv", "improvement_csv", "pngs", "tasks": {env: kind}, "rows",
        "aggregate": {which: {algo: {metric: Interval}}}, "improvement": [...], "notes",
        "reps", "seed"}``.

    Raises:
        FileNotFoundError: ``out`` holds no run.
        ValueError: a compared algorithm has no runs, or no task has common evaluations.
    """
    refs = dict(refs or {})
    notes: list[str] = []
    runs = find_runs(Path(out))
    if envs is not None or algos is not None:
        wanted_envs = None if envs is None else {k for e in envs for k in (e, env_slug(e))}
        kept = [r for r in runs if (wanted_envs is None or r.env in wanted_envs) and (algos is None or r.algo in algos)]
        if not kept:
            raise FileNotFoundError(f"no runs under {out} for envs {envs} and algos {algos} "
                                    f"(found {sorted({(r.env, r.algo) for r in runs})})")
        if len(kept) < len(runs):
            notes.append(f"{len(runs) - len(kept)} runs under {out} of other tasks / algorithms are left out.")
        runs = kept
    tasks = build_tasks(runs, refs, notes)
    algos = list(dict.fromkeys(a for t in tasks for a in sorted(t.algos)))
    for x, y in compare:
        for a in (x, y):
            if a not in algos:
                raise ValueError(f"--compare {x}:{y}: no runs of algorithm {a!r} under {out} (found {algos})")
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)

    rows: list[dict[str, Any]] = []
    for t in tasks:
        for algo, (seeds, _score, ret, suc) in t.algos.items():
            row: dict[str, Any] = {"env": t.env, "algo": algo, "score": t.kind, "tasks": 1, "seeds": len(seeds),
                                   "seed_list": " ".join(map(str, seeds)), "final_step": int(t.steps[-1]),
                                   "evals": len(t.steps)}
            for prefix, values in (("final", t.final(algo)), ("auc", t.auc(algo))):
                row[f"{prefix}_mean"], row[f"{prefix}_std"] = _mean_std(values)
                _put(row, prefix, _cell_stats(values, t.kind, reps, seed))
            row["final_return_mean"], row["final_return_std"] = _mean_std(ret[:, -1])
            row["final_success_mean"], row["final_success_std"] = _mean_std(suc[:, -1])
            row["final_per_seed"] = " ".join(f"{x:.3g}" for x in t.final(algo))
            row.update(_causal_summary(t.runs[algo]))
            rows.append(row)

    comparable = [t for t in tasks if t.kind in COMPARABLE]
    raw = [t.env for t in tasks if t.kind not in COMPARABLE]
    aggregates: dict[str, dict[str, dict[str, Interval]]] = {"final": {}, "auc": {}}
    if len(comparable) >= 2:
        if raw:
            notes.append(f"aggregates over tasks leave out {', '.join(raw)}: scored by raw return, which is not "
                         "comparable across tasks (pass --ref random=...,expert=... to normalise it).")
        for algo in algos:
            per = {}
            for which in ("final", "auc"):
                m = _aggregate_matrix(comparable, algo, which, notes if which == "final" else None)
                if m is None:
                    continue
                aggregates[which][algo] = per[which] = interval_estimates(m[0], METRICS, reps, seed)
            if not per:
                notes.append(f"no aggregate for {algo}: it has no runs on some of the comparable tasks.")
                continue
            mf = _aggregate_matrix(comparable, algo, "final", None)
            assert mf is not None
            row = {"env": "aggregate", "algo": algo, "score": "/".join(sorted({t.kind for t in comparable})),
                   "tasks": len(comparable), "seeds": mf[0].shape[0], "seed_list": "",
                   "final_step": "", "evals": ""}
            for which, stats in per.items():
                mat = _aggregate_matrix(comparable, algo, which, None)
                assert mat is not None
                row[f"{which}_mean"], row[f"{which}_std"] = _mean_std(mat[0].mean(axis=1))
                _put(row, which, stats)
            row.update(_causal_summary([r for t in comparable for r in t.runs[algo]]))
            rows.append(row)
    elif tasks:
        notes.append("no aggregate over tasks: " + (
            f"only {len(comparable)} task has success / normalised scores" if comparable else
            "every task is scored by its raw return, which is not comparable across tasks") + "; per-task results only.")

    improvement: list[dict[str, Any]] = []
    for x, y in compare:
        shared = [t for t in tasks if x in t.algos and y in t.algos]
        for t in shared:
            item: dict[str, Any] = {"x": x, "y": y, "task": t.env, "tasks": 1, "runs_x": len(t.final(x)),
                                    "runs_y": len(t.final(y))}
            for which in ("final", "auc"):
                iv = probability_of_improvement_interval(getattr(t, which)(x), getattr(t, which)(y), reps, seed)
                item |= {f"{which}_p": iv.point, f"{which}_low": iv.low, f"{which}_high": iv.high}
            improvement.append(item)
        if len(shared) >= 2:
            item = {"x": x, "y": y, "task": f"all {len(shared)} tasks", "tasks": len(shared),
                    "runs_x": _span(len(t.final(x)) for t in shared), "runs_y": _span(len(t.final(y)) for t in shared)}
            for which in ("final", "auc"):
                iv = probability_of_improvement_tasks([getattr(t, which)(x) for t in shared],
                                                      [getattr(t, which)(y) for t in shared], reps, seed)
                item |= {f"{which}_p": iv.point, f"{which}_low": iv.low, f"{which}_high": iv.high}
            improvement.append(item)
        if not shared:
            notes.append(f"P({x} > {y}): no task has runs of both.")

    pngs = _plot(tasks, comparable, algos, results, name, reps, seed, notes) if plots else []

    columns = _csv_columns()
    csv_path = results / f"{name}.csv"
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k, "")) for k in columns})
    imp_path = results / f"{name}_improvement.csv"
    with open(imp_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["x", "y", "task", "tasks", "runs_x", "runs_y", "final_p", "final_low",
                                                "final_high", "auc_p", "auc_low", "auc_high"])
        writer.writeheader()
        for item in improvement:
            writer.writerow({k: _csv_value(v) for k, v in item.items()})

    text = _markdown(tasks, rows, improvement, notes, header, reps, seed, name, pngs)
    md_path = results / f"{name}.md"
    md_path.write_text(text)
    return {"md": md_path, "csv": csv_path, "improvement_csv": imp_path, "pngs": pngs,
            "tasks": {t.env: t.kind for t in tasks}, "rows": rows, "aggregate": aggregates,
            "improvement": improvement, "notes": notes, "reps": reps, "seed": seed, "text": text}


def _span(counts: Any) -> str:
    """``3`` or ``2-4``: the numbers of runs of the tasks."""
    c = sorted(set(counts))
    return str(c[0]) if len(c) == 1 else f"{c[0]}-{c[-1]}"


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return v


def _iv(row: Mapping[str, Any], key: str, digits: int) -> str:
    return Interval(row.get(key, math.nan), row.get(f"{key}_low", math.nan), row.get(f"{key}_high", math.nan)).format(digits)


def _pm(row: Mapping[str, Any], key: str, digits: int) -> str:
    m, s = row.get(f"{key}_mean", math.nan), row.get(f"{key}_std", math.nan)
    return "–" if not math.isfinite(m) else f"{m:.{digits}f} ± {s:.{digits}f}"


def _markdown(tasks: Sequence[TaskScores], rows: Sequence[Mapping[str, Any]], improvement: Sequence[Mapping[str, Any]],
              notes: Sequence[str], header: str, reps: int, seed: int, name: str, pngs: Sequence[Path]) -> str:
    kinds = KINDS
    lines = [header, ""] if header else []
    lines += ["## Per task", "",
              "| env | algo | score | seeds | steps (evals) | final mean ± std | final IQM [95% CI] | "
              "final optimality gap [95% CI] | AUC mean ± std | AUC IQM [95% CI] | uniform causal fits |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        if row["env"] == "aggregate":
            continue
        d = _digits(row["score"])
        lines.append(f"| {row['env']} | {row['algo']} | {kinds[row['score']]} | {row['seeds']} | "
                     f"{row['final_step']:,} ({row['evals']}) | {_pm(row, 'final', d)} | {_iv(row, 'final_iqm', d)} | "
                     f"{_iv(row, 'final_optimality_gap', d)} | {_pm(row, 'auc', d)} | {_iv(row, 'auc_iqm', d)} | "
                     f"{_uniform_cell(row)} |")
    agg = [r for r in rows if r["env"] == "aggregate"]
    if agg:
        lines += ["", f"## Aggregate over {agg[0]['tasks']} tasks ({agg[0]['score']} scores)", "",
                  "| algo | runs per task | score | IQM [95% CI] | mean [95% CI] | median [95% CI] | "
                  "optimality gap [95% CI] | mean ± std over seeds | uniform causal fits |",
                  "|---|---:|---|---:|---:|---:|---:|---:|---|"]
        for row in agg:
            for p in ("final", "auc"):
                lines.append(f"| {row['algo']} | {row['seeds']} | {p} | {_iv(row, f'{p}_iqm', 2)} | "
                             f"{_iv(row, f'{p}_mean', 2)} | {_iv(row, f'{p}_median', 2)} | "
                             f"{_iv(row, f'{p}_optimality_gap', 2)} | {_pm(row, p, 2)} | "
                             f"{_uniform_cell(row) if p == 'final' else ''} |")
    if improvement:
        lines += ["", "## Probability of improvement", "",
                  "| X | Y | task | runs X / Y | P(X > Y), final [95% CI] | P(X > Y), AUC [95% CI] |",
                  "|---|---|---|---:|---:|---:|"]
        for item in improvement:
            final, auc = (Interval(item[f"{w}_p"], item[f"{w}_low"], item[f"{w}_high"]) for w in ("final", "auc"))
            lines.append(f"| {item['x']} | {item['y']} | {item['task']} | {item['runs_x']} / {item['runs_y']} | "
                         f"{final.format(2)} | {auc.format(2)} |")
    lines += ["", "## How to read this", "",
              "Score per task: " + "; ".join(f"{t.env}: {kinds[t.kind]}" for t in tasks) + ". The success rate is the "
              "fraction of evaluation episodes that reached the task's success flag; the normalised return is "
              "(R - random) / (expert - random) with the given reference returns; a raw return is only compared "
              "within its task (aggregates across tasks use success / normalised scores only).",
              "",
              "Final: the score at the last evaluation step every run of the task reached ('steps'; 'evals' is the "
              "number of common evaluations). AUC: the area under the score's evaluation curve over those steps "
              "divided by their span (the time-averaged score). Mean ± std: over seeds, sample std (ddof 1); in "
              "the aggregate table, of each run's mean over the tasks (the k-th lowest seed of every task form run k).",
              "",
              "IQM: interquartile mean (25% trimmed mean over runs x tasks, int(0.25 N) values cut at each end, as "
              "scipy.stats.trim_mean and rliable). Median: of the per-task means (rliable's; for one task, its mean). Optimality gap: 1 - mean(min(score, "
              "1)), for success / normalised scores only. P(X > Y): the chance that a run of X beats a run of Y on a "
              "task (ties 1/2), averaged over tasks; it is scale-free, so it covers raw-return tasks too.",
              "",
              f"Intervals: 95% percentile intervals of the stratified bootstrap (runs resampled with replacement "
              f"within each task; X and Y independently for P(X > Y)), {reps} replications, seed {seed} "
              "(Agarwal et al., NeurIPS 2021; rliable). With one seed an interval is the point itself.",
              "",
              "Uniform causal fits: fits whose weights were all 1 (within 1e-6), when ACE's causality-aware entropy "
              "is plain SAC's, summed over the cell's seeds, with the skipped fits (constant reward, e.g. before a "
              "sparse task's first success); from each run's last train.csv row (counter 'causal/uniform_fits' / "
              "'causal_fits'), or detected in the logged causal_weight_* rows where the counter is absent (only "
              "the fits current at a logged row are seen; 'weight changes': without a fit counter, the changes of "
              "the logged weights, where a uniform fit after a uniform one is invisible). 'max/min w': the spread of the last logged weights, mean "
              "over the seeds (1 = uniform). Source per cell: "
              + ("; ".join(f"{r['env']} {r['algo']}: {r['uniform_source']}" for r in rows
                           if r["env"] != "aggregate" and r["uniform_source"] != "none") or "no causal fits logged")
              + "."]
    if pngs:
        lines += ["", "Plots: " + ", ".join(f"`{p.name}`" for p in pngs) + " (IQM curves with CI bands; "
                  "performance profiles of the final scores)."]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", f"Files: `{name}.csv` (one row per task x algo, plus aggregate rows), `{name}_improvement.csv`."]
    return "\n".join(lines) + "\n"


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m integrations.common.report OUT [--results DIR] [--ref ...] [--compare ...]``."""
    import argparse

    from integrations.cli import prog

    p = argparse.ArgumentParser(prog=prog("python -m integrations.common.report"), description="Rebuild a study report from its run folders.")
    p.add_argument("out", type=Path)
    p.add_argument("--results", type=Path, default=None)
    p.add_argument("--name", default="study")
    p.add_argument("--ref", nargs="*", default=[])
    p.add_argument("--compare", nargs="*", default=[])
    p.add_argument("--reps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        summary = write_report(args.out, args.results or args.out, name=args.name, refs=parse_refs(args.ref),
                               compare=parse_compare(args.compare), reps=args.reps, seed=args.seed)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary["text"])
    return 0


if __name__ == "__main__":
    sys.exit(_main())
