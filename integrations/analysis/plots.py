"""End-of-run figures (what the paper's Figures 2 and 16-19 show), drawn from a run directory.

* :func:`learning_curve_figure` - training-episode returns (raw, faint, and a trailing moving
  average), the evaluation points on top, the success rate on a second axis where the task
  has one, the soft resets (ACE paper Eq. 4) as vertical lines;
* :func:`causal_weights_figure` - the causal weights of the action dimensions at each fit
  (one line each, a heatmap when there are more than :data:`HEATMAP_ABOVE`), with the fits
  that were uniform (every effect pruned) or skipped (the data refused) marked: there ACE's
  entropy was plain SAC's;
* :func:`dormancy_figure` - the policy's gradient dormancy degree (Definition 3.2) over
  training, with the resets and their eta.

The ``*_figure`` functions return the :class:`matplotlib.figure.Figure` (for tests and
notebooks); the ``plot_*`` functions save it as a PNG. Marked artists carry a ``gid``
(``"reset"``, ``"uniform_fit"``, ``"skipped_fit"``, ``"episode_return"``,
``"episode_return_smoothed"``, ``"eval"``, ``"success_rate"``, ``"dormancy"``,
``"causal_heatmap"``, ``"causal_weight_<i>"``). :func:`plot_run` redraws every figure of a
run directory; from the shell::

    python -m integrations.analysis.plot_run RUN_DIR [--out DIR] [--title TITLE]
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from integrations.cli import prog

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "HEATMAP_ABOVE", "smooth", "reset_points", "count_increases", "train_causal_weights", "fit_causal_weights",
    "run_causal_weights",
    "learning_curve_figure", "causal_weights_figure", "dormancy_figure",
    "plot_learning_curve", "plot_causal_weights", "plot_dormancy", "plot_run", "run_title", "main",
]

#: Action dimensions above which the causal weights are a heatmap, not one line each
#: (Adroit's 24-30 dimensions would be an unreadable tangle of lines).
HEATMAP_ABOVE = 8

Rows = Sequence[Mapping[str, float]]
PathLike = str | os.PathLike[str]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rows(source: PathLike | Rows | None) -> list[Mapping[str, float]]:
    """Rows of a CSV path (missing file -> none) or rows given as they are."""
    if source is None:
        return []
    if isinstance(source, (str, os.PathLike)):
        # imported here, not at the top: importing integrations.common loads torch and gymnasium
        from integrations.common.runlog import read_csv

        return list(read_csv(source))
    return list(source)


def _column(rows: Rows, key: str) -> np.ndarray[Any, Any]:
    return np.array([float(r.get(key, math.nan)) for r in rows], dtype=float)


def _has(rows: Rows, key: str) -> bool:
    return any(math.isfinite(float(r.get(key, math.nan))) for r in rows)


def _save(fig: Figure, path: PathLike) -> Path:
    """Lay out, write the PNG and free the figure."""
    plt = _pyplot()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def smooth(values: Sequence[float] | np.ndarray[Any, Any], window: int) -> np.ndarray[Any, Any]:
    """Trailing moving average: ``out[i]`` is the mean of ``values[max(0, i-window+1) : i+1]``
    (the first points average what there is, so the line starts at the first episode).

    Example:
        >>> smooth([1.0, 2.0, 3.0, 4.0], 2).tolist()
        [1.0, 1.5, 2.5, 3.5]
    """
    if window < 1:
        raise ValueError(f"smooth: window must be >= 1, got {window}")
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(0, idx - window)
    out: np.ndarray[Any, Any] = (c[idx] - c[lo]) / (idx - lo)
    return out


def count_increases(rows: Rows, key: str) -> list[float]:
    """Steps of the rows where the counter column ``key`` rose above its previous value
    (the first row counts as a rise when its count is above 0): where the fits were uniform
    or skipped (``causal/uniform_fits``, ``causal/skipped_fits``), or a reset happened
    (``resets``).

    Example:
        >>> count_increases([{"step": 1, "n": 0}, {"step": 2, "n": 1}, {"step": 3, "n": 1}, {"step": 4, "n": 3}], "n")
        [2.0, 4.0]
    """
    out: list[float] = []
    prev = 0.0
    for r in rows:
        v = float(r.get(key, math.nan))
        if math.isfinite(v):
            if v > prev:
                out.append(float(r["step"]))
            prev = v
    return out


def reset_points(rows: Rows, events: Rows | None = None) -> list[tuple[float, float]]:
    """``(step, eta)`` of the soft resets a training log records.

    With ``events`` (a run's ``resets.csv``: one row per reset at the step it happened,
    :meth:`~integrations.common.runtime.run.TrainingRun.log_events`): those, every reset at its
    true step. Else, from ``rows`` (a train.csv, one row every ``log_every`` steps, so
    several resets between two rows show as one):

    With the ``reset/count`` column (every agent's progress row, with ``reset/last_eta`` the
    last reset's eta): the rows where it rises (the first row logged after the reset).
    Otherwise the rows with a finite ``reset/eta``: the update metrics carry it only at the
    update that reset, so a train.csv row has it when that update was the last before the
    row was logged.

    Example:
        >>> reset_points([{"step": 1000, "reset/count": 1, "reset/last_eta": 0.2}],
        ...              events=[{"step": 620, "eta": 0.1}, {"step": 940, "eta": 0.2}])
        [(620.0, 0.1), (940.0, 0.2)]
    """
    if events:
        return [(float(r["step"]), float(r.get("eta", math.nan))) for r in events]
    if _has(rows, "reset/count"):
        at = set(count_increases(rows, "reset/count"))
        return [(float(r["step"]), float(r.get("reset/last_eta", math.nan))) for r in rows if float(r["step"]) in at]
    return [(float(r["step"]), float(r["reset/eta"])) for r in rows if math.isfinite(float(r.get("reset/eta", math.nan)))]


def train_causal_weights(rows: Rows) -> tuple[list[float], list[list[float]]]:
    """``(steps, weights)`` from a train.csv's ``causal_weight_<i>`` columns (the weights in
    use at each logged step), rows without them left out; empty without those columns."""
    keys = sorted((k for r in rows[:1] for k in r if k.startswith("causal_weight_")), key=lambda k: int(k.rsplit("_", 1)[1]))
    if not keys:
        return [], []
    steps, weights = [], []
    for r in rows:
        w = [float(r.get(k, math.nan)) for k in keys]
        if all(math.isfinite(x) for x in w):
            steps.append(float(r["step"]))
            weights.append(w)
    return steps, weights


def fit_causal_weights(rows: Rows) -> tuple[list[float], list[list[float]]]:
    """``(steps, weights)`` of a run's ``fits.csv`` (one row per causal fit, at the step it
    landed: :meth:`~integrations.common.runtime.run.TrainingRun.log_events`): each fit's
    ``data_step`` (the transitions observed at its data snapshot: what the agent's
    ``causal_history()`` gives) and its weights ``w_0, w_1, ...``; empty without rows.

    Example:
        >>> fit_causal_weights([{"step": 210.0, "data_step": 200.0, "uniform": 0.0, "w_0": 1.5, "w_1": 0.5}])
        ([200.0], [[1.5, 0.5]])
    """
    keys = sorted((k for r in rows[:1] for k in r if k.startswith("w_") and k[2:].isdigit()), key=lambda k: int(k[2:]))
    return [float(r["data_step"]) for r in rows], [[float(r[k]) for k in keys] for r in rows]


def run_causal_weights(fits_csv: PathLike | Rows | None, train_csv: PathLike | Rows | None
                       ) -> tuple[list[float], list[list[float]]]:
    """``(steps, weights)`` of the causal weights a run's logs hold: the weights at each fit
    from ``fits_csv`` when it has rows (:func:`fit_causal_weights`, what an online run logs);
    else the weights in use at each logged step of ``train_csv`` (:func:`train_causal_weights`),
    from the first fit on where the log counts the fits (``causal/fits``; an offline run's
    log, which does not, every row). Empty when the logs hold no weights.

    Example:
        >>> rows = [{"step": 100.0, "causal/fits": 0.0, "causal_weight_0": 1.0},
        ...         {"step": 200.0, "causal/fits": 1.0, "causal_weight_0": 1.2}]
        >>> run_causal_weights(None, rows), run_causal_weights([], [{"step": 5.0, "causal_weight_0": 1.0}])
        (([200.0], [[1.2]]), ([5.0], [[1.0]]))
    """
    fits = _rows(fits_csv)
    if fits:
        return fit_causal_weights(fits)
    train = _rows(train_csv)
    if _has(train, "causal/fits"):
        train = [r for r in train if float(r.get("causal/fits", math.nan)) >= 1.0]
    return train_causal_weights(train)


def _mark_resets(ax: Axes, resets: Sequence[tuple[float, float]], *, annotate: bool = False) -> None:
    """One dotted vertical line per reset, labelled once in the legend; ``annotate`` writes
    each reset's eta next to its line."""
    for i, (step, eta) in enumerate(resets):
        line = ax.axvline(step, color="tab:red", ls=":", lw=1.0, alpha=0.8, label="soft reset" if i == 0 else None)
        line.set_gid("reset")
        if annotate and math.isfinite(eta):
            ax.annotate(f"eta={eta:.3g}", (step, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                        textcoords="offset points", fontsize=7, color="tab:red", rotation=90, va="top")


def learning_curve_figure(
    eval_csv: PathLike | Rows | None, title: str = "", *, episodes_csv: PathLike | Rows | None = None,
    train_csv: PathLike | Rows | None = None, metric: str = "return_mean", ylabel: str = "return",
    xlabel: str = "environment steps", window: int = 10, resets_csv: PathLike | Rows | None = None,
) -> Figure | None:
    """The learning curve: training-episode returns (raw, faint; a ``window``-episode
    trailing mean, :func:`smooth`), evaluation ``metric`` (mean +- std when the CSV has
    ``return_std``) on top, success rate on a right-hand axis when eval.csv (or, without
    it, episodes.csv) has one, soft resets as vertical lines at their steps (``resets_csv``,
    else ``train_csv``'s rows: :func:`reset_points`). A single training episode or
    evaluation is drawn as a marker. None when there is nothing to draw."""
    evals, episodes, train = _rows(eval_csv), _rows(episodes_csv), _rows(train_csv)
    evals = [r for r in evals if math.isfinite(float(r.get(metric, math.nan)))] if _has(evals, metric) else []
    episodes = [r for r in episodes if math.isfinite(float(r.get("return", math.nan)))]
    if not evals and not episodes:
        return None
    plt = _pyplot()
    fig: Figure
    fig, ax = plt.subplots(figsize=(7, 4))
    if episodes:
        steps, ret = _column(episodes, "step"), _column(episodes, "return")
        ax.plot(steps, ret, color="tab:blue", alpha=0.25 if len(ret) > 1 else 1.0, lw=0.8,
                marker="o" if len(ret) == 1 else None, label="training episodes", gid="episode_return")
        ax.plot(steps, smooth(ret, min(window, len(ret))), color="tab:blue", lw=1.8,
                label=f"training, trailing mean of {min(window, len(ret))} episodes", gid="episode_return_smoothed")
    if evals:
        steps, val = _column(evals, "step"), _column(evals, metric)
        std = _column(evals, "return_std") if metric == "return_mean" else np.full_like(val, math.nan)
        if np.isfinite(std).any():
            ax.fill_between(steps, val - np.nan_to_num(std), val + np.nan_to_num(std), color="tab:orange", alpha=0.15)
        ax.plot(steps, val, color="tab:orange", marker="o", ms=4, lw=1.2, label="evaluation", gid="eval", zorder=3)
    _mark_resets(ax, reset_points(train, _rows(resets_csv)))
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    src = evals if _has(evals, "success_rate") else episodes if _has(episodes, "success") else []
    handles, labels = ax.get_legend_handles_labels()
    if src:
        key = "success_rate" if src is evals else "success"
        sx = [r for r in src if math.isfinite(float(r.get(key, math.nan)))]
        ax2 = ax.twinx()
        y = _column(sx, key)
        if src is episodes:
            y = smooth(y, min(window, len(y)))
        line, = ax2.plot(_column(sx, "step"), y, color="tab:green", marker="s" if src is evals else None, ms=3,
                         lw=1.2, label="success rate" + (" (eval)" if src is evals else " (training)"),
                         gid="success_rate")
        ax2.set(ylabel="success rate", ylim=(-0.05, 1.05))
        handles.append(line)
        labels.append(str(line.get_label()))
    ax.legend(handles, labels, fontsize=7, loc="best")
    return cast("Figure", fig)  # fig is Any after the assignment (mypy 2.5)


def causal_weights_figure(
    steps: Sequence[float], weights: Sequence[Sequence[float]], title: str = "", *,
    labels: Sequence[str] | None = None, xlabel: str = "environment steps", train_csv: PathLike | Rows | None = None,
    fits_csv: PathLike | Rows | None = None,
) -> Figure | None:
    """The causal weights at each step of ``steps``: one line per action dimension, or a
    heatmap (rows: dimensions, columns: fits) above :data:`HEATMAP_ABOVE` dimensions.
    Uniform fits (grey dashed; at their steps from ``fits_csv``'s ``uniform`` column when
    given, else where ``train_csv``'s ``causal/uniform_fits`` count rose) and skipped fits
    (black dash-dotted, ``causal/skipped_fits``) are marked: after them ACE's weights were
    all 1, that is plain SAC. None without any step."""
    if len(steps) == 0:
        return None
    w = np.asarray(weights, dtype=float)
    if w.ndim != 2 or w.shape[0] != len(steps):
        raise ValueError(f"causal_weights_figure: weights must be (len(steps)={len(steps)}, dim A), got shape {w.shape}")
    x = np.asarray(steps, dtype=float)
    train, fits = _rows(train_csv), _rows(fits_csv)
    plt = _pyplot()
    dim = w.shape[1]
    fig: Figure
    fig, ax = plt.subplots(figsize=(7, 4))
    if dim > HEATMAP_ABOVE:
        # cell edges halfway between the fits (the first and last as wide as their neighbours)
        mid = (x[1:] + x[:-1]) / 2 if len(x) > 1 else np.array([])
        first = x[0] - (mid[0] - x[0] if mid.size else 0.5)
        last = x[-1] + (x[-1] - mid[-1] if mid.size else 0.5)
        edges = np.concatenate([[first], mid, [last]])
        mesh = ax.pcolormesh(edges, np.arange(dim + 1) - 0.5, w.T, cmap="viridis", shading="flat")
        mesh.set_gid("causal_heatmap")
        fig.colorbar(mesh, ax=ax, label="causal weight")
        ax.set_ylabel("action dimension")
        ax.set_yticks(range(0, dim, max(1, dim // 10)))
    else:
        # dimensions with the same weights at every fit (e.g. the ones the adaptive lasso
        # pruned share one softmax value) are one line with one legend entry naming them all:
        # drawn apart, each would hide the others under it
        groups: dict[bytes, list[int]] = {}
        for i in range(dim):
            groups.setdefault(w[:, i].tobytes(), []).append(i)
        for members in groups.values():
            name = " = ".join(labels[i] if labels else f"a{i}" for i in members)
            ax.plot(x, w[:, members[0]], marker=".", label=name, gid="causal_weight_" + "_".join(map(str, members)))
        ax.axhline(1.0, color="grey", lw=0.8, ls="--", gid="uniform_level")
        ax.set_ylabel("causal weight")
    uniform = ([float(r["step"]) for r in fits if float(r.get("uniform", 0.0)) == 1.0] if _has(fits, "uniform")
               else count_increases(train, "causal/uniform_fits"))
    for marks, gid, style, name in ((uniform, "uniform_fit", dict(color="grey", ls="--"), "uniform fit (= SAC)"),
                                    (count_increases(train, "causal/skipped_fits"), "skipped_fit",
                                     dict(color="black", ls="-."), "skipped fit")):
        for j, step in enumerate(marks):
            ax.axvline(step, lw=1.0, alpha=0.7, label=name if j == 0 else None, gid=gid, **style)
    ax.set(xlabel=xlabel, title=title or "causal weights of action dimensions")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=max(1, dim // 4) if dim <= HEATMAP_ABOVE else 1, loc="best")
    ax.grid(alpha=0.3)
    return cast("Figure", fig)  # fig is Any after the assignment (mypy 2.5)


def dormancy_figure(
    train_csv: PathLike | Rows | None, title: str = "", *, xlabel: str = "environment steps",
    resets_csv: PathLike | Rows | None = None,
) -> Figure | None:
    """The policy's gradient dormancy degree (ACE paper Definition 3.2; the ``dormancy``
    column) over training, the soft resets as vertical lines annotated with their
    eta (:func:`reset_points`). None when the log has no dormancy."""
    rows = _rows(train_csv)
    key = "dormancy"
    if not _has(rows, key):
        return None
    rows_k = [r for r in rows if math.isfinite(float(r.get(key, math.nan)))]
    plt = _pyplot()
    fig: Figure
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(_column(rows_k, "step"), _column(rows_k, key), color="tab:purple", marker=".", label="gradient dormancy",
            gid="dormancy")
    _mark_resets(ax, reset_points(rows, _rows(resets_csv)), annotate=True)
    ax.set(xlabel=xlabel, ylabel="gradient dormancy degree", title=title or "policy gradient dormancy")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return cast("Figure", fig)  # fig is Any after the assignment (mypy 2.5)


def plot_learning_curve(
    eval_csv: PathLike, path: PathLike, title: str = "", *, metric: str = "return_mean",
    ylabel: str = "evaluation return", xlabel: str = "environment steps",
    episodes_csv: PathLike | None = None, train_csv: PathLike | None = None, window: int = 10,
    resets_csv: PathLike | None = None,
) -> Path | None:
    """Save :func:`learning_curve_figure` to ``path``; None when there is nothing to draw.

    ``metric`` / ``ylabel`` / ``xlabel`` pick another column and axis names (offline RL
    plots the normalised score against gradient steps)."""
    fig = learning_curve_figure(eval_csv, title, episodes_csv=episodes_csv, train_csv=train_csv, metric=metric,
                                ylabel=ylabel, xlabel=xlabel, window=window, resets_csv=resets_csv)
    return None if fig is None else _save(fig, path)


def plot_causal_weights(
    steps: Sequence[float], weights: Sequence[Sequence[float]], path: PathLike, title: str = "",
    labels: Sequence[str] | None = None, xlabel: str = "environment steps", *, train_csv: PathLike | None = None,
    fits_csv: PathLike | None = None,
) -> Path | None:
    """Save :func:`causal_weights_figure` to ``path``; None without any step."""
    fig = causal_weights_figure(steps, weights, title, labels=labels, xlabel=xlabel, train_csv=train_csv,
                                fits_csv=fits_csv)
    return None if fig is None else _save(fig, path)


def plot_dormancy(train_csv: PathLike, path: PathLike, title: str = "", *, xlabel: str = "environment steps",
                  resets_csv: PathLike | None = None) -> Path | None:
    """Save :func:`dormancy_figure` to ``path``; None when the log has no dormancy."""
    fig = dormancy_figure(train_csv, title, xlabel=xlabel, resets_csv=resets_csv)
    return None if fig is None else _save(fig, path)


def run_title(run_dir: PathLike) -> str:
    """A run's figure title from its ``config.json``: ``"<algo> on <env>, seed <seed>"``
    (the parts it has; the folder's name without one).

    Example:
        >>> import json, tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "config.json").write_text(json.dumps({"algo": "ace", "env": "HalfCheetah-v5", "seed": 3}))
        >>> run_title(d)
        'ace on HalfCheetah-v5, seed 3'
    """
    import json

    run = Path(run_dir)
    try:
        cfg = json.loads((run / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return run.name
    if not isinstance(cfg, dict) or "env" not in cfg:
        return run.name
    title = f"{cfg['algo']} on {cfg['env']}" if "algo" in cfg else str(cfg["env"])
    return title + (f", seed {cfg['seed']}" if "seed" in cfg else "")


def plot_run(run_dir: PathLike, out_dir: PathLike | None = None, title: str | None = None, *,
             causal_history: tuple[Sequence[float], Sequence[Sequence[float]]] | None = None) -> dict[str, Path]:
    """Draw a run directory's figures from its CSVs: ``learning_curve.png``,
    ``causal_weights.png`` and ``dormancy.png``, written to ``out_dir`` (default: the run
    directory). An offline run (neither episodes.csv nor train.csv's ``steps_per_second``) is
    drawn against gradient steps, with the normalised score when eval.csv has one. Returns
    name -> path of the figures drawn.

    The causal weights are drawn at each fit: ``causal_history``'s ``(steps, weights)`` when
    given (an agent's ``causal_history()``; empty: no figure), else the logs' (fits.csv,
    else train.csv: :func:`run_causal_weights`). The loops draw a finished run's figures with
    it, passing their agent's history: the agents' entry points give it as their run's
    ``figures`` hook (:class:`~integrations.common.runtime.console.Figures`)."""
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"plot_run: run directory {str(run)!r} does not exist")
    if not any(run.glob("*.csv")):
        raise FileNotFoundError(f"plot_run: {str(run)!r} holds no eval.csv, episodes.csv or train.csv")
    out = Path(out_dir) if out_dir is not None else run
    out.mkdir(parents=True, exist_ok=True)
    title = run_title(run) if title is None else title
    evals, train = _rows(run / "eval.csv"), _rows(run / "train.csv")
    online = (run / "episodes.csv").is_file() or _has(train, "steps_per_second")
    xlabel = "environment steps" if online else "gradient steps"
    scored = _has(evals, "normalized_score")
    plots: dict[str, Path | None] = {
        "learning_curve": plot_learning_curve(
            run / "eval.csv", out / "learning_curve.png", title=title, xlabel=xlabel,
            metric="normalized_score" if scored else "return_mean",
            ylabel="normalised score" if scored else "return" if online else "evaluation return",
            episodes_csv=run / "episodes.csv", train_csv=run / "train.csv", resets_csv=run / "resets.csv"),
    }
    steps, weights = causal_history if causal_history is not None else run_causal_weights(run / "fits.csv", train)
    plots["causal_weights"] = plot_causal_weights(steps, weights, out / "causal_weights.png",
                                                  title=f"causal weights, {title}", xlabel=xlabel,
                                                  train_csv=run / "train.csv", fits_csv=run / "fits.csv")
    plots["dormancy"] = plot_dormancy(run / "train.csv", out / "dormancy.png", title=f"gradient dormancy, {title}",
                                      xlabel=xlabel, resets_csv=run / "resets.csv")
    return {k: v for k, v in plots.items() if v is not None}


def main(argv: Sequence[str] | None = None) -> dict[str, Path]:
    """``python -m integrations.analysis.plot_run RUN_DIR [--out DIR] [--title TITLE]``."""
    parser = argparse.ArgumentParser(prog=prog("python -m integrations.analysis.plot_run"),
                                     description="Redraw a run directory's learning curve, causal weights and dormancy.")
    parser.add_argument("run_dir", help="a run directory (eval.csv, episodes.csv, train.csv)")
    parser.add_argument("--out", default=None, help="where to write the PNGs (default: the run directory)")
    parser.add_argument("--title", default=None, help="figure title (default: the run directory's name)")
    args = parser.parse_args(argv)
    plots = plot_run(args.run_dir, args.out, args.title)
    print(", ".join(f"{k}: {v}" for k, v in plots.items()) or "nothing to draw")
    return plots
