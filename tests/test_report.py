"""The study report (integrations/analysis/: stats, logs, scores, report): statistics against hand computations,
scipy and rliable, and a report built from a tiny fake run folder written here."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.stats

from integrations.analysis import logs, markdown, report_plots, scores
from integrations.analysis import report as rp
from integrations.analysis import stats as st

REPS = 200


# ----------------------------------------------------------------------------- statistics


def test_iqm_uses_scipys_whole_value_trimming() -> None:
    # N = 6: int(0.25 * 6) = 1 value cut at each end -> mean(1, 2, 4, 8) = 3.75; a fractional
    # trimming (1.5 values per end) would give (0.5*1 + 2 + 4 + 0.5*8) / 3 = 3.5.
    x = [0, 1, 2, 4, 8, 50]
    assert st.iqm(x) == pytest.approx(3.75)
    assert st.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25))
    # N = 10 -> 2 cut per end: mean(3, 4, 6, 7, 8, 9)
    y = np.array([[1, 2, 3, 4, 100], [6, 7, 8, 9, 10]], dtype=float)
    assert st.iqm(y) == pytest.approx(37 / 6)
    assert st.iqm(y) == pytest.approx(scipy.stats.trim_mean(y, 0.25, axis=None))


def test_mean_median_and_optimality_gap_by_hand() -> None:
    s = np.array([[0.0, 1.0, 10.0], [2.0, 3.0, 20.0]])  # task means 1, 2, 15
    assert st.aggregate_mean(s) == pytest.approx(6.0)
    assert st.aggregate_median(s) == pytest.approx(2.0)
    g = np.array([[0.5, 1.2], [0.9, 0.1]])  # min(., 1): 0.5, 1, 0.9, 0.1 -> mean 0.625
    assert st.optimality_gap(g) == pytest.approx(0.375)
    assert st.optimality_gap(g, gamma=0.5) == pytest.approx(0.5 - (0.5 + 0.5 + 0.5 + 0.1) / 4)


def test_metrics_equal_rliables() -> None:
    metrics = pytest.importorskip("rliable.metrics")
    s = np.random.default_rng(3).normal(0.5, 0.4, size=(7, 4))
    assert st.iqm(s) == pytest.approx(metrics.aggregate_iqm(s))
    assert st.aggregate_mean(s) == pytest.approx(metrics.aggregate_mean(s))
    assert st.aggregate_median(s) == pytest.approx(metrics.aggregate_median(s))
    assert st.optimality_gap(s) == pytest.approx(metrics.aggregate_optimality_gap(s))
    x, y = s[:, :3], np.round(s[:5, 1:] * 2) / 2  # ties included
    assert st.probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))


def test_probability_of_improvement_by_hand() -> None:
    # task 1: pairs (1,2) 0, (1,0) 1, (2,2) 1/2, (2,0) 1, (3,2) 1, (3,0) 1 -> 4.5 / 6
    # task 2: X never beats Y -> 0; mean over tasks 0.375
    x = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    y = np.array([[2.0, 1.0], [0.0, 1.0]])
    assert st.probability_of_improvement(x[:, 0], y[:, 0]) == pytest.approx(0.75)
    assert st.probability_of_improvement(x, y) == pytest.approx(0.375)
    assert st.probability_of_improvement(y, x) == pytest.approx(1 - 0.375)
    assert st.probability_of_improvement(x, x) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="same tasks"):
        st.probability_of_improvement(x, y[:, :1])
    iv = st.probability_of_improvement_interval([5.0, 6.0, 7.0], [1.0, 2.0], reps=REPS)
    assert (iv.point, iv.low, iv.high) == (1.0, 1.0, 1.0)
    iv = st.probability_of_improvement_interval(x, y, reps=REPS)
    assert iv.contains(0.375) and iv.low < iv.high


def test_paired_difference_keeps_each_seeds_pair_together() -> None:
    # every seed gains exactly 1: the paired interval is the point; resampling the arms
    # independently would spread it over the seeds' own spread
    x, y = np.array([10.0, 20.0, 30.0, 40.0]), np.array([9.0, 19.0, 29.0, 39.0])
    assert st.paired_difference_interval(x, y, reps=REPS) == st.Interval(1.0, 1.0, 1.0)
    unpaired = st.mean_difference_interval(x, y, reps=REPS)
    assert unpaired.point == pytest.approx(1.0) and unpaired.high - unpaired.low > 10
    # the interval is the percentile interval of the means of seeds drawn with numpy's default_rng(seed)
    rng = np.random.default_rng(4)
    a, b = rng.normal(100, 10, size=8), rng.normal(90, 10, size=8)
    idx = np.random.default_rng(3).integers(0, 8, size=(REPS, 8))
    ratios = a[idx].mean(axis=1) / b[idx].mean(axis=1) - 1
    iv = st.paired_difference_interval(a, b, reps=REPS, seed=3, relative=True)
    assert iv.point == pytest.approx(a.mean() / b.mean() - 1)
    assert (iv.low, iv.high) == pytest.approx(tuple(np.percentile(ratios, [2.5, 97.5])))
    assert st.paired_difference_interval([1.0, 2.0], [1.0, -1.0], reps=REPS, relative=True) == st.NAN_INTERVAL
    with pytest.raises(ValueError, match="same seeds"):
        st.paired_difference_interval([1.0, 2.0], [1.0], reps=REPS)


def test_probability_of_improvement_over_tasks_with_different_runs() -> None:
    xs = [np.array([1.0, 2.0, 3.0]), np.array([0.0])]
    ys = [np.array([2.0, 0.0]), np.array([1.0, 1.0, -1.0])]  # task 2: 0 beats -1 only -> 1/3
    iv = st.probability_of_improvement_tasks(xs, ys, reps=REPS)
    assert iv.point == pytest.approx((0.75 + 1 / 3) / 2)
    assert iv.low <= iv.point <= iv.high
    with pytest.raises(ValueError, match="same non-zero number of tasks"):
        st.probability_of_improvement_tasks(xs, ys[:1])


def test_intervals_agree_with_rliables_bootstrap() -> None:
    """Against rliable.library.get_interval_estimates where it imports (rliable 1.2 pins
    arch < 8, whose import fails under pandas 3); its draws use numpy's global state."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        arch_major, pandas_major = int(version("arch").split(".")[0]), int(version("pandas").split(".")[0])
        version("rliable")
    except PackageNotFoundError as exc:
        pytest.skip(f"not installed: {exc}")
    if arch_major < 8 and pandas_major >= 3:  # checked without importing: the failing import costs seconds
        pytest.skip(f"arch {version('arch')} does not import under pandas {version('pandas')}")
    from rliable import library, metrics
    s = np.random.default_rng(11).normal(0.5, 0.3, size=(10, 3))
    state = np.random.get_state()
    np.random.seed(0)
    try:
        _, ci = library.get_interval_estimates(
            {"a": s}, lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)]), reps=2000)
    finally:
        np.random.set_state(state)
    ours = st.interval_estimates(s, ("iqm", "mean"), reps=2000, seed=0)
    for i, m in enumerate(("iqm", "mean")):
        width = ours[m].high - ours[m].low
        assert ours[m].low == pytest.approx(ci["a"][0, i], abs=0.1 * width)
        assert ours[m].high == pytest.approx(ci["a"][1, i], abs=0.1 * width)


def test_interval_contains_point_and_shrinks_with_more_seeds() -> None:
    rng = np.random.default_rng(0)
    widths = []
    for n in (5, 80):
        s = rng.normal(0.5, 0.2, size=(n, 3))
        stats = st.interval_estimates(s, reps=REPS, seed=1)
        for m in st.METRICS:
            assert stats[m].contains(stats[m].point), (n, m, stats[m])
        widths.append(stats["iqm"].high - stats["iqm"].low)
    assert widths[1] < widths[0] / 2


def test_bootstrap_interval_of_the_mean_matches_the_normal_approximation() -> None:
    s = np.random.default_rng(5).normal(0.0, 1.0, size=(400, 1))
    iv = st.interval_estimates(s, ("mean",), reps=2000, seed=0)["mean"]
    half = 1.96 * s.std(ddof=0) / math.sqrt(len(s))
    assert (iv.high - iv.low) / 2 == pytest.approx(half, rel=0.1)
    assert (iv.high + iv.low) / 2 == pytest.approx(s.mean(), abs=0.2 * half)


def test_bootstrap_is_stratified_by_task_and_seeded() -> None:
    # task 0 always scores 0 and task 1 always 1: resampling runs within each task keeps the
    # mean at exactly 0.5 (pooling runs across tasks would not).
    s = np.column_stack([np.zeros(6), np.ones(6)])
    stats = st.interval_estimates(s, ("mean", "iqm"), reps=REPS)
    assert (stats["mean"].low, stats["mean"].high) == (0.5, 0.5)
    boot = st.stratified_bootstrap(np.arange(12.0).reshape(6, 2), reps=50, seed=7)
    assert boot.shape == (50, 6, 2)
    assert set(np.unique(boot[..., 0])) <= set(range(0, 12, 2))  # task 0 draws only task 0's runs
    np.testing.assert_array_equal(boot, st.stratified_bootstrap(np.arange(12.0).reshape(6, 2), reps=50, seed=7))
    assert not np.array_equal(boot, st.stratified_bootstrap(np.arange(12.0).reshape(6, 2), reps=50, seed=8))


def test_aggregate_and_bad_scores() -> None:
    out = st.aggregate({"a": np.ones((3, 2)), "b": np.zeros((5, 2))}, reps=REPS)
    assert out["a"]["iqm"] == st.Interval(1.0, 1.0, 1.0)
    assert out["b"]["optimality_gap"] == st.Interval(1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        st.iqm([1.0, math.nan])
    with pytest.raises(ValueError, match="empty"):
        st.aggregate({})
    with pytest.raises(ValueError, match="unknown metric"):
        st.interval_estimates(np.ones((2, 2)), ("best",))


def test_iqm_curve_and_performance_profile() -> None:
    curves = np.stack([np.linspace(0, 1, 5) + i for i in range(4)])[:, None, :]  # (4 runs, 1 task, 5 steps)
    point, low, high = st.iqm_curve(curves, reps=REPS)
    np.testing.assert_allclose(point, np.linspace(0, 1, 5) + 1.5)  # IQM of {0,1,2,3}+c: mean(1, 2) + c
    assert np.all(low <= point) and np.all(point <= high)
    # the curve's bands are the per-step intervals of the same resampled runs
    rng = np.random.default_rng(2)
    noisy = rng.normal(size=(6, 2, 4))
    _, low, high = st.iqm_curve(noisy, reps=REPS, seed=4)
    for t in range(4):
        iv = st.interval_estimates(noisy[:, :, t], ("iqm",), reps=REPS, seed=4)["iqm"]
        assert (low[t], high[t]) == pytest.approx((iv.low, iv.high))
    s = np.array([0.1, 0.5, 0.9, 1.0])
    np.testing.assert_allclose(st.score_distribution(s, [0.0, 0.5, 0.95]), [1.0, 0.5, 0.25])
    p, lo, hi = st.performance_profile(s, [0.0, 0.5, 0.95], reps=REPS)
    np.testing.assert_allclose(p, [1.0, 0.5, 0.25])
    assert lo[0] == hi[0] == 1.0 and lo[2] <= 0.25 <= hi[2]


# ----------------------------------------------------------------------------- parsing


def test_parse_refs() -> None:
    assert scores.parse_refs(["HalfCheetah-v5:random=-280,expert=12000", "dmc/cheetah-run:expert=900, random=1"]) == {
        "HalfCheetah-v5": (-280.0, 12000.0), "dmc/cheetah-run": (1.0, 900.0)}
    assert scores.parse_refs(["random=0,expert=10"]) == {"*": (0.0, 10.0)}
    for bad, message in [("X:random=1", "needs both"), ("X:random=a,expert=2", "not a number"),
                         ("X:random=1,expert=1", "expert equals random"), ("X:rnd=1,expert=2", "expected"),
                         ("X:random=1,random=2,expert=3", "twice"), (":random=1,expert=2", "empty task"),
                         ("X:random=nan,expert=2", "not finite")]:
        with pytest.raises(ValueError, match=message):
            scores.parse_refs([bad])
    with pytest.raises(ValueError, match="given twice"):
        scores.parse_refs(["X:random=0,expert=1", "X:random=0,expert=2"])


def test_parse_compare() -> None:
    assert rp.parse_compare(["ace:sac", "causal-sac:sac", "ace:sac"]) == [("ace", "sac"), ("causal-sac", "sac")]
    for bad in ["ace", "ace:", ":sac", "ace:ace", "a:b:c"]:
        with pytest.raises(ValueError, match=repr(bad)[1:-1] if bad != "ace:ace" else "itself"):
            rp.parse_compare([bad])


# ----------------------------------------------------------------------------- uniform fits


def _train_rows(fits: list[int], weights: list[list[float]], **extra: list[float]) -> list[dict[str, str]]:
    rows = []
    for i, (f, w) in enumerate(zip(fits, weights, strict=True)):
        row = {"step": str(1000 * (i + 1)), "causal/fits": str(f)}
        row.update({f"causal_weight_{j}": repr(x) for j, x in enumerate(w)})
        row.update({k: ("" if math.isnan(v[i]) else repr(v[i])) for k, v in extra.items()})
        rows.append(row)
    return rows


def test_uniform_fits_detected_from_logged_weights() -> None:
    rows = _train_rows([0, 1, 1, 2, 3, 5],
                       [[1, 1], [1 + 1e-7, 1 - 1e-7], [1, 1], [0.8, 1.2], [1, 1], [0.5, 1.5]],
                       **{"causal/skipped_fits": [math.nan, math.nan, 2, 2, 3, 4]})
    out = logs.uniform_fits(rows)
    # fits seen at rows 2 (uniform within 1e-6), 4 (not), 5 (uniform), 6 (not); row 1 is before any fit
    assert (out["fits"], out["uniform"], out["skipped"], out["source"]) == (4, 2, 4, "rows")
    assert out["spread"] == pytest.approx(3.0)


def test_uniform_fits_from_weight_changes_without_a_fit_counter() -> None:
    weights = [[1, 1], [1, 1], [0.8, 1.2], [0.8, 1.2], [1, 1], [0.7, 1.3]]
    rows = [{k: v for k, v in r.items() if k != "causal/fits"} for r in _train_rows([0] * 6, weights)]
    out = logs.uniform_fits(rows)
    # changes at rows 3 (to 0.8/1.2), 5 (to all 1: uniform) and 6
    assert (out["fits"], out["uniform"], out["source"]) == (3, 1, "weight changes")
    assert out["spread"] == pytest.approx(1.3 / 0.7)


def test_uniform_fits_from_counters_win() -> None:
    rows = _train_rows([1, 4], [[1, 1], [0.9, 1.1]], **{"causal/uniform_fits": [1, 3], "causal/skipped_fits": [0, 2],
                                                         "causal/weight_spread": [1.0, 1.25]})
    out = logs.uniform_fits(rows)
    assert (out["fits"], out["uniform"], out["skipped"], out["spread"], out["source"]) == (4, 3, 2, 1.25, "counter")
    assert logs.uniform_fits([{"step": "1", "critic_loss": "0.1"}])["source"] == "none"


def test_uniform_counters_without_a_fit_count_are_used_not_guessed() -> None:
    """The agents log causal/uniform_fits and causal/skipped_fits but no fit count: the
    counters are reported (not 'weight changes', which cannot see a uniform fit after a
    uniform one), the number of fits stays unknown."""
    rows = [{"step": "1000", "causal_weight_0": "1.0", "causal/uniform_fits": "1", "causal/skipped_fits": "0"},
            {"step": "2000", "causal_weight_0": "1.0", "causal/uniform_fits": "3", "causal/skipped_fits": "1"}]
    out = logs.uniform_fits(rows)
    assert (out["uniform"], out["skipped"], out["source"]) == (3, 1, "counter, no fit count")
    assert math.isnan(out["fits"])
    cell = markdown._uniform_cell({"uniform_source": "counter, no fit count", "causal_fits": math.nan, "uniform_fits": 3.0,
                             "skipped_fits": 1.0, "weight_spread": 1.0})
    assert cell == "3 uniform (fits not counted); 1 skipped; max/min w 1.00"


def test_the_agents_fit_count_gives_the_uniform_share() -> None:
    """The agents now log ``causal/fits``: the counters are exact, fits included."""
    rows = [{"step": "1000", "causal_weight_0": "1.0", "causal/fits": "2", "causal/uniform_fits": "1",
             "causal/skipped_fits": "0"},
            {"step": "2000", "causal_weight_0": "1.0", "causal/fits": "4", "causal/uniform_fits": "3",
             "causal/skipped_fits": "1"}]
    out = logs.uniform_fits(rows)
    assert (out["fits"], out["uniform"], out["skipped"], out["source"]) == (4, 3, 1, "counter")


# ----------------------------------------------------------------------------- the report


def _write_run(out: Path, env: str, algo: str, seed: int, steps: list[int], returns: list[float],
               success: list[float] | None = None, train: list[dict[str, str]] | None = None,
               config: bool = True) -> Path:
    folder = out / logs.env_slug(env) / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    with open(folder / "eval.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "return_mean", "return_std", "length_mean", "success_rate"])
        for i, (s, r) in enumerate(zip(steps, returns, strict=True)):
            suc = "" if success is None or math.isnan(success[i]) else success[i]
            w.writerow([s, r, 0.0, 200.0, suc])
    if train:
        with open(folder / "train.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(train[0]))
            writer.writeheader()
            writer.writerows(train)
    if config:
        (folder / "config.json").write_text(json.dumps({"env": env, "algo": algo, "seed": seed, "total_steps": steps[-1]}))
    return folder


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture()
def study(tmp_path: Path) -> Path:
    """Two tasks: a Meta-World-like one with success, a locomotion one without; ace 3 seeds,
    sac 2 seeds; one sac run of the locomotion task stopped one evaluation early."""
    out = tmp_path / "runs"
    reach = "metaworld/reach"
    _write_run(out, reach, "ace", 0, [1000, 2000], [10, 20], [0.0, 1.0],
               _train_rows([1, 2], [[1.0, 1.0], [0.9, 1.1]], **{"causal/uniform_fits": [1, 1],
                                                               "causal/skipped_fits": [0, 1]}))
    _write_run(out, reach, "ace", 1, [1000, 2000], [10, 20], [0.0, 0.5],
               _train_rows([1, 2], [[1.0, 1.0], [1.0, 1.0]], **{"causal/uniform_fits": [1, 2],
                                                               "causal/skipped_fits": [0, 0]}))
    _write_run(out, reach, "ace", 2, [1000, 2000], [10, 20], [0.5, 0.5], config=False)  # env/algo/seed from the path
    _write_run(out, reach, "sac", 0, [1000, 2000], [10, 20], [0.0, 0.0])
    _write_run(out, reach, "sac", 1, [1000, 2000], [10, 20], [0.0, 0.5])
    cheetah = "HalfCheetah-v5"
    _write_run(out, cheetah, "ace", 0, [1000, 2000, 3000], [0, 100, 400],
               train=_train_rows([0, 1, 1], [[1, 1], [1, 1], [1, 1]]))
    _write_run(out, cheetah, "ace", 1, [1000, 2000, 3000], [0, 200, 300])
    _write_run(out, cheetah, "ace", 2, [1000, 2000, 3000], [0, 300, 200])
    _write_run(out, cheetah, "sac", 0, [1000, 2000, 3000], [0, 100, 100])
    _write_run(out, cheetah, "sac", 1, [1000, 2000], [0, 50])  # stopped early: truncates the task to step 2000
    return out


def test_report_numbers_from_a_fake_study(study: Path, tmp_path: Path) -> None:
    res = tmp_path / "res"
    summary = rp.write_report(study, res, compare=[("ace", "sac")], header="# Tiny", reps=REPS, seed=3, plots=False)
    assert summary["tasks"] == {"HalfCheetah-v5": "return", "metaworld/reach": "success"}
    rows = {(r["env"], r["algo"]): r for r in _read(res / "study.csv")}
    reach = rows[("metaworld/reach", "ace")]
    assert (reach["score"], reach["seeds"], reach["final_step"], reach["evals"]) == ("success", "3", "2000", "2")
    assert float(reach["final_mean"]) == pytest.approx(2 / 3)
    assert float(reach["final_std"]) == pytest.approx(np.std([1, 0.5, 0.5], ddof=1))
    assert float(reach["final_iqm"]) == pytest.approx(scipy.stats.trim_mean([1, 0.5, 0.5], 0.25))  # 3 values: none cut
    assert float(reach["final_optimality_gap"]) == pytest.approx(1 / 3)
    assert float(reach["auc_mean"]) == pytest.approx(np.mean([0.5, 0.25, 0.5]))  # trapezoid / span
    assert float(reach["final_return_mean"]) == 20.0
    # uniform fits: 2 counted runs (1 of 2 and 2 of 2), 1 skipped; the third run logs none
    assert (float(reach["causal_fits"]), float(reach["uniform_fits"]), float(reach["skipped_fits"])) == (4, 3, 1)
    assert float(reach["uniform_share"]) == pytest.approx(0.75)
    assert reach["uniform_source"] == "counter (2 of 3 runs)"
    assert rows[("metaworld/reach", "sac")]["uniform_source"] == "none"
    # HalfCheetah: raw returns, truncated to step 2000 for every run of the task
    hc = rows[("HalfCheetah-v5", "ace")]
    assert (hc["score"], hc["final_step"], hc["evals"]) == ("return", "2000", "2")
    assert float(hc["final_mean"]) == pytest.approx(200.0)
    assert hc["final_optimality_gap"] == ""  # not defined for raw returns
    assert (hc["uniform_source"], float(hc["causal_fits"]), float(hc["uniform_fits"])) == ("rows (1 of 3 runs)", 1, 1)
    # only one comparable task: no aggregate rows
    assert not any(r["env"] == "aggregate" for r in rows.values())
    # P(ace > sac): reach 3 x 2 pairs: (1 vs 0, 0.5): 2; (0.5 vs 0): 1, (0.5 vs 0.5): 1/2, twice -> 5/6
    # HalfCheetah at step 2000: ace 100, 200, 300 vs sac 100, 50: 0.5+1 + 1+1 + 1+1 = 5.5 / 6
    imp = {r["task"]: r for r in _read(res / "study_improvement.csv")}
    assert float(imp["metaworld/reach"]["final_p"]) == pytest.approx(5 / 6)
    assert float(imp["HalfCheetah-v5"]["final_p"]) == pytest.approx(5.5 / 6)
    assert float(imp["all 2 tasks"]["final_p"]) == pytest.approx((5 / 6 + 5.5 / 6) / 2)
    # AUC on reach: ace 0.5, 0.25, 0.5 vs sac 0, 0.25: 2 + (1 + 0.5) + 2 = 5.5 / 6
    assert float(imp["metaworld/reach"]["auc_p"]) == pytest.approx(5.5 / 6)
    md = (res / "study.md").read_text()
    assert md.startswith("# Tiny")
    assert f"{REPS} replications, seed 3" in md
    assert ("HalfCheetah-v5: runs have different evaluation steps (up to step 3,000); all runs of the task are "
            "truncated to the 2 steps they share (to step 2,000), set by sac seed 1 (2 evals to step 2,000).") in md
    assert "different numbers of seeds (ace 3, sac 2)" in md
    assert "every task is scored by its raw return" not in md and "only 1 task has success" in md
    assert "| metaworld/reach | ace | success rate | 3 | 2,000 (2) | 0.67 ± 0.29 |" in md
    assert "3 of 4 (75%); 1 skipped; max/min w 1.11" in md  # seeds 0, 1: spreads 1.1/0.9 and 1 -> mean 1.111
    only = rp.write_report(study, tmp_path / "res2", algos=["ace"], envs=["metaworld/reach"], reps=REPS, plots=False)
    assert only["tasks"] == {"metaworld/reach": "success"} and [r["algo"] for r in only["rows"]] == ["ace"]
    assert "7 runs under" in only["text"]  # 10 runs, 3 of them ace on reach
    with pytest.raises(FileNotFoundError, match="no runs under .* for envs"):
        rp.write_report(study, tmp_path / "res3", algos=["td3"], plots=False)


def test_report_aggregates_normalised_and_success_tasks(study: Path, tmp_path: Path) -> None:
    res = tmp_path / "res"
    _write_run(study, "HalfCheetah-v5", "ace", 3, [1000, 2000, 3000], [0, 400, 400])  # a 4th seed on one task only
    refs = scores.parse_refs(["HalfCheetah-v5:random=0,expert=400"])
    summary = rp.write_report(study, res, refs=refs, compare=[("ace", "sac")], reps=REPS, plots=False)
    assert summary["tasks"]["HalfCheetah-v5"] == "normalised"
    rows = {(r["env"], r["algo"]): r for r in _read(res / "study.csv")}
    agg = rows[("aggregate", "ace")]
    assert (agg["tasks"], agg["seeds"], agg["score"]) == ("2", "3", "normalised/success")
    # runs x tasks: reach [1, .5, .5], cheetah [.25, .5, .75]
    m = np.array([[1.0, 0.25], [0.5, 0.5], [0.5, 0.75]])
    assert float(agg["final_iqm"]) == pytest.approx(scipy.stats.trim_mean(m, 0.25, axis=None))
    assert float(agg["final_median"]) == pytest.approx(np.median(m.mean(axis=0)))
    assert float(agg["final_optimality_gap"]) == pytest.approx(1 - m.mean())
    assert float(agg["final_iqm_low"]) <= float(agg["final_iqm"]) <= float(agg["final_iqm_high"])
    assert summary["aggregate"]["final"]["sac"]["mean"].point == pytest.approx(np.mean([[0.0, 0.25], [0.5, 0.125]]))
    assert float(rows[("HalfCheetah-v5", "ace")]["final_mean"]) == pytest.approx((0.25 + 0.5 + 0.75 + 1.0) / 4)
    md = (res / "study.md").read_text()
    assert "## Aggregate over 2 tasks (normalised/success scores)" in md
    assert "aggregate of ace: tasks have different numbers of seeds" in md and "3 lowest seeds are used" in md
    # P(ace > sac) over both tasks keeps all 4 HalfCheetah seeds: reach 5/6, cheetah (5.5 + 2) / 8
    imp = {r["task"]: r for r in _read(res / "study_improvement.csv")}
    assert float(imp["all 2 tasks"]["final_p"]) == pytest.approx((5 / 6 + 7.5 / 8) / 2)
    assert imp["all 2 tasks"]["runs_x"] == "3-4"


def test_report_nan_success_falls_back_to_return(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    _write_run(out, "AdroitHandDoor-v1", "ace", 0, [10, 20], [1.0, 2.0], [0.0, math.nan])
    _write_run(out, "AdroitHandDoor-v1", "sac", 0, [10, 20], [1.0, 3.0], [0.0, 1.0])
    summary = rp.write_report(out, tmp_path / "res", reps=REPS, plots=False)
    assert summary["tasks"] == {"AdroitHandDoor-v1": "return"}
    assert any("success rate missing (nan)" in n and "ace seed 0" in n for n in summary["notes"])
    rows = {r["algo"]: r for r in _read(tmp_path / "res" / "study.csv")}
    assert float(rows["sac"]["final_mean"]) == 3.0 and float(rows["sac"]["final_success_mean"]) == 1.0


@pytest.mark.slow  # matplotlib's savefig: a few seconds on a loaded 2-core machine
def test_report_plots(study: Path, tmp_path: Path) -> None:
    refs = scores.parse_refs(["HalfCheetah-v5:random=0,expert=400"])
    summary = rp.write_report(study, tmp_path / "res", refs=refs, name="s", reps=50)
    assert [p.name for p in summary["pngs"]] == ["s.png", "s_profiles.png"]
    assert all(p.stat().st_size > 1000 for p in summary["pngs"])
    assert "`s.png`, `s_profiles.png`" in (tmp_path / "res" / "s.md").read_text()


@pytest.mark.slow  # matplotlib's savefig
def test_report_curves_show_each_seed_a_reference_and_only_possible_values(
        study: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    figures: list[Figure] = []
    save = Figure.savefig

    def keep(self: Figure, *args: Any, **kwargs: Any) -> None:
        figures.append(self)
        save(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    rp.write_report(study, tmp_path / "res", name="s", reps=20)
    curves = figures[0]
    assert "ace, sac" in curves.texts[0].get_text()  # the suptitle names the algorithms
    panels = {ax.get_title().split(":")[0]: ax for ax in curves.axes}
    reach, cheetah = panels["metaworld/reach"], panels["HalfCheetah-v5"]
    assert reach.get_ylim() == (0.0, 1.0) and reach.get_ylabel() == "success rate"  # no negative success rate
    assert [ln.get_gid() for ln in reach.get_lines()].count("seed_ace") == 3  # each seed's own curve
    assert [ln.get_gid() for ln in reach.get_lines()].count("seed_sac") == 2
    assert "zero_line" in [ln.get_gid() for ln in cheetah.get_lines()] and cheetah.get_ylabel() == "raw return"
    assert "zero_line" not in [ln.get_gid() for ln in reach.get_lines()]


def test_score_axis_says_when_every_curve_is_the_same_constant() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    flat = scores.TaskScores("metaworld/reach", "success", np.array([1, 2]),
                         {a: ([0, 1], np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))) for a in ("ace", "sac")}, {})
    fig, ax = plt.subplots()
    report_plots._score_axis(ax, "success rate", [flat])
    assert [t.get_text() for t in ax.texts] == ["every run of every arm: 0 at every evaluation"]
    assert ax.get_ylim() == (0.0, 1.0)
    plt.close(fig)


def test_report_errors(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no runs under"):
        rp.write_report(tmp_path / "empty", tmp_path / "res")
    with pytest.raises(FileNotFoundError, match="no run folder"):
        rp.write_report(tmp_path / "missing", tmp_path / "res")
    out = tmp_path / "runs"
    _write_run(out, "HalfCheetah-v5", "ace", 0, [10], [1.0])
    with pytest.raises(ValueError, match="no runs of algorithm 'sac'"):
        rp.write_report(out, tmp_path / "res", compare=[("ace", "sac")], plots=False)


def test_sparse_episode_counts_by_hand(tmp_path):
    """benchmarks/sparse_episode_counts.py: successes, length-1 successes (the reset's), fit
    outcomes and the largest weight deviation, counted by hand on two seeds."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "sparse_episode_counts.py"
    spec = importlib.util.spec_from_file_location("sparse_episode_counts", path)
    counts = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(counts)
    episodes = {0: "1,1.0,1.0,1.0\n51,0.0,50.0,0.0\n", 1: "50,0.0,50.0,0.0\n80,1.0,30.0,1.0\n81,1.0,1.0,1.0\n"}
    for arm in ("td3", "ace-td3"):
        for seed, rows in episodes.items():
            run = tmp_path / "task" / arm / f"seed_{seed}"
            run.mkdir(parents=True)
            (run / "episodes.csv").write_text("step,return,length,success\n" + rows)
            w = "0.99" if (arm, seed) == ("ace-td3", 1) else "1.0"
            (run / "train.csv").write_text("step,causal_weight_0,causal/uniform_fits,causal/skipped_fits\n"
                                           f"40,1.0,0.0,1.0\n90,{w},{seed}.0,1.0\n")
    c = counts.arm_counts(tmp_path / "task" / "ace-td3")
    assert {k: c[k] for k in ("seeds", "episodes", "successes", "length_1_successes")} == {
        "seeds": 2, "episodes": 5, "successes": 3, "length_1_successes": 2}
    assert (c["uniform_fits"], c["skipped_fits"]) == (1.0, 2.0)
    assert c["max_w_dev"] == pytest.approx(0.01)
    assert counts.identical_seeds(tmp_path / "task" / "td3", tmp_path / "task" / "ace-td3") == (2, 2)
    text = counts.main([str(tmp_path), "--same", "td3:ace-td3"])
    assert "| task | ace-td3 | 2 | 5 | 3 | 2 | 1 | 1 | 2 | 0.0100 |" in text
    assert "`td3` and `ace-td3` episode logs identical in 2 of 2 seeds" in text
