"""The power tool (integrations/analysis/power.py) against scipy's noncentral t and by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from integrations.analysis.logs import find_runs
from integrations.analysis.power import minimum_detectable_effect, power_table, seed_spread, seeds_for_effect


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
