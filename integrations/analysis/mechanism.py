"""The paper's mechanism figures for a study: gradient dormancy and causal weights over training.

The paper backs its two mechanisms with figures, not only returns: the gradient dormancy
degree of the policy (Definition 3.2) is high early in SAC's training and the
dormancy-guided reset lowers it (its Figures 5 and 17), and the causal weights of the
action dimensions change over training (its Figure 2). For a folder of study runs
(``<env>/<algo>/seed_<k>/train.csv``, as :func:`integrations.analysis.logs.find_runs`
reads them) this module computes, per task:

* :func:`dormancy_curves`: per algorithm, the logged ``dormancy`` (the policy's gradient
  dormancy, measured every ``--log-every`` steps by every SAC-based agent of ours, with or
  without the reset) at the steps every seed logged: each seed's trace, the mean over seeds
  and a 95% Student-t interval of that mean;
* :func:`causal_weight_curves`: per algorithm with causal weights, the mean over seeds of
  each action dimension's weight ``causal_weight_i`` at the logged steps;

and draws them (:func:`mechanism_figure`, one PNG per task). Command line::

    python -m integrations.analysis.mechanism RUNS --results OUT
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from integrations.analysis.plots import _pyplot

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["Curves", "causal_weight_curves", "dormancy_curves", "mechanism_figure", "write_mechanism_figures", "main"]

DORMANCY_KEY = "dormancy"
WEIGHT_PREFIX = "causal_weight_"


@dataclass(frozen=True)
class Curves:
    """One algorithm's curves on one task: ``per_seed`` is ``(seeds, steps)`` (or, for the
    causal weights, ``(seeds, steps, action_dim)``); ``mean`` averages the seeds; ``lo`` and
    ``hi`` bound the mean's 95% Student-t interval (nan with one seed)."""

    steps: np.ndarray[Any, Any]
    seeds: list[int]
    per_seed: np.ndarray[Any, Any]
    mean: np.ndarray[Any, Any]
    lo: np.ndarray[Any, Any]
    hi: np.ndarray[Any, Any]


def _num(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _series(train: Sequence[Mapping[str, Any]], key: str) -> dict[int, float]:
    """``{step: value}`` of the rows where ``key`` is a finite number."""
    out: dict[int, float] = {}
    for row in train:
        step, value = _num(row.get("step")), _num(row.get(key))
        if math.isfinite(step) and math.isfinite(value):
            out[int(step)] = value
    return out


def _t_interval(values: np.ndarray[Any, Any]) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """Mean over axis 0 and its 95% Student-t interval."""
    from scipy import stats

    mean = values.mean(axis=0)
    n = values.shape[0]
    if n < 2:
        nan = np.full_like(mean, np.nan, dtype=float)
        return mean, nan, nan
    half = stats.t.ppf(0.975, n - 1) * values.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def _group(runs: Sequence[Any]) -> dict[str, dict[str, list[Any]]]:
    groups: dict[str, dict[str, list[Any]]] = {}
    for run in runs:
        groups.setdefault(run.env, {}).setdefault(run.algo, []).append(run)
    for by_algo in groups.values():
        for group in by_algo.values():
            group.sort(key=lambda r: r.seed)
    return groups


def dormancy_curves(runs: Sequence[Any]) -> dict[str, dict[str, Curves]]:
    """``{env: {algo: Curves}}`` of the policy's gradient dormancy (``dormancy`` in ``train.csv``)
    at the steps every seed of that task and algorithm logged; algorithms that logged none
    are left out."""
    out: dict[str, dict[str, Curves]] = {}
    for env, by_algo in _group(runs).items():
        for algo, group in sorted(by_algo.items()):
            series = [_series(r.train, DORMANCY_KEY) for r in group]
            common = sorted(set.intersection(*(set(s) for s in series))) if series else []
            if not common:
                continue
            values = np.array([[s[step] for step in common] for s in series])
            mean, lo, hi = _t_interval(values)
            out.setdefault(env, {})[algo] = Curves(np.array(common), [r.seed for r in group], values, mean, lo, hi)
    return out


def causal_weight_curves(runs: Sequence[Any]) -> dict[str, dict[str, Curves]]:
    """``{env: {algo: Curves}}`` of the causal weights (``causal_weight_0 ..`` in
    ``train.csv``), ``per_seed`` of shape ``(seeds, steps, action_dim)``, for the algorithms
    that logged them."""
    out: dict[str, dict[str, Curves]] = {}
    for env, by_algo in _group(runs).items():
        for algo, group in sorted(by_algo.items()):
            keys = sorted({k for r in group for row in r.train for k in row if k.startswith(WEIGHT_PREFIX)},
                          key=lambda k: int(k[len(WEIGHT_PREFIX):]) if k[len(WEIGHT_PREFIX):].isdigit() else 0)
            if not keys:
                continue
            per_key = [[_series(r.train, k) for k in keys] for r in group]
            common = sorted(set.intersection(*(set(s) for dims in per_key for s in dims)))
            if not common:
                continue
            values = np.array([[[dims[i][step] for i in range(len(keys))] for step in common] for dims in per_key])
            mean, lo, hi = _t_interval(values)
            out.setdefault(env, {})[algo] = Curves(np.array(common), [r.seed for r in group], values, mean, lo, hi)
    return out


def dormancy_axis_top(dormancy: Mapping[str, Curves]) -> float:
    """The top of the dormancy axis: 1.15 x the largest value drawn (seeds, means, bands),
    at most 1 (dormancy is a share) and at least 0.01, so that a small-network run's
    dormancy of ~1% is visible rather than a line on the floor of ``[0, 1]``.

    Example:
        >>> nan = np.array([np.nan, np.nan])
        >>> c = Curves(np.array([1, 2]), [0], np.array([[0.01, 0.02]]), np.array([0.01, 0.02]), nan, nan)
        >>> round(dormancy_axis_top({"ace": c}), 4), dormancy_axis_top({})
        (0.023, 1.0)
    """
    if not dormancy:
        return 1.0
    values = np.concatenate([np.concatenate([c.per_seed.ravel(), c.mean, c.hi]) for c in dormancy.values()])
    values = values[np.isfinite(values)]
    if not values.size:
        return 1.0
    return float(min(1.0, max(0.01, 1.15 * values.max())))


def mechanism_figure(env: str, dormancy: Mapping[str, Curves], weights: Mapping[str, Curves]) -> Figure:
    """Left: each algorithm's dormancy (thin: seeds; thick: mean; band: 95% t interval of the
    mean), from 0 to a little above the largest value (:func:`dormancy_axis_top`). Right: the mean causal weight of each action dimension of the
    first algorithm with weights (1 = SAC's entropy)."""
    plt = _pyplot()
    fig: Figure
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (algo, c) in enumerate(sorted(dormancy.items())):
        color = colors[i % len(colors)]
        for trace in c.per_seed:
            ax.plot(c.steps, trace, color=color, lw=0.5, alpha=0.35)
        ax.plot(c.steps, c.mean, color=color, lw=2.0, label=f"{algo} ({len(c.seeds)} seeds)", gid=f"dormancy_{algo}")
        if np.isfinite(c.lo).any():
            ax.fill_between(c.steps, c.lo, c.hi, color=color, alpha=0.2)
    ax.set(xlabel="environment step", ylabel="policy gradient dormancy", ylim=(0.0, dormancy_axis_top(dormancy)),
           title=f"{env}: gradient dormancy (Def. 3.2)")
    ax.grid(alpha=0.3)
    if dormancy:
        ax.legend(fontsize=7, loc="best")
    else:
        ax.text(0.5, 0.5, "no dormancy logged", ha="center", va="center", transform=ax.transAxes)
    if weights:
        algo, c = sorted(weights.items())[0]
        for d in range(c.mean.shape[1]):
            bx.plot(c.steps, c.mean[:, d], lw=1.5, label=f"a{d}", gid=f"weight_{d}")
        bx.axhline(1.0, color="grey", ls="--", lw=1.0, label="1 (SAC)")
        bx.set(title=f"{env}: {algo} causal weights, mean of {len(c.seeds)} seeds", ylim=(0.0, None))
        bx.legend(fontsize=7, ncol=max(1, c.mean.shape[1] // 4), loc="best")
    else:
        bx.text(0.5, 0.5, "no causal weights logged", ha="center", va="center", transform=bx.transAxes)
        bx.set(title=f"{env}: causal weights")
    bx.set(xlabel="environment step", ylabel="causal weight")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    return cast("Figure", fig)


def write_mechanism_figures(runs: Sequence[Any], results: Path, name: str = "mechanism") -> list[Path]:
    """One ``<name>_<env>.png`` per task under ``results``; returns their paths."""
    from integrations.analysis.logs import env_slug

    results.mkdir(parents=True, exist_ok=True)
    dorm, weights = dormancy_curves(runs), causal_weight_curves(runs)
    paths = []
    plt = _pyplot()
    for env in sorted(set(dorm) | set(weights)):
        fig = mechanism_figure(env, dorm.get(env, {}), weights.get(env, {}))
        path = results / f"{name}_{env_slug(env)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    from integrations.analysis.logs import find_runs

    p = argparse.ArgumentParser(prog="python -m integrations.analysis.mechanism", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, help="folder of study runs (<env>/<algo>/seed_<k>/train.csv)")
    p.add_argument("--results", type=Path, required=True, help="folder of the PNG files")
    p.add_argument("--name", default="mechanism", help="stem of the PNG files")
    args = p.parse_args(argv)
    for path in write_mechanism_figures(find_runs(args.runs), args.results, args.name):
        print(path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
