"""How many seeds a comparison needs: seed spread from pilot runs, and the power of a study.

A study can only tell an effect apart from seed-to-seed noise when it has enough seeds.
From pilot runs (the folders ``<env>/<algo>/seed_<k>/`` with ``eval.csv`` that every agent
of ours writes) this module gives, per task and evaluation step:

* the **seed spread**: mean, standard deviation and coefficient of variation (std / |mean|)
  of the evaluation return over seeds (:func:`seed_spread`);
* the **seeds per arm** that detect a relative effect ``effect`` (the second arm's mean
  return ``(1 + effect)`` times the first's) with the given power at a two-sided level
  ``alpha`` (:func:`seeds_for_effect`), unpaired (two independent groups) or paired by seed
  (each seed runs both arms; ``rho`` is the correlation of the two arms' returns over seeds);
* the **minimum detectable effect** of ``n`` seeds per arm (:func:`minimum_detectable_effect`).

The test behind the numbers is Student's t (two-sample with equal variances, or one-sample
on the per-seed differences), solved by ``statsmodels.stats.power`` (noncentral t; checked
against ``scipy.stats.nct`` in ``tests/test_power.py``). It assumes returns roughly normal
over seeds; RL returns are often skewed or bimodal, so treat the numbers as the order of
magnitude they are, and note that the study report's statistics (IQM, bootstrap intervals,
P(X > Y)) are not t-tests. An effect is relative to the first arm's mean, so it is only
meaningful where that mean is well away from zero (the table flags a CV above 1).

Command line (markdown to stdout, or to ``--out``)::

    python -m integrations.analysis.power RUNS --algo sac --effects 0.1 0.3 --seeds 10 20
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MAX_SEEDS", "SpreadRow", "minimum_detectable_effect", "seed_spread", "seeds_for_effect", "power_table", "main"]


@dataclass(frozen=True)
class SpreadRow:
    """The seed spread of one task and algorithm at one evaluation step."""

    env: str
    algo: str
    step: int
    seeds: int
    mean: float
    std: float  # sample standard deviation over seeds (ddof=1)

    @property
    def cv(self) -> float:
        """Coefficient of variation ``std / |mean|`` (inf for a zero mean)."""
        return self.std / abs(self.mean) if self.mean != 0 else math.inf


def _check(power: float, alpha: float, rho: float) -> None:
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    if not alpha < power < 1.0:
        raise ValueError(f"power must lie in (alpha, 1), got {power} (alpha {alpha})")
    if not -1.0 <= rho < 1.0:
        raise ValueError(f"rho must lie in [-1, 1), got {rho}")


def _standardised(effect: float, cv: float, paired: bool, rho: float) -> float:
    """Cohen's d of a relative ``effect`` at coefficient of variation ``cv``: ``effect / cv``
    unpaired, ``effect / (cv sqrt(2 (1 - rho)))`` on per-seed differences."""
    if not (math.isfinite(cv) and cv > 0):
        raise ValueError(f"the coefficient of variation must be finite and > 0, got {cv}")
    if not (math.isfinite(effect) and effect != 0):
        raise ValueError(f"the relative effect must be finite and nonzero, got {effect}")
    spread = cv * math.sqrt(2.0 * (1.0 - rho)) if paired else cv
    return abs(effect) / spread


#: The largest number of seeds per arm :func:`seeds_for_effect` searches (a larger answer is
#: returned as this, with the same meaning: "more than any study here can run").
MAX_SEEDS = 10**6


def _power(d: float, n: int, alpha: float, paired: bool) -> float:
    """Power of the two-sided t test at standardised effect ``d`` with ``n`` per arm (pairs)."""
    from statsmodels.stats.power import TTestIndPower, TTestPower

    if paired:
        return float(TTestPower().power(effect_size=d, nobs=n, alpha=alpha, alternative="two-sided"))
    return float(TTestIndPower().power(effect_size=d, nobs1=n, alpha=alpha, alternative="two-sided"))


def seeds_for_effect(effect: float, cv: float, *, power: float = 0.8, alpha: float = 0.05, paired: bool = False,
                     rho: float = 0.0) -> int:
    """Seeds per arm that detect a relative ``effect`` at coefficient of variation ``cv``.

    Unpaired: ``n`` per group of a two-sample t-test with equal variances, Cohen's
    ``d = effect / cv``. Paired by seed: ``n`` pairs of a one-sample t-test on the
    differences, ``d_z = effect / (cv sqrt(2 (1 - rho)))``. The smallest integer ``n >= 2``
    whose power reaches ``power`` (a doubling then bisection search on statsmodels' power
    function, which stays exact where its own root finder fails: very large or very small
    effects); :data:`MAX_SEEDS` when even that many would not do.

    Example (the paper's 1.1x locomotion claim at the ~40% spread of a 60k-step check)::

        >>> seeds_for_effect(0.1, 0.4), seeds_for_effect(0.1, 0.4, paired=True, rho=0.5)
        (253, 128)

    Raises:
        ValueError: a power outside ``(alpha, 1)``, an alpha outside ``(0, 1)``, a zero or
            non-finite effect or cv, a rho outside ``[-1, 1)``.
    """
    _check(power, alpha, rho)
    d = _standardised(effect, cv, paired, rho)
    if _power(d, 2, alpha, paired) >= power:
        return 2
    lo, hi = 2, 4  # power(lo) < power <= power(hi) once the doubling stops
    while _power(d, hi, alpha, paired) < power:
        if hi >= MAX_SEEDS:
            return MAX_SEEDS
        lo, hi = hi, min(2 * hi, MAX_SEEDS)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if _power(d, mid, alpha, paired) >= power else (mid, hi)
    return hi


def minimum_detectable_effect(n: int, cv: float, *, power: float = 0.8, alpha: float = 0.05, paired: bool = False,
                              rho: float = 0.0) -> float:
    """The smallest relative effect ``n`` seeds per arm detect with ``power``: the inverse of
    :func:`seeds_for_effect` (the same tests).

    Example:
        >>> round(minimum_detectable_effect(10, 0.4), 3), round(minimum_detectable_effect(253, 0.4), 3)
        (0.53, 0.1)

    Raises:
        ValueError: ``n < 2``, or the arguments :func:`seeds_for_effect` refuses.
    """
    from scipy.optimize import brentq

    _check(power, alpha, rho)
    if isinstance(n, bool) or int(n) != n or n < 2:
        raise ValueError(f"n must be an integer >= 2 seeds per arm, got {n!r}")
    _standardised(1.0, cv, paired, rho)  # validates cv
    hi = 1.0
    while _power(hi, int(n), alpha, paired) < power:  # bracket the root (power grows with d)
        hi *= 2.0
    d = float(brentq(lambda x: _power(x, int(n), alpha, paired) - power, 1e-9, hi, xtol=1e-12))
    return d * (cv * math.sqrt(2.0 * (1.0 - rho)) if paired else cv)


def seed_spread(runs: Sequence[Any], algo: str | None = None) -> list[SpreadRow]:
    """Mean and std over seeds of the evaluation return, per task, algorithm and evaluation
    step, on the steps every seed of that task and algorithm reached.

    Args:
        runs: :class:`integrations.analysis.logs.RunLog` objects (``logs.find_runs``).
        algo: keep only this algorithm (None: all).

    Raises:
        ValueError: no run of ``algo``.
    """
    groups: dict[tuple[str, str], list[Any]] = {}
    for run in runs:
        if algo is None or run.algo == algo:
            groups.setdefault((run.env, run.algo), []).append(run)
    if not groups:
        raise ValueError(f"no runs of algorithm {algo!r}" if algo else "no runs")
    rows: list[SpreadRow] = []
    for (env, name), group in sorted(groups.items()):
        common = sorted(set.intersection(*(set(int(s) for s in r.steps) for r in group)))
        for step in common:
            values = np.array([float(r.returns[list(r.steps).index(step)]) for r in group])
            values = values[np.isfinite(values)]
            if len(values) < 2:
                continue
            rows.append(SpreadRow(env, name, step, len(values), float(values.mean()), float(values.std(ddof=1))))
    return rows


def power_table(rows: Sequence[SpreadRow], effects: Sequence[float], seeds: Sequence[int], *, power: float = 0.8,
                alpha: float = 0.05, rho: float = 0.0) -> str:
    """A markdown table: per row, the spread, the seeds per arm for each effect (unpaired /
    paired at ``rho``) and the minimum detectable effect of each number of seeds."""
    head = ["env", "algo", "step", "seeds", "mean", "std", "CV"]
    head += [f"seeds for {e:+.0%} (unpaired / paired)" for e in effects]
    head += [f"MDE with {n} seeds (unpaired / paired)" for n in seeds]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ok = math.isfinite(r.cv) and r.cv > 0
        cells = [r.env, r.algo, str(r.step), str(r.seeds), f"{r.mean:.1f}", f"{r.std:.1f}",
                 (f"{r.cv:.2f}" + (" (mean near 0)" if r.cv > 1 else "")) if ok else "-"]
        for e in effects:
            cells.append(f"{seeds_for_effect(e, r.cv, power=power, alpha=alpha)} / "
                         f"{seeds_for_effect(e, r.cv, power=power, alpha=alpha, paired=True, rho=rho)}" if ok else "-")
        for n in seeds:
            cells.append(f"{minimum_detectable_effect(n, r.cv, power=power, alpha=alpha):.0%} / "
                         f"{minimum_detectable_effect(n, r.cv, power=power, alpha=alpha, paired=True, rho=rho):.0%}"
                         if ok else "-")
        lines.append("| " + " | ".join(cells) + " |")
    note = (f"Power {power:.0%}, two-sided alpha {alpha}; paired: one run of each arm per seed, correlation "
            f"{rho} between the arms' returns over seeds. Effects relative to the mean return; MDE = minimum "
            "detectable effect. Student t tests (statsmodels): a guide to the order of magnitude, not the "
            "report's bootstrap statistics.")
    return "\n".join(lines) + "\n\n" + note + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    from integrations.analysis.logs import find_runs

    p = argparse.ArgumentParser(prog="python -m integrations.analysis.power", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, help="folder of pilot runs (<env>/<algo>/seed_<k>/eval.csv)")
    p.add_argument("--algo", default=None, help="the reference arm whose spread sets the power (default: every algo)")
    p.add_argument("--effects", type=float, nargs="+", default=[0.1, 0.3], help="relative effects to detect")
    p.add_argument("--seeds", type=int, nargs="+", default=[10, 20], help="seeds per arm for the MDE columns")
    p.add_argument("--power", type=float, default=0.8, help="power (default 0.8)")
    p.add_argument("--alpha", type=float, default=0.05, help="two-sided level (default 0.05)")
    p.add_argument("--rho", type=float, default=0.0, help="correlation of the paired arms' returns over seeds")
    p.add_argument("--last", action="store_true", help="only each task's last common evaluation step")
    p.add_argument("--out", type=Path, default=None, help="write the markdown here (default: stdout)")
    args = p.parse_args(argv)
    rows = seed_spread(find_runs(args.runs), args.algo)
    if not rows:
        print(f"{args.runs}: no task has two or more seeds at a common evaluation step; a spread needs them",
              file=sys.stderr)
        return 1
    if args.last:
        last = {(r.env, r.algo): r for r in rows}
        rows = list(last.values())
    text = power_table(rows, args.effects, args.seeds, power=args.power, alpha=args.alpha, rho=args.rho)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
