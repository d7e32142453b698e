"""The study report's Markdown (``<name>.md``): per-task and aggregate tables, the
probability of improvement, how to read them, the notes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from integrations.analysis.scores import KINDS, TaskScores
from integrations.analysis.stats import Interval


def _digits(kind: str) -> int:
    """Decimals of a score kind in the tables: 1 for a raw return, 2 for a rate or normalised score."""
    return 1 if kind == "return" else 2


def _uniform_cell(row: Mapping[str, Any]) -> str:
    """The "uniform causal fits" cell of a report row (``–`` where no fit was logged)."""
    if row["uniform_source"] == "none":
        return "–"
    fits, uniform, skipped = row["causal_fits"], row["uniform_fits"], row["skipped_fits"]
    spread = row.get("weight_spread", math.nan)
    tail = f"; {int(skipped)} skipped" + (f"; max/min w {spread:.2f}" if math.isfinite(spread) else "")
    if not math.isfinite(fits):  # counters without a fit count
        return f"{int(uniform)} uniform (fits not counted){tail}"
    share = f"{uniform / fits:.0%}" if fits else "–"
    return f"{int(uniform)} of {int(fits)} ({share}){tail}"


def span(counts: Any) -> str:
    """``3`` or ``2-4``: the numbers of runs of the tasks."""
    c = sorted(set(counts))
    return str(c[0]) if len(c) == 1 else f"{c[0]}-{c[-1]}"


def _iv(row: Mapping[str, Any], key: str, digits: int) -> str:
    """``row[key]`` with its interval (``key_low``, ``key_high``) as ``point [low, high]``."""
    return Interval(row.get(key, math.nan), row.get(f"{key}_low", math.nan), row.get(f"{key}_high", math.nan)).format(digits)


def _pm(row: Mapping[str, Any], key: str, digits: int) -> str:
    """``mean ± std`` of ``row``'s ``key_mean`` and ``key_std`` (``–`` when there is no mean)."""
    m, s = row.get(f"{key}_mean", math.nan), row.get(f"{key}_std", math.nan)
    return "–" if not math.isfinite(m) else f"{m:.{digits}f} ± {s:.{digits}f}"


def report_markdown(tasks: Sequence[TaskScores], rows: Sequence[Mapping[str, Any]], improvement: Sequence[Mapping[str, Any]],
              notes: Sequence[str], header: str, reps: int, seed: int, name: str, pngs: Sequence[Path]) -> str:
    """The report's Markdown: ``header``, the per-task and aggregate tables of ``rows``, the
    probability of improvement, how to read them (``reps`` and ``seed`` of the intervals),
    the plots ``pngs`` and the ``notes``."""
    kinds = KINDS
    lines = [header, ""] if header else []
    lines += ["## Per task", "",
              "| env | algo | score | seeds | steps (evals) | final mean ± std | final IQM [95% CI] | "
              "final optimality gap [95% CI] | AUC mean ± std | AUC IQM [95% CI] | uniform causal fits |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        if row["env"] == "aggregate":
            continue
        d = _digits(row["score"])
        lines.append(f"| {row['env']} | {row['algo']} | {kinds[row['score']]} | {row['seeds']} | "
                     f"{row['final_step']:,} ({row['evals']}) | {_pm(row, 'final', d)} | {_iv(row, 'final_iqm', d)} | "
                     f"{_iv(row, 'final_optimality_gap', d)} | {_pm(row, 'auc', d)} | {_iv(row, 'auc_iqm', d)} | "
                     f"{_uniform_cell(row)} |")
    agg = [r for r in rows if r["env"] == "aggregate"]
    if agg:
        lines += ["", f"## Aggregate over {agg[0]['tasks']} tasks ({agg[0]['score']} scores)", "",
                  "| algo | runs per task | score | IQM [95% CI] | mean [95% CI] | median [95% CI] | "
                  "optimality gap [95% CI] | mean ± std over seeds | uniform causal fits |",
                  "|---|---:|---|---:|---:|---:|---:|---:|---|"]
        for row in agg:
            for p in ("final", "auc"):
                lines.append(f"| {row['algo']} | {row['seeds']} | {p} | {_iv(row, f'{p}_iqm', 2)} | "
                             f"{_iv(row, f'{p}_mean', 2)} | {_iv(row, f'{p}_median', 2)} | "
                             f"{_iv(row, f'{p}_optimality_gap', 2)} | {_pm(row, p, 2)} | "
                             f"{_uniform_cell(row) if p == 'final' else ''} |")
    if improvement:
        lines += ["", "## Probability of improvement", "",
                  "| X | Y | task | runs X / Y | P(X > Y), final [95% CI] | P(X > Y), AUC [95% CI] |",
                  "|---|---|---|---:|---:|---:|"]
        for item in improvement:
            final, auc = (Interval(item[f"{w}_p"], item[f"{w}_low"], item[f"{w}_high"]) for w in ("final", "auc"))
            lines.append(f"| {item['x']} | {item['y']} | {item['task']} | {item['runs_x']} / {item['runs_y']} | "
                         f"{final.format(2)} | {auc.format(2)} |")
    lines += ["", "## How to read this", "",
              "Score per task: " + "; ".join(f"{t.env}: {kinds[t.kind]}" for t in tasks) + ". The success rate is the "
              "fraction of evaluation episodes that reached the task's success flag; the normalised return is "
              "(R - random) / (expert - random) with the given reference returns; a raw return is only compared "
              "within its task (aggregates across tasks use success / normalised scores only).",
              "",
              "Final: the score at the last evaluation step every run of the task reached ('steps'; 'evals' is the "
              "number of common evaluations). AUC: the area under the score's evaluation curve over those steps "
              "divided by their span (the time-averaged score). Mean ± std: over seeds, sample std (ddof 1); in "
              "the aggregate table, of each run's mean over the tasks (the k-th lowest seed of every task form run k).",
              "",
              "IQM: interquartile mean (25% trimmed mean over runs x tasks, int(0.25 N) values cut at each end, as "
              "scipy.stats.trim_mean and rliable). Median: of the per-task means (rliable's; for one task, its mean). Optimality gap: 1 - mean(min(score, "
              "1)), for success / normalised scores only. P(X > Y): the chance that a run of X beats a run of Y on a "
              "task (ties 1/2), averaged over tasks; it is scale-free, so it covers raw-return tasks too.",
              "",
              f"Intervals: 95% percentile intervals of the stratified bootstrap (runs resampled with replacement "
              f"within each task; X and Y independently for P(X > Y)), {reps} replications, seed {seed} "
              "(Agarwal et al., NeurIPS 2021; rliable). With one seed an interval is the point itself.",
              "",
              "Uniform causal fits: fits whose weights were all 1 (within 1e-6), when ACE's causality-aware entropy "
              "is plain SAC's, summed over the cell's seeds, with the skipped fits (constant reward, e.g. before a "
              "sparse task's first success); from each run's last train.csv row (counter 'causal/uniform_fits' / "
              "'causal/fits'), or detected in the logged causal_weight_* rows where the counter is absent (only "
              "the fits current at a logged row are seen; 'weight changes': without a fit counter, the changes of "
              "the logged weights, where a uniform fit after a uniform one is invisible). 'max/min w': the spread of the last logged weights, mean "
              "over the seeds (1 = uniform). Source per cell: "
              + ("; ".join(f"{r['env']} {r['algo']}: {r['uniform_source']}" for r in rows
                           if r["env"] != "aggregate" and r["uniform_source"] != "none") or "no causal fits logged")
              + "."]
    if pngs:
        lines += ["", "Plots: " + ", ".join(f"`{p.name}`" for p in pngs) + " (IQM curves with CI bands; "
                  "performance profiles of the final scores)."]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", f"Files: `{name}.csv` (one row per task x algo, plus aggregate rows), `{name}_improvement.csv`."]
    return "\n".join(lines) + "\n"
