"""One comparison of two arms on one task's final scores: what their seeds saw and could detect,
unpaired and paired by seed.

The arms of a study run the same seeds, and a seed fixes the initial networks, the random
warm-up actions and the environment resets, so arm X's run with seed k and arm Y's run with
seed k are a pair (ACE and CausalSAC are the same computation until ACE's first reset). The
per-seed differences ``X_k - Y_k`` then carry less seed noise than the two arms apart when
the pair's scores are correlated. :func:`compare_arms` gives, for final scores:

* **unpaired**: P(X > Y) with its independent bootstrap interval
  (:func:`~integrations.analysis.stats.probability_of_improvement_interval`), the difference
  of the means with its interval (:func:`~integrations.analysis.stats.mean_difference_interval`)
  and the minimum detectable effect (MDE) at ``power``, two-sided ``alpha``;
* **paired** (the seeds both arms ran): the mean per-seed difference with the bootstrap of
  the seeds (:func:`~integrations.analysis.stats.paired_difference_interval`), the paired
  test's MDE, the correlation of the pairs' scores and how long the pairs' evaluations stayed
  identical;
* the same MDEs at the Bonferroni level ``alpha / comparisons`` (the comparisons made on the
  task), and P(X > Y) and the paired difference at the matching ``1 - alpha / comparisons``
  level.

The tests behind the MDEs (:mod:`~integrations.analysis.power`): a raw or normalised return:
Student's t (two-sample with equal variances; one-sample on the differences), effects
relative to |mean(Y)|. A success rate whose per-seed values are all 0 or 1 (a deterministic
evaluation of a fixed goal: every episode of a seed ends alike): Fisher's exact test
unpaired, McNemar's exact test paired, effects absolute (an increase over Y's rate). A
success rate with fractional per-seed values (several episodes with varied outcomes): a rank
test on the per-seed fractions, its power simulated from a beta-binomial model
(:func:`~integrations.analysis.power.fraction_mde`); no paired MDE for those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from integrations.analysis.power import (
    fraction_icc,
    fraction_mde,
    minimum_detectable_effect,
    paired_minimum_detectable_effect,
    proportion_mde,
)
from integrations.analysis.stats import (
    Interval,
    mean_difference_interval,
    paired_difference_interval,
    probability_of_improvement_interval,
)

__all__ = ["Comparison", "Paired", "compare_arms", "identical_until"]

#: The tests of the MDEs, by name (the report's and report_power.csv's words).
T_TEST, PAIRED_T, FISHER, MCNEMAR, RANK_SIM = "t", "paired t", "Fisher exact", "McNemar exact", "rank test, simulated"


@dataclass(frozen=True)
class Paired:
    """The paired view of a comparison: the seeds both arms ran, their per-seed differences."""

    seeds: tuple[int, ...]
    #: std (ddof 1) of the per-seed differences X_k - Y_k, in the score's units
    sd: float
    #: Pearson correlation of the pairs' final scores (nan where an arm's scores are constant)
    rho: float
    #: the correlation the paired MDE assumed (success 0/1: rho clipped to >= 0, nan -> 0; returns: rho)
    rho_used: float
    #: the test of :attr:`mde` (``PAIRED_T``, ``MCNEMAR``, or "" where none is computed)
    test: str
    #: the paired test's MDE in the comparison's effect units (nan: not computed / not defined)
    mde: float
    mde_bonferroni: float
    #: mean per-seed difference (relative to mean(Y) for returns) with its bootstrap CI over seeds
    difference: Interval
    difference_bonferroni: Interval
    #: success 0/1: seeds where X alone, Y alone, both succeeded (-1 for other scores)
    only_x: int
    only_y: int
    both: int
    #: the last common evaluation step up to which every pair's evaluation returns were
    #: identical (-1: they differed from the first one; None: not known)
    identical_until: int | None

    @property
    def n(self) -> int:
        return len(self.seeds)


@dataclass(frozen=True)
class Comparison:
    """What one comparison X vs Y on one task could detect and what it saw.

    A raw return's effects are relative to Y's mean (0.2: 20% of it); a success rate's are
    absolute (0.2: 20 percentage points; a relative effect means little near a rate of 0).
    """

    env: str
    x: str
    y: str
    kind: str
    n_x: int
    n_y: int
    mean_x: float
    mean_y: float
    std_x: float
    std_y: float
    #: the test of :attr:`mde` (``T_TEST``, ``FISHER`` or ``RANK_SIM``)
    test: str
    #: unpaired MDE in effect units (nan: not defined, e.g. no spread or Y's mean 0)
    mde: float
    mde_bonferroni: float
    #: the comparisons made on the task (the Bonferroni divisor)
    comparisons: int
    alpha: float
    power: float
    #: mean(X) - mean(Y) in effect units with its independent bootstrap CI
    difference: Interval
    p: Interval
    p_bonferroni: Interval
    paired: Paired | None
    #: success fractions: the intra-seed correlation the simulated MDE used (nan otherwise)
    icc: float = math.nan

    @property
    def n(self) -> int:
        """Seeds per arm of the unpaired statement (the smaller arm's)."""
        return min(self.n_x, self.n_y)

    @property
    def relative(self) -> bool:
        return self.kind != "success"

    @property
    def binary(self) -> bool:
        return self.test == FISHER

    @property
    def scale(self) -> float:
        """What an effect is a fraction of: |Y's mean| (returns) or a success rate of 1."""
        return abs(self.mean_y) if self.relative else 1.0

    @property
    def pooled_std(self) -> float:
        return math.sqrt((self.std_x**2 + self.std_y**2) / 2.0)

    @property
    def cv(self) -> float:
        """Coefficient of variation, pooled std / |mean(Y)|: only for returns (nan for a success rate)."""
        if not self.relative:
            return math.nan
        return self.pooled_std / self.scale if self.scale > 0 else math.inf

    @property
    def mde_abs(self) -> float:
        """The unpaired MDE in the score's units (a return, or a success rate)."""
        return self.mde * self.scale

    @property
    def ratio(self) -> float:
        """Paired MDE / unpaired MDE (below 1: what pairing bought; nan without both)."""
        if self.paired is None or not (math.isfinite(self.paired.mde) and math.isfinite(self.mde)) or self.mde == 0:
            return math.nan
        return self.paired.mde / self.mde


def identical_until(steps: Sequence[int], x: np.ndarray[Any, Any], y: np.ndarray[Any, Any]) -> int:
    """The last of ``steps`` up to which every pair's curves are equal (``x``, ``y``: (pairs,
    steps), row k of both the same seed); -1 when a pair differs at the first step.

    >>> identical_until([5, 10, 15], np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 4.0]]), np.array([[1.0, 2.0, 9.0], [1.0, 2.0, 4.0]]))
    10
    """
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != len(steps):
        raise ValueError(f"x and y must be (pairs, {len(steps)}) curves, got {a.shape} and {b.shape}")
    same = np.all(a == b, axis=0)
    k = int(np.argmin(same)) if not same.all() else len(steps)
    return int(steps[k - 1]) if k > 0 else -1


def _nan_std(v: np.ndarray[Any, Any]) -> float:
    return float(np.std(v, ddof=1)) if v.size > 1 else math.nan


def _rho(a: np.ndarray[Any, Any], b: np.ndarray[Any, Any]) -> float:
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def compare_arms(env: str, kind: str, x: str, y: str, seeds_x: Sequence[int], final_x: Any, seeds_y: Sequence[int],
                 final_y: Any, *, comparisons: int = 1, power: float = 0.8, alpha: float = 0.05, reps: int = 2000,
                 seed: int = 0, episodes: int = 1, steps: Sequence[int] | None = None, curves_x: Any = None,
                 curves_y: Any = None) -> Comparison:
    """The comparison of ``x`` against ``y`` on one task from each seed's final score.

    Args:
        env, kind: the task and its score kind (``"success"``, ``"normalised"``, ``"return"``).
        seeds_x, final_x: X's seeds and their final scores (same order); likewise Y.
        comparisons: the comparisons made on the task (Bonferroni: ``alpha / comparisons``).
        power, alpha: of every MDE (two-sided).
        reps, seed: of every bootstrap interval (and of the simulated MDE of success fractions).
        episodes: evaluation episodes per seed (the simulated MDE of success fractions).
        steps, curves_x, curves_y: the common evaluation steps and each seed's raw evaluation
            return there (rows in the order of the seeds), for :attr:`Paired.identical_until`.

    The paired view covers the seeds both arms ran (None with fewer than 2 of them).
    """
    fx, fy = np.asarray(final_x, dtype=float), np.asarray(final_y, dtype=float)
    if fx.size != len(seeds_x) or fy.size != len(seeds_y):
        raise ValueError(f"{env} {x} vs {y}: seeds and final scores differ in length")
    if comparisons < 1:
        raise ValueError(f"comparisons must be >= 1, got {comparisons}")
    relative = kind != "success"
    level = alpha / comparisons
    n = min(fx.size, fy.size)
    mean_x, mean_y = float(fx.mean()), float(fy.mean())
    std_x, std_y = _nan_std(fx), _nan_std(fy)
    scale = abs(mean_y) if relative else 1.0
    binary = not relative and bool(np.isin(np.concatenate([fx, fy]), (0.0, 1.0)).all())
    icc = math.nan

    def unpaired_mde(a: float) -> float:
        if n < 2:
            return math.nan
        if relative:
            cv = math.sqrt((std_x**2 + std_y**2) / 2.0) / scale if scale > 0 else math.inf
            return minimum_detectable_effect(n, cv, power=power, alpha=a) if math.isfinite(cv) and cv > 0 else math.nan
        if binary:
            return proportion_mde(fx.size, mean_y, power=power, alpha=a, n_y=fy.size)
        return fraction_mde(fx.size, mean_y, episodes, icc, power=power, alpha=a, n_y=fy.size, seed=seed)

    test = T_TEST if relative else FISHER if binary else RANK_SIM
    if test == RANK_SIM:
        icc = fraction_icc([fx, fy], episodes)
    mde, mde_b = unpaired_mde(alpha), unpaired_mde(level)
    p = probability_of_improvement_interval(fx, fy, reps, seed)
    p_b = probability_of_improvement_interval(fx, fy, reps, seed, size=1.0 - level)
    diff = mean_difference_interval(fx, fy, reps, seed, relative=relative)

    shared = sorted(set(seeds_x) & set(seeds_y))
    paired = None
    if len(shared) >= 2:
        ix = [list(seeds_x).index(s) for s in shared]
        iy = [list(seeds_y).index(s) for s in shared]
        px, py = fx[ix], fy[iy]
        d = px - py
        sd = float(np.std(d, ddof=1))
        rho = _rho(px, py)
        pscale = abs(float(py.mean())) if relative else 1.0
        only_x = only_y = both = -1
        if relative:
            ptest, rho_used = PAIRED_T, rho

            def paired_mde(a: float) -> float:
                if not (pscale > 0 and sd > 0):
                    return math.nan
                return paired_minimum_detectable_effect(len(shared), sd / pscale, power=power, alpha=a)
        elif binary:
            ptest, rho_used = MCNEMAR, max(0.0, rho) if math.isfinite(rho) else 0.0
            only_x, only_y = int(((px == 1) & (py == 0)).sum()), int(((px == 0) & (py == 1)).sum())
            both = int(((px == 1) & (py == 1)).sum())

            def paired_mde(a: float) -> float:
                return proportion_mde(len(shared), float(py.mean()), power=power, alpha=a, paired=True,
                                      rho=min(rho_used, 0.999))
        else:
            ptest, rho_used = "", rho

            def paired_mde(a: float) -> float:
                return math.nan
        until = None
        if steps is not None and curves_x is not None and curves_y is not None:
            cx, cy = np.asarray(curves_x, dtype=float), np.asarray(curves_y, dtype=float)
            until = identical_until(list(steps), cx[ix], cy[iy])
        pd = paired_difference_interval(px, py, reps, seed, relative=relative)
        pd_b = paired_difference_interval(px, py, reps, seed, size=1.0 - level, relative=relative)
        paired = Paired(tuple(shared), sd, rho, rho_used, ptest, paired_mde(alpha), paired_mde(level), pd, pd_b,
                        only_x, only_y, both, until)
    return Comparison(env, x, y, kind, int(fx.size), int(fy.size), mean_x, mean_y, std_x, std_y, test, mde, mde_b,
                      comparisons, alpha, power, diff, p, p_b,
                      paired, icc)
