"""The power tool (integrations/analysis/power.py) against scipy's noncentral t and by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from integrations.analysis.logs import find_runs
from integrations.analysis.power import (
    fisher_power,
    fraction_icc,
    fraction_mde,
    mcnemar_power,
    minimum_detectable_effect,
    paired_minimum_detectable_effect,
    power_table,
    proportion_mde,
    seed_spread,
    seeds_for_effect,
)


def _power_unpaired(n: int, d: float, alpha: float = 0.05) -> float:
    """Power of a two-sided two-sample t test with n per group: scipy's noncentral t."""
    df, nc = 2 * n - 2, d * math.sqrt(n / 2)
    crit = stats.t.ppf(1 - alpha / 2, df)
    return float(stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc))


def _power_paired(n: int, d: float, alpha: float = 0.05) -> float:
    df, nc = n - 1, d * math.sqrt(n)
    crit = stats.t.ppf(1 - alpha / 2, df)
    return float(stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc))


@pytest.mark.parametrize("effect, cv", [(0.1, 0.4), (0.3, 0.4), (0.5, 0.25), (1.0, 0.8)])
def test_seeds_are_the_smallest_n_with_the_power(effect: float, cv: float) -> None:
    n = seeds_for_effect(effect, cv)
    d = effect / cv
    assert _power_unpaired(n, d) >= 0.8 and (n <= 2 or _power_unpaired(n - 1, d) < 0.8)
    # paired with rho: d_z = effect / (cv sqrt(2 (1 - rho)))
    for rho in (0.0, 0.5, 0.9):
        m = seeds_for_effect(effect, cv, paired=True, rho=rho)
        dz = effect / (cv * math.sqrt(2 * (1 - rho)))
        assert _power_paired(m, dz) >= 0.8 and (m <= 2 or _power_paired(m - 1, dz) < 0.8)


def test_large_samples_follow_the_normal_formula() -> None:
    """n ~ 2 (z_{1-a/2} + z_{power})^2 / d^2 for small effects (the t correction vanishes)."""
    z = stats.norm.ppf(0.975) + stats.norm.ppf(0.8)
    n = seeds_for_effect(0.05, 0.5)  # d = 0.1
    assert abs(n - 2 * z**2 / 0.1**2) <= 3
    assert seeds_for_effect(0.1, 0.4) == 253  # the paper's 1.1x at a 40% spread (issue 29's "~200 seeds")


def test_minimum_detectable_effect_inverts_the_seed_count() -> None:
    for cv in (0.2, 0.4):
        for n in (5, 10, 40):
            mde = minimum_detectable_effect(n, cv)
            assert _power_unpaired(n, mde / cv) == pytest.approx(0.8, abs=1e-6)
            assert seeds_for_effect(mde * 1.0001, cv) <= n
            mde_p = minimum_detectable_effect(n, cv, paired=True, rho=0.3)
            assert _power_paired(n, mde_p / (cv * math.sqrt(1.4))) == pytest.approx(0.8, abs=1e-6)


@pytest.mark.parametrize("kw, match", [
    (dict(effect=0.1, cv=0.0), "coefficient of variation"), (dict(effect=0.0, cv=0.4), "effect"),
    (dict(effect=0.1, cv=math.inf), "coefficient"), (dict(effect=0.1, cv=0.4, power=0.01), "power"),
    (dict(effect=0.1, cv=0.4, alpha=1.5), "alpha"), (dict(effect=0.1, cv=0.4, rho=1.0), "rho"),
])
def test_bad_arguments_are_refused(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        seeds_for_effect(**kw)


def test_bad_seed_count_is_refused() -> None:
    with pytest.raises(ValueError, match="n must be"):
        minimum_detectable_effect(1, 0.4)


def _write_run(root: Path, env: str, algo: str, seed: int, returns: list[float]) -> None:
    folder = root / env / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"env": env, "algo": algo, "seed": seed}))
    rows = ["step,return_mean,success_rate"] + [f"{1000 * (i + 1)},{r},0" for i, r in enumerate(returns)]
    (folder / "eval.csv").write_text("\n".join(rows) + "\n")


def test_spread_from_runs_by_hand(tmp_path: Path) -> None:
    curves = {0: [10.0, 100.0, 200.0], 1: [20.0, 140.0, 260.0], 2: [30.0, 120.0]}  # seed 2 stopped early
    for seed, returns in curves.items():
        _write_run(tmp_path, "HalfCheetah-v5", "sac", seed, returns)
    _write_run(tmp_path, "HalfCheetah-v5", "ace", 0, [1.0, 2.0])
    rows = seed_spread(find_runs(tmp_path), "sac")
    assert [(r.step, r.seeds) for r in rows] == [(1000, 3), (2000, 3)]  # the steps every seed reached
    assert rows[1].mean == pytest.approx(120.0) and rows[1].std == pytest.approx(np.std([100, 140, 120], ddof=1))
    assert rows[1].cv == pytest.approx(20.0 / 120.0)
    table = power_table(rows, [0.3], [10])
    n = seeds_for_effect(0.3, 20.0 / 120.0)
    assert f"| HalfCheetah-v5 | sac | 2000 | 3 | 120.0 | 20.0 | 0.17 | {n} / " in table
    with pytest.raises(ValueError, match="no runs of algorithm"):
        seed_spread(find_runs(tmp_path), "td3")


def test_extreme_effects_give_an_answer_not_nan() -> None:
    """statsmodels' own root finder returns nan here; the integer search does not."""
    assert seeds_for_effect(0.7, 0.01) == 2  # d = 70: two seeds are plenty
    assert seeds_for_effect(1e-4, 50.0) == 1_000_000  # d = 2e-6: more than any study
    n = seeds_for_effect(0.05, 2.0)  # d = 0.025: ~25,000 per arm
    assert _power_unpaired(n, 0.025) >= 0.8 > _power_unpaired(n - 1, 0.025)
    assert math.isfinite(minimum_detectable_effect(2, 5.0))


# ----------------------------------------------------------------------------- proportions and pairs


def _fisher_power_by_seeds(n_x: int, n_y: int, p_x: float, p_y: float, alpha: float = 0.05) -> float:
    """The same power by brute force: every one of the 2^(n_x + n_y) outcomes of the individual
    seeds, its probability, and scipy's Fisher test on its 2x2 table."""
    import itertools

    total = 0.0
    for outcome in itertools.product((0, 1), repeat=n_x + n_y):
        x, y = outcome[:n_x], outcome[n_x:]
        prob = math.prod(p_x if o else 1 - p_x for o in x) * math.prod(p_y if o else 1 - p_y for o in y)
        table = [[sum(x), n_x - sum(x)], [sum(y), n_y - sum(y)]]
        total += prob * (stats.fisher_exact(table).pvalue <= alpha)
    return total


def _mcnemar_power_by_seeds(n: int, p_x: float, p_y: float, rho: float, alpha: float = 0.05) -> float:
    """By brute force over the 4^n joint outcomes of n seeds, with statsmodels' exact McNemar test."""
    import itertools

    from statsmodels.stats.contingency_tables import mcnemar

    both = p_x * p_y + rho * math.sqrt(p_x * (1 - p_x) * p_y * (1 - p_y))
    cell = {(1, 1): both, (1, 0): p_x - both, (0, 1): p_y - both, (0, 0): 1 - p_x - p_y + both}
    total = 0.0
    for outcome in itertools.product(list(cell), repeat=n):
        b = sum(o == (1, 0) for o in outcome)
        c = sum(o == (0, 1) for o in outcome)
        a = sum(o == (1, 1) for o in outcome)
        table = [[a, b], [c, n - a - b - c]]
        p = mcnemar(table, exact=True).pvalue if b + c else 1.0
        total += math.prod(cell[o] for o in outcome) * (p <= alpha)
    return total


@pytest.mark.parametrize("n_x, n_y, p_x, p_y", [(4, 4, 0.9, 0.1), (5, 4, 0.7, 0.2), (4, 5, 0.3, 0.3), (5, 5, 1.0, 0.0)])
def test_fisher_power_is_the_sum_over_every_outcome(n_x: int, n_y: int, p_x: float, p_y: float) -> None:
    assert fisher_power(n_x, n_y, p_x, p_y) == pytest.approx(_fisher_power_by_seeds(n_x, n_y, p_x, p_y), abs=1e-12)


def test_fisher_power_at_no_difference_is_at_most_alpha_and_simulation_agrees() -> None:
    for p in (0.1, 0.5):
        assert fisher_power(10, 10, p, p) <= 0.05
    rng = np.random.default_rng(0)
    kx, ky = rng.binomial(10, 0.8, size=1500), rng.binomial(10, 0.1, size=1500)
    table = {(a, b): stats.fisher_exact([[a, 10 - a], [b, 10 - b]]).pvalue <= 0.05 for a in range(11) for b in range(11)}
    rejected = np.mean([table[(a, b)] for a, b in zip(kx, ky, strict=True)])
    assert fisher_power(10, 10, 0.8, 0.1) == pytest.approx(rejected, abs=3 * math.sqrt(0.25 / 1500))


@pytest.mark.parametrize("n, p_x, p_y, rho", [(4, 0.6, 0.2, 0.0), (5, 0.5, 0.3, 0.3), (4, 0.9, 0.1, -0.1)])
def test_mcnemar_power_is_the_sum_over_every_outcome(n: int, p_x: float, p_y: float, rho: float) -> None:
    assert mcnemar_power(n, p_x, p_y, rho) == pytest.approx(_mcnemar_power_by_seeds(n, p_x, p_y, rho), abs=1e-12)


def test_proportion_mde_is_where_the_exact_power_reaches_80_percent() -> None:
    """The independent recomputation's figure: Fisher at 10 seeds per arm needs ~0.7 over a
    baseline of 0.1 (a t test at the pooled 0/1 spread of one success per arm claims 0.42)."""
    mde = proportion_mde(10, 0.1)
    assert fisher_power(10, 10, 0.1 + mde, 0.1) == pytest.approx(0.8, abs=1e-6)
    assert all(fisher_power(10, 10, 0.1 + d, 0.1) < 0.8 for d in np.linspace(0.01, mde - 1e-3, 30))
    assert mde == pytest.approx(0.674, abs=1e-3)
    assert minimum_detectable_effect(10, float(np.std([1] + [0] * 9, ddof=1))) == pytest.approx(0.42, abs=0.005)
    paired = proportion_mde(10, 0.1, paired=True, rho=0.3)
    assert mcnemar_power(10, 0.1 + paired, 0.1, 0.3) == pytest.approx(0.8, abs=1e-6)
    assert proportion_mde(10, 0.1, paired=True) > paired  # uncorrelated pairs: more discordant seeds, less power
    assert proportion_mde(10, 0.1, alpha=0.05 / 3) > mde  # Bonferroni
    assert math.isnan(proportion_mde(3, 0.0))  # 3 of 3 against 0 of 3 is p = 0.1: never detected
    for bad, match in ((dict(p_x=1.5), "p_x"), (dict(alpha=1.0), "alpha"), (dict(n_x=0), "n_x")):
        with pytest.raises(ValueError, match=match):
            fisher_power(**{"n_x": 10, "n_y": 10, "p_x": 0.5, "p_y": 0.1, **bad})
    with pytest.raises(ValueError, match="rho"):
        mcnemar_power(10, 0.5, 0.1, rho=1.0)


def test_paired_mde_from_the_spread_of_the_differences() -> None:
    for n, diff_cv in ((10, 0.15), (24, 0.2)):
        mde = paired_minimum_detectable_effect(n, diff_cv)
        assert _power_paired(n, mde / diff_cv) == pytest.approx(0.8, abs=1e-6)


def test_fraction_icc_by_moments() -> None:
    rng = np.random.default_rng(1)
    q = rng.beta(0.3 * (1 / 0.3 - 1) * 1, 0.7 * (1 / 0.3 - 1), size=(2, 4000))  # mean 0.3, icc 0.3
    fractions = rng.binomial(5, q) / 5
    assert fraction_icc(list(fractions), 5) == pytest.approx(0.3, abs=0.03)
    assert fraction_icc([rng.binomial(5, 0.4, size=4000) / 5], 5) == pytest.approx(0.0, abs=0.03)
    assert fraction_icc([[0.0, 0.0], [0.0, 0.0]], 5) == 1.0  # nothing to estimate from: one outcome per seed


def test_fraction_mde_reaches_its_power_in_a_fresh_simulation() -> None:
    from scipy.stats import mannwhitneyu

    mde = fraction_mde(10, 0.2, 5, 0.3, sims=1000)
    assert mde == fraction_mde(10, 0.2, 5, 0.3, sims=1000)  # seeded
    rng = np.random.default_rng(99)

    def draw(p: float, size: tuple[int, int]) -> np.ndarray:
        return rng.binomial(5, rng.beta(p * (1 / 0.3 - 1), (1 - p) * (1 / 0.3 - 1), size=size)) / 5

    x, y = draw(0.2 + mde, (3000, 10)), draw(0.2, (3000, 10))
    with np.errstate(all="ignore"):
        power = np.mean(np.nan_to_num(mannwhitneyu(x, y, axis=1).pvalue, nan=1.0) <= 0.05)
    assert power == pytest.approx(0.8, abs=0.05)
    assert fraction_mde(10, 0.2, 5, 0.0, sims=1000) < mde < fraction_mde(10, 0.2, 5, 1.0, sims=1000)
