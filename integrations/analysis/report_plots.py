"""The study report's figures: sample-efficiency curves (IQM over runs x tasks against
environment steps, with pointwise CI bands) and performance profiles of the final scores.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from integrations.analysis.scores import COMPARABLE, KINDS, TaskScores, aggregate_matrix
from integrations.analysis.stats import iqm_curve, performance_profile


def _score_axis(ax: Any, kind: str, group: Sequence[TaskScores]) -> None:
    """The y axis of a curve panel: a success rate on [0, 1] only (no negative success
    rates), a raw return with its zero line (the reference an untrained or
    do-nothing policy sits near on locomotion tasks); and, when every run of every arm has
    the same value at every evaluation (lines drawn on top of each other), a note saying so."""
    if all(t.kind == "success" for t in group):
        ax.set_ylim(0.0, 1.0)
        for line in ax.get_lines():
            line.set_clip_on(False)  # a curve at exactly 0 or 1 stays visible on the frame
    elif all(t.kind == "return" for t in group):
        ax.axhline(0.0, color="black", lw=0.8, ls="--", label="return 0", gid="zero_line")
    values = np.concatenate([t.algos[a][1].ravel() for t in group for a in t.algos])
    if values.size and np.all(values == values[0]):
        ax.text(0.5, 0.5, f"every run of every arm: {values[0]:g} at every evaluation", transform=ax.transAxes,
                ha="center", va="center", fontsize=8, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def report_figures(tasks: Sequence[TaskScores], comparable: Sequence[TaskScores], algos: Sequence[str], results: Path,
          name: str, reps: int, seed: int, notes: list[str],
          reference_lines: Mapping[str, Mapping[str, float]] | None = None) -> list[Path]:
    """``<name>.png`` (IQM curves with CI bands) and ``<name>_profiles.png`` (performance
    profiles); ``reference_lines`` (``{task: {label: score}}``) are dotted horizontal lines
    on that task's curve panel."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        notes.append("matplotlib is not installed: no plots.")
        return []
    colors = {a: f"C{i}" for i, a in enumerate(algos)}
    panels: list[tuple[str, str, list[TaskScores]]] = [(t.env, KINDS[t.kind], [t]) for t in tasks]
    agg_steps: np.ndarray[Any, Any] | None = None
    if len(comparable) >= 2:
        shared = sorted(set.intersection(*(set(t.steps.tolist()) for t in comparable)))
        if len(shared) >= 2:
            agg_steps = np.asarray(shared)
            panels.append((f"aggregate of {len(comparable)} tasks", "score",
                           list(comparable)))
        else:
            notes.append("no aggregate IQM curve: the comparable tasks share fewer than 2 evaluation steps.")
    paths: list[Path] = []
    # sample-efficiency curves
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    for ax, (title, kind, group) in zip(axes[0], panels, strict=True):
        for algo in algos:
            if not all(algo in t.algos for t in group):
                continue
            if len(group) == 1:
                steps, curves = group[0].steps, group[0].algos[algo][1][:, None, :]
            else:
                assert agg_steps is not None
                steps = agg_steps
                cols = []
                for t in group:
                    pos = np.searchsorted(t.steps, agg_steps)
                    cols.append(t.algos[algo][1][:, pos])
                n = min(len(c) for c in cols)
                curves = np.stack([c[:n] for c in cols], axis=1)
            point, low, high = iqm_curve(curves, reps, seed)
            if len(group) == 1:  # one task: each seed's own curve, faint, under the IQM
                for run in curves[:, 0, :]:
                    ax.plot(steps, run, color=colors[algo], lw=0.6, alpha=0.3, gid=f"seed_{algo}")
            ax.plot(steps, point, color=colors[algo], lw=1.8, label=f"{algo} (IQM of {curves.shape[0]} runs)",
                    gid=f"iqm_{algo}")
            ax.fill_between(steps, low, high, color=colors[algo], alpha=0.2, linewidth=0)
        _score_axis(ax, kind, group)
        if len(group) == 1:
            for label, value in (reference_lines or {}).get(group[0].env, {}).items():
                ax.axhline(value, color="dimgrey", lw=1.0, ls=":", label=label, gid="reference_line", clip_on=False)
        ax.set_title(f"{title}: IQM of {kind}", fontsize=9)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(kind)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    title = (f"{', '.join(algos)}: IQM over runs (x tasks), thin lines: single runs, band: 95% stratified "
             f"bootstrap CI ({reps} reps)")
    fig.suptitle(textwrap.fill(title, width=int(13 * 4.6 * len(panels))), fontsize=9)  # ~13 characters an inch
    fig.tight_layout()
    paths.append(results / f"{name}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    # performance profiles of the final scores
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    for ax, (title, kind, group) in zip(axes[0], panels, strict=True):
        mats = {a: mat[0] for a in algos if (mat := aggregate_matrix(group, a, "final", None)) is not None}
        if not mats:
            continue
        values = np.concatenate([m.ravel() for m in mats.values()])
        lo, hi = float(values.min()), float(values.max())
        if all(t.kind in COMPARABLE for t in group):  # scores on [0, 1]: show the whole range
            lo, hi = min(lo, 0.0), max(hi, 1.0)
        taus = np.linspace(lo, hi, 81) if hi > lo else np.array([lo - 0.5, lo, lo + 0.5])
        for algo, m in mats.items():
            point, low, high = performance_profile(m, taus, reps, seed)
            ax.plot(taus, point, color=colors[algo], label=f"{algo} (n={m.shape[0]})")
            ax.fill_between(taus, low, high, color=colors[algo], alpha=0.2, linewidth=0)
        ax.set_title(f"{title}: final {kind}", fontsize=9)
        ax.set_xlabel("score threshold tau")
        ax.set_ylabel("fraction of runs with score > tau")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("performance profiles (score distributions), band: 95% CI", fontsize=9)
    fig.tight_layout()
    paths.append(results / f"{name}_profiles.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths
