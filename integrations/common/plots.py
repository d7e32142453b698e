"""End-of-run figures: the learning curve and the causal weights over training
(what the paper's Figures 2 and 16-19 show)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from integrations.common.runlog import read_csv

__all__ = ["plot_learning_curve", "plot_causal_weights"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | os.PathLike[str]) -> Path:
    """Lay out, write the PNG and free the figure."""
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_learning_curve(
    eval_csv: str | os.PathLike[str], path: str | os.PathLike[str], title: str = "", *,
    metric: str = "return_mean", ylabel: str = "evaluation return", xlabel: str = "environment steps",
) -> Path | None:
    """Evaluation return (and success rate, when present) against environment steps.

    ``metric`` / ``ylabel`` / ``xlabel`` pick another column and axis names (offline RL
    plots the normalised score against gradient steps)."""
    rows = read_csv(eval_csv)
    if not rows:
        return None
    plt = _pyplot()
    steps = np.array([r["step"] for r in rows])
    has_success = "success_rate" in rows[0] and any(np.isfinite(r["success_rate"]) for r in rows)
    fig, axes = plt.subplots(1, 2 if has_success else 1, figsize=(10 if has_success else 5.5, 3.8), squeeze=False)
    ax = axes[0, 0]
    ax.plot(steps, [r[metric] for r in rows], marker="o", ms=3)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    if has_success:
        ax = axes[0, 1]
        ax.plot(steps, [r["success_rate"] for r in rows], marker="o", ms=3, color="tab:green")
        ax.set(xlabel=xlabel, ylabel="success rate", ylim=(-0.05, 1.05), title=title)
        ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def plot_causal_weights(
    steps: Sequence[int], weights: Sequence[Sequence[float]], path: str | os.PathLike[str], title: str = "",
    labels: Sequence[str] | None = None, xlabel: str = "environment steps",
) -> Path | None:
    """One line per action dimension: its causal weight at each refit."""
    if len(steps) == 0:
        return None
    plt = _pyplot()
    w = np.asarray(weights, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for i in range(w.shape[1]):
        ax.plot(steps, w[:, i], marker=".", label=labels[i] if labels else f"a{i}")
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set(xlabel=xlabel, ylabel="causal weight", title=title or "causal weights of action dimensions")
    ax.legend(fontsize=7, ncol=max(1, w.shape[1] // 8), loc="best")
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)
