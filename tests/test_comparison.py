"""One comparison of two arms (integrations/analysis/comparison.py): unpaired and paired by seed, by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from integrations.analysis import comparison as cp
from integrations.analysis.power import minimum_detectable_effect, paired_minimum_detectable_effect, proportion_mde

REPS = 200


def test_returns_unpaired_and_paired_by_hand() -> None:
    rng = np.random.default_rng(0)
    seed_effect = rng.normal(0, 400, size=10)  # what a seed does to both arms
    y = 4000 + seed_effect + rng.normal(0, 150, size=10)
    x = 4100 + seed_effect + rng.normal(0, 150, size=10)
    seeds = list(range(10))
    c = cp.compare_arms("HalfCheetah-v5", "return", "ace", "sac", seeds, x, seeds, y, comparisons=3, reps=REPS)
    pooled = math.sqrt((np.var(x, ddof=1) + np.var(y, ddof=1)) / 2)
    assert c.test == cp.T_TEST and c.cv == pytest.approx(pooled / abs(y.mean()))
    assert c.mde == pytest.approx(minimum_detectable_effect(10, pooled / abs(y.mean())))
    assert c.mde_abs == pytest.approx(c.mde * abs(y.mean()))
    assert c.mde_bonferroni == pytest.approx(minimum_detectable_effect(10, c.cv, alpha=0.05 / 3))
    p = c.paired
    assert p is not None and p.seeds == tuple(seeds) and p.test == cp.PAIRED_T
    d = x - y
    assert p.sd == pytest.approx(np.std(d, ddof=1))
    assert p.rho == pytest.approx(scipy.stats.pearsonr(x, y).statistic)
    assert p.mde == pytest.approx(paired_minimum_detectable_effect(10, np.std(d, ddof=1) / abs(y.mean())))
    assert c.ratio == pytest.approx(p.mde / c.mde) and c.ratio < 0.6  # the seed effect cancels in the differences
    assert p.difference.point == pytest.approx(c.difference.point) == pytest.approx(x.mean() / y.mean() - 1)
    assert p.difference.high - p.difference.low < c.difference.high - c.difference.low
    assert c.p.point == pytest.approx(scipy.stats.mannwhitneyu(x, y).statistic / 100)


def test_pairs_are_matched_by_seed_not_position() -> None:
    x, y = np.array([1.0, 2.0, 3.0, 5.0]), np.array([30.0, 10.0, 20.0])
    c = cp.compare_arms("t", "return", "a", "b", [3, 1, 2, 0], x, [2, 0, 1], y, reps=REPS)
    assert c.paired is not None and c.paired.seeds == (0, 1, 2)
    # seed 0: 5 - 10, seed 1: 2 - 20, seed 2: 3 - 30
    assert c.paired.sd == pytest.approx(np.std([-5.0, -18.0, -27.0], ddof=1))
    assert c.n_x == 4 and c.n_y == 3 and c.n == 3
    assert cp.compare_arms("t", "return", "a", "b", [0, 1], [1.0, 2.0], [2, 3], [1.0, 2.0], reps=REPS).paired is None


def test_success_of_0_or_1_per_seed_uses_exact_tests() -> None:
    seeds = list(range(10))
    x = np.array([0, 0, 0, 0, 0, 1, 1, 0, 0, 0], dtype=float)
    y = np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0], dtype=float)
    c = cp.compare_arms("metaworld/hammer", "success", "ace", "sac", seeds, x, seeds, y, comparisons=3, reps=REPS)
    assert c.test == cp.FISHER and math.isnan(c.cv) and c.scale == 1.0
    assert c.mde == pytest.approx(proportion_mde(10, 0.2)) and c.mde_abs == c.mde
    p = c.paired
    assert p is not None and p.test == cp.MCNEMAR and (p.only_x, p.only_y, p.both) == (1, 1, 1)
    rho = scipy.stats.pearsonr(x, y).statistic
    assert p.rho == pytest.approx(rho) and p.rho_used == pytest.approx(max(rho, 0.0))
    assert p.mde == pytest.approx(proportion_mde(10, 0.2, paired=True, rho=p.rho_used))
    assert c.mde_bonferroni > c.mde and p.mde_bonferroni > p.mde


def test_success_fractions_use_the_simulated_rank_test() -> None:
    seeds = list(range(8))
    x = np.array([0.2, 0.4, 0.0, 0.6, 0.2, 0.4, 0.8, 0.2])
    y = np.array([0.0, 0.2, 0.0, 0.4, 0.2, 0.0, 0.6, 0.0])
    c = cp.compare_arms("metaworld-mt1/reach", "success", "ace", "sac", seeds, x, seeds, y, episodes=5, reps=REPS)
    assert c.test == cp.RANK_SIM and 0.0 <= c.icc <= 1.0 and math.isfinite(c.mde)
    assert c.paired is not None and c.paired.test == "" and math.isnan(c.paired.mde)
    assert c.paired.difference.point == pytest.approx(x.mean() - y.mean())


def test_identical_until() -> None:
    steps = [5000, 10000, 15000]
    a = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert cp.identical_until(steps, a, a) == 15000
    b = a.copy()
    b[1, 1] = 0.0
    assert cp.identical_until(steps, a, b) == 5000
    b[0, 0] = 9.0
    assert cp.identical_until(steps, a, b) == -1
    c = cp.compare_arms("t", "return", "a", "b", [0, 1], [3.0, 6.0], [1, 0], [6.0, 4.0], reps=REPS, steps=steps,
                        curves_x=a, curves_y=np.array([[4.0, 5.0, 6.0], [1.0, 2.0, 3.5]]))  # rows in seed order [1, 0]
    assert c.paired is not None and c.paired.identical_until == 10000
