"""The end-of-run figures (integrations.analysis.plots) on a synthetic run directory: what they
draw (axis labels, lines, heatmap shape, reset and fit markers at the logged steps)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from integrations.analysis import plots as P  # noqa: E402
from integrations.common.runlog import read_csv  # noqa: E402

NAN = math.nan


def _write(path: Path, rows: list[dict[str, float]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([{k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows])


def _run_dir(tmp_path: Path, dim: int = 2, success: bool = False) -> Path:
    """A run as the loop writes it: 10 episodes, 3 evaluations, 5 train rows; resets logged
    at steps 400 (eta 0.3) and 800 (eta 0.1); uniform fits rise at 200 and 600, a skip at 400."""
    run = tmp_path / "run"
    run.mkdir()
    eps = [{"step": 100 * (i + 1), "return": float(i), "length": 100.0} for i in range(10)]
    if success:
        for i, e in enumerate(eps):
            e["success"] = float(i >= 5)
    _write(run / "episodes.csv", eps)
    _write(run / "eval.csv", [{"step": s, "return_mean": m, "return_std": 1.0, "length_mean": 100.0,
                               "success_rate": sr if success else NAN}
                              for s, m, sr in ((300, 1.0, 0.0), (600, 4.0, 0.5), (1000, 8.0, 1.0))])
    train = []
    for j, step in enumerate((200, 400, 600, 800, 1000)):
        row: dict[str, float] = {"step": step, "critic_loss": 1.0, "reset/eta": NAN, "reset/dormancy": NAN}
        row.update({f"causal_weight_{i}": 1.0 + 0.1 * i * j for i in range(dim)})
        row["causal/uniform_fits"] = (1, 1, 2, 2, 2)[j]
        row["causal/skipped_fits"] = (0, 1, 1, 1, 1)[j]
        row["dormancy"] = (0.05, 0.3, 0.2, 0.1, 0.15)[j]
        train.append(row)
    train[1]["reset/eta"], train[3]["reset/eta"] = 0.3, 0.1
    _write(run / "train.csv", train)
    return run


def _by_gid(ax, gid: str) -> list:
    return [a for a in ax.get_children() if a.get_gid() == gid]


def _vlines_x(ax, gid: str) -> list[float]:
    return [float(np.asarray(line.get_xdata())[0]) for line in _by_gid(ax, gid)]


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def test_smooth_is_the_trailing_mean() -> None:
    np.testing.assert_allclose(P.smooth([2.0, 4.0, 6.0, 8.0, 10.0], 3), [2.0, 3.0, 4.0, 6.0, 8.0])
    np.testing.assert_allclose(P.smooth([5.0], 10), [5.0])
    with pytest.raises(ValueError, match="window must be >= 1, got 0"):
        P.smooth([1.0], 0)


def test_reset_points_from_reset_eta_or_from_the_reset_counter() -> None:
    # update rows: reset/eta only on the row whose last update reset
    rows = [{"step": 1.0, "reset/eta": NAN}, {"step": 2.0, "reset/eta": 0.4}, {"step": 3.0, "reset/eta": NAN}]
    assert P.reset_points(rows) == [(2.0, 0.4)]
    # the agents' logs: the update's reset/eta is NaN on most rows, the counter tells when, the
    # last eta rides along as reset/last_eta
    rows = [{"step": 1.0, "reset/count": 0, "reset/last_eta": NAN, "reset/eta": NAN},
            {"step": 2.0, "reset/count": 1, "reset/last_eta": 0.4, "reset/eta": NAN},
            {"step": 3.0, "reset/count": 1, "reset/last_eta": 0.4, "reset/eta": NAN},
            {"step": 4.0, "reset/count": 3, "reset/last_eta": 0.1, "reset/eta": 0.1}]
    assert P.reset_points(rows) == [(2.0, 0.4), (4.0, 0.1)]


def test_learning_curve_draws_episodes_smoothed_evals_and_resets(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    fig = P.learning_curve_figure(run / "eval.csv", "t", episodes_csv=run / "episodes.csv",
                                  train_csv=run / "train.csv", window=4)
    assert fig is not None and len(fig.axes) == 1  # no success rate: no second axis
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == ("environment steps", "return", "t")
    raw, = _by_gid(ax, "episode_return")
    sm, = _by_gid(ax, "episode_return_smoothed")
    ev, = _by_gid(ax, "eval")
    np.testing.assert_allclose(raw.get_ydata(), np.arange(10.0))
    # trailing mean of 4 over 0..9: 0, 0.5, 1, 1.5, then i - 1.5
    np.testing.assert_allclose(sm.get_ydata(), [0, 0.5, 1, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5])
    assert raw.get_alpha() == 0.25 and sm.get_alpha() is None  # raw faint, smoothed opaque
    np.testing.assert_allclose(ev.get_xdata(), [300, 600, 1000])
    np.testing.assert_allclose(ev.get_ydata(), [1, 4, 8])
    assert sorted(_vlines_x(ax, "reset")) == [400.0, 800.0]


def test_learning_curve_success_rate_on_a_second_axis(tmp_path: Path) -> None:
    run = _run_dir(tmp_path, success=True)
    fig = P.learning_curve_figure(run / "eval.csv", episodes_csv=run / "episodes.csv", train_csv=run / "train.csv")
    assert fig is not None and len(fig.axes) == 2
    ax2 = fig.axes[1]
    assert ax2.get_ylabel() == "success rate"
    line, = _by_gid(ax2, "success_rate")
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.5, 1.0])  # eval's, not training's
    assert not _by_gid(ax2, "reset")  # the resets are on the return axis, once


def test_causal_weights_lines_and_fit_markers(tmp_path: Path) -> None:
    run = _run_dir(tmp_path, dim=3)
    steps, weights = P.train_causal_weights(read_csv(run / "train.csv"))
    assert steps == [200, 400, 600, 800, 1000]
    np.testing.assert_allclose(np.asarray(weights)[:, 2], [1.0, 1.2, 1.4, 1.6, 1.8])
    fig = P.causal_weights_figure(steps, weights, train_csv=run / "train.csv")
    ax = fig.axes[0]
    assert ax.get_ylabel() == "causal weight" and ax.get_xlabel() == "environment steps"
    assert len([g for g in (a.get_gid() for a in ax.get_lines()) if g and g.startswith("causal_weight_")]) == 3
    assert _vlines_x(ax, "uniform_fit") == [200.0, 600.0]  # the uniform-fit count rose there
    assert _vlines_x(ax, "skipped_fit") == [400.0]
    assert not _by_gid(ax, "causal_heatmap")


def test_causal_weights_heatmap_above_eight_dimensions() -> None:
    steps = [100, 200, 400]
    w = np.arange(3 * 30, dtype=float).reshape(3, 30)
    fig = P.causal_weights_figure(steps, w)
    ax = fig.axes[0]
    mesh, = _by_gid(ax, "causal_heatmap")
    np.testing.assert_array_equal(np.asarray(mesh.get_array()).reshape(30, 3), w.T)  # rows: dimensions
    assert ax.get_ylabel() == "action dimension"
    assert not [a for a in ax.get_lines() if (a.get_gid() or "").startswith("causal_weight_")]
    # cells centred on the fits: edges halfway between them
    np.testing.assert_allclose(mesh.get_coordinates()[0, :, 0], [50, 150, 300, 500])
    with pytest.raises(ValueError, match=r"len\(steps\)=2"):
        P.causal_weights_figure([1, 2], w)


def test_dormancy_with_resets_and_their_eta(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    fig = P.dormancy_figure(run / "train.csv")
    ax = fig.axes[0]
    assert ax.get_ylabel() == "gradient dormancy degree"
    line, = _by_gid(ax, "dormancy")
    np.testing.assert_allclose(line.get_ydata(), [0.05, 0.3, 0.2, 0.1, 0.15])
    assert _vlines_x(ax, "reset") == [400.0, 800.0]
    assert [t.get_text() for t in ax.texts] == ["eta=0.3", "eta=0.1"]
    assert P.dormancy_figure([{"step": 1.0, "critic_loss": 1.0}]) is None


def test_plot_run_regenerates_every_figure(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    out = P.main([str(run), "--out", str(tmp_path / "figs")])
    assert sorted(out) == ["causal_weights", "dormancy", "learning_curve"]
    for path in out.values():
        assert path.parent == tmp_path / "figs"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match="nope"):
        P.plot_run(tmp_path / "nope")


def test_plot_run_draws_the_weights_at_each_fit_from_fits_csv_or_from_the_history_it_is_given(tmp_path, monkeypatch):
    """What the loops' figures hook draws: the agent's causal history when the loop passes it;
    redrawn from a run directory, fits.csv's weights at each fit's data step (the same points),
    else train.csv's logged weights."""
    run = _run_dir(tmp_path)
    seen: list[tuple[list[float], list[list[float]]]] = []
    labels: list[tuple[str, str]] = []
    monkeypatch.setattr(P, "plot_causal_weights",
                        lambda steps, weights, *a, **k: seen.append((list(steps), [list(w) for w in weights])))
    monkeypatch.setattr(P, "plot_learning_curve", lambda *a, xlabel, ylabel, **k: labels.append((xlabel, ylabel)))
    P.plot_run(run)  # no fits.csv: the weights in use at each train.csv row
    _write(run / "fits.csv", [{"step": 210.0, "data_step": 200.0, "uniform": 1.0, "w_0": 1.0, "w_1": 1.0},
                              {"step": 610.0, "data_step": 600.0, "uniform": 0.0, "w_0": 1.4, "w_1": 0.6}])
    P.plot_run(run)
    P.plot_run(run, causal_history=([200], [[1.2, 0.8]]))
    P.plot_run(run, causal_history=([], []))  # an agent without fits: no figure, whatever the logs hold
    assert seen == [([200.0, 400.0, 600.0, 800.0, 1000.0], [[1.0, 1.0 + 0.1 * j] for j in range(5)]),
                    ([200.0, 600.0], [[1.0, 1.0], [1.4, 0.6]]), ([200], [[1.2, 0.8]]), ([], [])]
    # an online run that finished no episode is still drawn against environment steps (train.csv's steps/s)
    (run / "episodes.csv").unlink()
    P.plot_run(run)
    _write(run / "train.csv", [{"step": 10.0, "critic_loss": 1.0, "steps_per_second": 50.0}])
    P.plot_run(run)
    _write(run / "train.csv", [{"step": 10.0, "critic_loss": 1.0, "updates_per_second": 50.0}])
    P.plot_run(run)
    assert labels[-3:] == [("gradient steps", "evaluation return"), ("environment steps", "return"),
                           ("gradient steps", "evaluation return")]
    assert labels[0] == ("environment steps", "return")


def test_resets_and_uniform_fits_are_marked_at_their_logged_steps(tmp_path: Path) -> None:
    # train.csv, every 1,000 steps, saw one reset between its rows; resets.csv has all three
    run = _run_dir(tmp_path)
    events = [{"step": 210.0, "update": 100.0, "eta": 0.2, "dormancy": 0.2},
              {"step": 310.0, "update": 200.0, "eta": 0.3, "dormancy": 0.3},
              {"step": 410.0, "update": 300.0, "eta": 0.1, "dormancy": 0.1}]
    _write(run / "resets.csv", events)
    fig = P.dormancy_figure(run / "train.csv", resets_csv=run / "resets.csv")
    assert _vlines_x(fig.axes[0], "reset") == [210.0, 310.0, 410.0]
    assert [t.get_text() for t in fig.axes[0].texts] == ["eta=0.2", "eta=0.3", "eta=0.1"]
    fig = P.learning_curve_figure(run / "eval.csv", episodes_csv=run / "episodes.csv", train_csv=run / "train.csv",
                                  resets_csv=run / "resets.csv")
    assert _vlines_x(fig.axes[0], "reset") == [210.0, 310.0, 410.0]
    fits = [{"step": 150.0, "data_step": 150.0, "uniform": 1.0, "w_0": 1.0, "w_1": 1.0},
            {"step": 250.0, "data_step": 250.0, "uniform": 0.0, "w_0": 1.5, "w_1": 0.5}]
    fig = P.causal_weights_figure([150.0, 250.0], [[1.0, 1.0], [1.5, 0.5]], fits_csv=fits,
                                  train_csv=run / "train.csv")
    assert _vlines_x(fig.axes[0], "uniform_fit") == [150.0]  # from fits.csv, not from train.csv's counters
    plt.close("all")


def test_a_single_training_episode_is_drawn_and_plot_run_titles_name_the_run(tmp_path: Path) -> None:
    fig = P.learning_curve_figure(None, episodes_csv=[{"step": 200.0, "return": -5.0, "length": 200.0}])
    raw, = _by_gid(fig.axes[0], "episode_return")
    assert raw.get_marker() == "o" and raw.get_alpha() == 1.0  # one point: visible, not a zero-length line
    plt.close(fig)
    run = _run_dir(tmp_path)
    (run / "config.json").write_text('{"algo": "ace", "env": "Hopper-v5", "seed": 2}')
    assert P.run_title(run) == "ace on Hopper-v5, seed 2"
    (run / "config.json").write_text("not json")
    assert P.run_title(run) == run.name


def test_equal_weight_dimensions_are_one_line_naming_them_all():
    """Lasso-pruned dimensions share one weight at every fit: one line, one legend entry
    naming them all, instead of lines drawn over each other (invisible legend entries)."""
    w = [[1.2, 0.9, 0.95, 0.9, 1.05, 0.9], [1.3, 0.8, 1.0, 0.8, 1.1, 0.8]]
    fig = P.causal_weights_figure([1000.0, 2000.0], w)
    ax = fig.axes[0]
    gids = sorted(g for g in (a.get_gid() for a in ax.get_lines()) if g and g.startswith("causal_weight_"))
    assert gids == ["causal_weight_0", "causal_weight_1_3_5", "causal_weight_2", "causal_weight_4"]
    assert sorted(t.get_text() for t in ax.get_legend().get_texts()) == ["a0", "a1 = a3 = a5", "a2", "a4"]
    line, = _by_gid(ax, "causal_weight_1_3_5")
    assert list(line.get_ydata()) == [0.9, 0.8]


def test_reset_eta_label_keeps_three_significant_digits():
    fig = P.dormancy_figure([{"step": 1000.0, "dormancy": 0.05, "reset/count": 0.0},
                             {"step": 2000.0, "dormancy": 0.0448, "reset/count": 1.0, "reset/last_eta": 0.0448}])
    assert [t.get_text() for t in fig.axes[0].texts] == ["eta=0.0448"]
