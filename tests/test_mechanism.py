"""The study's mechanism figures (integrations/analysis/mechanism.py): values by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from integrations.analysis.logs import find_runs
from integrations.analysis.mechanism import causal_weight_curves, dormancy_curves, main, mechanism_figure


def _run(root: Path, algo: str, seed: int, rows: list[dict[str, float]]) -> None:
    folder = root / "HalfCheetah-v5" / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"env": "HalfCheetah-v5", "algo": algo, "seed": seed}))
    (folder / "eval.csv").write_text("step,return_mean,success_rate\n1000,0.0,0\n")
    keys = sorted({k for r in rows for k in r})
    lines = [",".join(keys)] + [",".join("" if k not in r else str(r[k]) for k in keys) for r in rows]
    (folder / "train.csv").write_text("\n".join(lines) + "\n")


@pytest.fixture()
def runs(tmp_path: Path):
    _run(tmp_path, "sac", 0, [{"step": 1000, "dormancy": 0.5}, {"step": 2000, "dormancy": 0.4}, {"step": 3000, "dormancy": 0.3}])
    _run(tmp_path, "sac", 1, [{"step": 1000, "dormancy": 0.7}, {"step": 2000, "dormancy": 0.6}])  # stopped early
    _run(tmp_path, "ace", 0, [{"step": 1000, "dormancy": 0.2, "causal_weight_0": 1.5, "causal_weight_1": 0.5},
                              {"step": 2000, "dormancy": 0.1, "causal_weight_0": 1.2, "causal_weight_1": 0.8}])
    _run(tmp_path, "ace", 1, [{"step": 1000, "dormancy": 0.4, "causal_weight_0": 1.1, "causal_weight_1": 0.9},
                              {"step": 2000, "causal_weight_0": 1.0, "causal_weight_1": 1.0}])  # no dorm at 2000
    return find_runs(tmp_path)


def test_dormancy_on_the_steps_every_seed_logged(runs) -> None:
    curves = dormancy_curves(runs)["HalfCheetah-v5"]
    sac, ace = curves["sac"], curves["ace"]
    assert sac.steps.tolist() == [1000, 2000] and sac.seeds == [0, 1]
    np.testing.assert_allclose(sac.per_seed, [[0.5, 0.4], [0.7, 0.6]])
    np.testing.assert_allclose(sac.mean, [0.6, 0.5])
    half = stats.t.ppf(0.975, 1) * np.std([0.5, 0.7], ddof=1) / math.sqrt(2)
    assert sac.lo[0] == pytest.approx(0.6 - half) and sac.hi[0] == pytest.approx(0.6 + half)
    assert ace.steps.tolist() == [1000] and ace.mean.tolist() == pytest.approx([0.3])


def test_causal_weights_mean_per_dimension(runs) -> None:
    curves = causal_weight_curves(runs)["HalfCheetah-v5"]
    assert list(curves) == ["ace"]  # sac logged no weights
    ace = curves["ace"]
    assert ace.per_seed.shape == (2, 2, 2) and ace.steps.tolist() == [1000, 2000]
    np.testing.assert_allclose(ace.mean, [[1.3, 0.7], [1.1, 0.9]])


def test_the_figure_draws_every_algorithm_and_dimension(runs, tmp_path: Path) -> None:
    fig = mechanism_figure("HalfCheetah-v5", dormancy_curves(runs)["HalfCheetah-v5"],
                           causal_weight_curves(runs)["HalfCheetah-v5"])
    gids = {line.get_gid() for ax in fig.axes for line in ax.get_lines()}
    assert {"dormancy_sac", "dormancy_ace", "weight_0", "weight_1"} <= gids
    drawn = dormancy_curves(runs)["HalfCheetah-v5"]
    top = max(float(np.nanmax(np.concatenate([c.per_seed.ravel(), c.mean, c.hi]))) for c in drawn.values())
    assert fig.axes[0].get_ylim() == pytest.approx((0.0, min(1.0, 1.15 * top)))  # the largest value drawn, and room
    out = tmp_path / "figs"
    assert main([str(tmp_path / "HalfCheetah-v5").rsplit("/", 1)[0], "--results", str(out)]) == 0
    assert (out / "mechanism_HalfCheetah-v5.png").stat().st_size > 10_000
