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
* the **minimum detectable effect** of ``n`` seeds per arm (:func:`minimum_detectable_effect`),
  or of ``n`` seeds that ran both arms, from the spread of their per-seed differences
  (:func:`paired_minimum_detectable_effect`);
* for **success rates**, tests valid for proportions instead of a t test: where each seed's
  success is 0 or 1 (a deterministic evaluation of a fixed goal gives identical episodes),
  Fisher's exact test on the seeds' outcomes (:func:`fisher_power`) and, paired by seed,
  McNemar's exact test (:func:`mcnemar_power`), both by exact enumeration, with the smallest
  detectable increase over a baseline rate (:func:`proportion_mde`); where a seed's success is
  a fraction of several episodes, a rank test on the per-seed fractions, its power simulated
  from a beta-binomial model of the seeds (:func:`fraction_mde`).

The test behind the numbers is Student's t (two-sample with equal variances, or one-sample
on the per-seed differences), solved by ``statsmodels.stats.power`` (noncentral t; checked
against ``scipy.stats.nct`` in ``tests/test_power.py``). It assumes returns roughly normal
over seeds; RL returns are often skewed or bimodal, so treat the numbers as the order of
magnitude they are, and note that the study report's statistics (IQM, bootstrap intervals,
P(X > Y)) are not t-tests. A t test on 0/1 outcomes understates what they can detect (at 10
seeds per arm, one success of ten in each arm, it claims 0.42 where Fisher's exact test needs
0.67 over a baseline of 0.1): use :func:`proportion_mde` for success rates. An effect is relative to the first arm's mean, so it is only
meaningful where that mean is well away from zero (the table flags a CV above 1).

Command line (markdown to stdout, or to ``--out``)::

    python -m integrations.analysis.power RUNS --algo sac --effects 0.1 0.3 --seeds 10 20
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MAX_SEEDS", "SpreadRow", "fisher_power", "fraction_icc", "fraction_mde", "mcnemar_power",
           "minimum_detectable_effect", "paired_minimum_detectable_effect", "proportion_mde", "seed_spread",
           "seeds_for_effect", "power_table", "main"]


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


def paired_minimum_detectable_effect(n: int, diff_cv: float, *, power: float = 0.8, alpha: float = 0.05) -> float:
    """The smallest effect ``n`` paired seeds detect with ``power``: the two-sided one-sample t
    test on the per-seed differences, whose standard deviation over the effect's scale is
    ``diff_cv`` (for returns: std of the differences / |the reference arm's mean|).

    The same test as :func:`minimum_detectable_effect` with ``paired=True``, given the
    spread of the differences itself rather than a CV and a correlation:
    ``MDE = d_z * diff_cv`` with ``d_z`` the standardised effect of ``n`` pairs at ``power``.

    Example:
        >>> round(paired_minimum_detectable_effect(10, 0.4), 4) == round(minimum_detectable_effect(10, 0.4 / 2**0.5, paired=True), 4)
        True
    """
    return minimum_detectable_effect(n, diff_cv / math.sqrt(2.0), power=power, alpha=alpha, paired=True, rho=0.0)


def _check_level(alpha: float, rho: float) -> None:
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    if not -1.0 <= rho < 1.0:
        raise ValueError(f"rho must lie in [-1, 1), got {rho}")


def _check_rate(name: str, p: float) -> None:
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be a rate in [0, 1], got {p}")


def _check_n(name: str, n: int) -> None:
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"{name} must be a positive integer number of seeds, got {n!r}")


@functools.lru_cache(maxsize=64)
def _fisher_rejects(n_x: int, n_y: int, alpha: float) -> np.ndarray[Any, Any]:
    """``(n_x + 1, n_y + 1)``: whether scipy's two-sided Fisher exact test rejects at ``alpha``
    when ``k_x`` of X's and ``k_y`` of Y's seeds succeeded."""
    from scipy.stats import fisher_exact

    out = np.zeros((n_x + 1, n_y + 1), dtype=bool)
    for kx in range(n_x + 1):
        for ky in range(n_y + 1):
            p = fisher_exact([[kx, n_x - kx], [ky, n_y - ky]], alternative="two-sided").pvalue
            out[kx, ky] = p <= alpha
    out.setflags(write=False)
    return out


def fisher_power(n_x: int, n_y: int, p_x: float, p_y: float, alpha: float = 0.05) -> float:
    """Power of the two-sided Fisher exact test (``scipy.stats.fisher_exact``) at level
    ``alpha`` when each of ``n_x`` seeds of X succeeds with probability ``p_x`` and each of
    ``n_y`` seeds of Y with ``p_y``, all independently: the exact sum over the
    ``(n_x + 1) (n_y + 1)`` outcomes of their binomial probabilities where the test rejects.

    The test for success rates whose per-seed outcome is 0 or 1 (a seed is one Bernoulli
    trial). At ``p_x == p_y`` it is the test's actual size, at most ``alpha`` (Fisher's test
    is conservative).

    Example:
        >>> fisher_power(3, 3, 1.0, 0.0)  # 3 of 3 against 0 of 3: p = 0.1, never below 5%
        0.0
    """
    from scipy.stats import binom

    _check_n("n_x", n_x)
    _check_n("n_y", n_y)
    _check_rate("p_x", p_x)
    _check_rate("p_y", p_y)
    _check_level(alpha, 0.0)
    px = binom.pmf(np.arange(n_x + 1), n_x, p_x)
    py = binom.pmf(np.arange(n_y + 1), n_y, p_y)
    return float(px @ _fisher_rejects(int(n_x), int(n_y), float(alpha)) @ py)


@functools.lru_cache(maxsize=64)
def _mcnemar_rejects(n: int, alpha: float) -> np.ndarray[Any, Any]:
    """``(n + 1, n + 1)``: whether the two-sided exact McNemar test (the binomial test of the
    ``b`` X-only successes among the ``b + c`` discordant seeds at 1/2) rejects at ``alpha``;
    False where ``b + c > n``."""
    from scipy.stats import binomtest

    out = np.zeros((n + 1, n + 1), dtype=bool)
    for b in range(n + 1):
        for c in range(n + 1 - b):
            out[b, c] = b + c > 0 and binomtest(b, b + c, 0.5).pvalue <= alpha
    out.setflags(write=False)
    return out


def _joint(p_x: float, p_y: float, rho: float) -> tuple[float, float]:
    """P(X only succeeds), P(Y only succeeds) of a seed whose two 0/1 outcomes have marginal
    rates ``p_x``, ``p_y`` and correlation ``rho`` (clipped to what the marginals allow)."""
    both = p_x * p_y + rho * math.sqrt(p_x * (1 - p_x) * p_y * (1 - p_y))
    both = min(max(both, max(0.0, p_x + p_y - 1.0)), min(p_x, p_y))
    return max(p_x - both, 0.0), max(p_y - both, 0.0)


def mcnemar_power(n: int, p_x: float, p_y: float, rho: float = 0.0, alpha: float = 0.05) -> float:
    """Power of the two-sided exact McNemar test at level ``alpha`` on ``n`` seeds that ran
    both arms, each seed's 0/1 outcomes having rates ``p_x`` (X) and ``p_y`` (Y) and
    correlation ``rho`` (0: a seed's two outcomes independent): the exact sum over the
    numbers ``b`` (X alone succeeded) and ``c`` (Y alone) of their trinomial probabilities
    where the test (``statsmodels``' ``mcnemar(exact=True)``: the binomial test of ``b`` of
    ``b + c`` at 1/2) rejects.

    Example:
        >>> round(mcnemar_power(10, 0.1, 0.1), 6) <= 0.05  # its size
        True
    """
    from scipy.stats import multinomial

    _check_n("n", n)
    _check_rate("p_x", p_x)
    _check_rate("p_y", p_y)
    _check_level(alpha, rho)
    only_x, only_y = _joint(p_x, p_y, rho)
    rejects = _mcnemar_rejects(int(n), float(alpha))
    b, c = np.nonzero(rejects)
    if not b.size:
        return 0.0
    rest = max(0.0, 1.0 - only_x - only_y)
    counts = np.stack([b, c, n - b - c], axis=1)
    return float(multinomial.pmf(counts, n, [only_x, only_y, rest]).sum())


def proportion_mde(n: int, p_y: float, *, power: float = 0.8, alpha: float = 0.05, paired: bool = False,
                   rho: float = 0.0, n_y: int | None = None) -> float:
    """The smallest increase ``delta`` of a success rate over the baseline ``p_y`` that ``n``
    seeds detect with ``power``, where each seed's outcome is 0 or 1.

    Unpaired (``n`` seeds of X, ``n_y`` of Y, default ``n``): :func:`fisher_power` at
    ``p_x = p_y + delta``. Paired (``n`` seeds ran both arms): :func:`mcnemar_power` at
    correlation ``rho`` of a seed's two outcomes. The power is scanned on a grid of 200
    steps of ``delta`` up to ``1 - p_y`` and the first crossing solved exactly (brentq: the
    power is a polynomial in ``p_x``); nan when even ``p_x = 1`` is not detected.

    Example (10 seeds per arm, a baseline of 0.1: a t test on one success of ten per arm
    would claim 0.42):
        >>> round(proportion_mde(10, 0.1), 2), round(proportion_mde(10, 0.1, paired=True), 2)
        (0.67, 0.71)
    """
    from scipy.optimize import brentq

    _check(power, alpha, rho)
    _check_rate("p_y", p_y)
    _check_n("n", n)
    m = n if n_y is None else n_y
    _check_n("n_y", m)

    def gain(delta: float) -> float:
        p_x = min(1.0, p_y + delta)
        got = mcnemar_power(n, p_x, p_y, rho, alpha) if paired else fisher_power(n, m, p_x, p_y, alpha)
        return got - power

    top = 1.0 - p_y
    if top <= 0 or gain(top) < 0:
        return math.nan
    grid = np.linspace(0.0, top, 201)[1:]
    prev = 0.0
    for d in grid:
        if gain(float(d)) >= 0:
            return float(brentq(gain, prev, float(d), xtol=1e-9)) if prev > 0 else float(d)
        prev = float(d)
    return float(top)  # not reached: gain(top) >= 0


def fraction_icc(fractions: Sequence[Any], episodes: int) -> float:
    """The intra-seed correlation of success of per-seed success fractions over ``episodes``
    evaluation episodes each, by moments: with ``p`` the mean fraction and ``s2`` the pooled
    within-arm variance of the fractions (one sequence per arm), ``(episodes * s2 / (p (1 - p))
    - 1) / (episodes - 1)``, clipped to [0, 1] (0: a seed's episodes are independent trials,
    1: they all end alike). 1 where it cannot be estimated (one episode, or every fraction 0
    or every fraction 1): the cautious choice, a seed counted as one outcome.

    Example:
        >>> fraction_icc([[0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 1.0, 0.0]], 5)  # fractions 0 or 1 over 5 episodes
        1.0
    """
    arms = [np.asarray(a, dtype=float) for a in fractions]
    values = np.concatenate(arms) if arms else np.array([])
    p = float(values.mean()) if values.size else math.nan
    dof = sum(len(a) - 1 for a in arms if len(a) > 1)
    if episodes <= 1 or not 0.0 < p < 1.0 or dof <= 0:
        return 1.0
    s2 = sum(float(((a - a.mean()) ** 2).sum()) for a in arms if len(a) > 1) / dof
    return float(min(1.0, max(0.0, (episodes * s2 / (p * (1.0 - p)) - 1.0) / (episodes - 1))))


def fraction_mde(n: int, p_y: float, episodes: int, icc: float, *, power: float = 0.8, alpha: float = 0.05,
                 n_y: int | None = None, sims: int = 2000, seed: int = 0, step: float = 0.01) -> float:
    """The smallest increase of a success rate over ``p_y`` that ``n`` seeds per arm detect
    with ``power`` when each seed's success is a fraction of ``episodes`` evaluation episodes.

    The seed, not the episode, is the unit: a test on the per-seed fractions, the two-sided
    Mann-Whitney U test (``scipy.stats.mannwhitneyu``, asymptotic with the tie correction;
    its statistic is the report's P(X > Y)). Its power is simulated (``sims`` studies,
    ``numpy.random.default_rng(seed)``) from a beta-binomial model of the seeds: a seed's
    success probability drawn from the beta distribution of mean ``p`` and intra-seed
    correlation ``icc`` (:func:`fraction_icc`; 1: the seed's episodes all end alike, 0: they
    are independent trials at ``p``), then its ``episodes`` outcomes. The same random
    numbers serve every candidate rate (common random numbers), scanned on a grid of
    ``step``; the first rate whose simulated power reaches ``power`` is returned (to about
    ``step`` and the simulation's error, sqrt(power (1 - power) / sims) = 0.009 in power at
    2000 studies); nan when even a rate of 1 is not detected.
    """
    from scipy.special import betaincinv
    from scipy.stats import mannwhitneyu

    _check(power, alpha, 0.0)
    _check_rate("p_y", p_y)
    _check_rate("icc", icc)
    _check_n("n", n)
    _check_n("episodes", episodes)
    m = n if n_y is None else n_y
    _check_n("n_y", m)
    rng = np.random.default_rng(seed)
    draws = {arm: (rng.random((sims, k)), rng.random((sims, k, episodes))) for arm, k in (("x", n), ("y", m))}

    def fractions(p: float, arm: str) -> np.ndarray[Any, Any]:
        u_seed, u_episode = draws[arm]
        if icc >= 1.0 or p in (0.0, 1.0):
            q = (u_seed < p).astype(float) if icc >= 1.0 else np.full(u_seed.shape, p)
        elif icc <= 0.0:
            q = np.full(u_seed.shape, p)
        else:
            scale = 1.0 / icc - 1.0
            q = betaincinv(p * scale, (1.0 - p) * scale, u_seed)
        out: np.ndarray[Any, Any] = (u_episode < q[..., None]).mean(axis=-1)
        return out

    fy = fractions(p_y, "y")

    def simulated(p_x: float) -> float:
        fx = fractions(p_x, "x")
        with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            pv = mannwhitneyu(fx, fy, axis=1, alternative="two-sided", method="asymptotic").pvalue
        return float(np.mean(np.nan_to_num(pv, nan=1.0) <= alpha))

    for p_x in np.arange(p_y + step, 1.0 + 1e-12, step):
        if simulated(min(1.0, float(p_x))) >= power:
            return float(min(1.0, p_x) - p_y)
    return math.nan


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
