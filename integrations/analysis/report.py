"""The study report: per-task scores, rliable's aggregates with stratified bootstrap CIs.

A study is algorithms x tasks x seeds of training runs; this module reads their logs and
writes ``<name>.md``, ``<name>.csv`` and plots with the statistics of Agarwal et al.,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS 2021) and
their library ``rliable``:

* **score per task**: the success rate on tasks whose evaluation reports one, the return
  normalised as ``(R - random) / (expert - random)`` where reference returns are given
  (they win over the success rate: the user asked for them), else the raw return;
* **final score** (the last evaluation step every run of the task reached) and **AUC
  score** (area under the evaluation curve over those steps divided by their span, the
  time-averaged score);
* **aggregates** over runs and tasks: IQM, mean, median (of task means) and optimality
  gap, each with a 95% percentile interval of the stratified bootstrap (runs resampled with
  replacement within each task); across tasks only for success / normalised scores (raw
  returns of different tasks are never averaged);
* **probability of improvement** ``P(X > Y)`` (Mann-Whitney U over ``n_x * n_y`` pairs,
  ties count 1/2, averaged over tasks; scale-free, so it is aggregated over every task) with
  its interval from the independent stratified bootstrap of X's and Y's runs;
* **sample-efficiency curves** (IQM against environment steps with pointwise CI bands) and
  **performance profiles** (the fraction of runs with score above tau, with CI bands);
* the share of **uniform causal fits** (ACE's entropy is SAC's when every weight is 1)
  and of skipped fits per (task, algo), from each run's ``train.csv``.

The pieces live beside this writer, one job each: :mod:`~integrations.analysis.logs` (the
run folders), :mod:`~integrations.analysis.scores` (scores per task),
:mod:`~integrations.analysis.stats` (the statistics, and why they are computed here rather
than by ``rliable.library``), :mod:`~integrations.analysis.report_plots` (the figures) and
:mod:`~integrations.analysis.markdown` (``<name>.md``). From the shell::

    python -m integrations.analysis.report OUT [--results DIR] [--ref ...] [--compare ...]
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from integrations.analysis.logs import RunLog, env_slug, find_runs, uniform_fits
from integrations.analysis.markdown import report_markdown, span
from integrations.analysis.report_plots import report_figures
from integrations.analysis.scores import COMPARABLE, aggregate_matrix, build_tasks, parse_refs
from integrations.analysis.stats import (
    METRICS,
    NAN_INTERVAL,
    Interval,
    interval_estimates,
    probability_of_improvement_interval,
    probability_of_improvement_tasks,
)


def parse_compare(items: Sequence[str]) -> list[tuple[str, str]]:
    """Pairs for P(X > Y): ``["ace:sac", "causal-sac:sac"]`` -> ``[("ace", "sac"), ("causal-sac", "sac")]``.

    Repeated pairs are kept once. Raises ValueError naming the bad item.
    """
    pairs: list[tuple[str, str]] = []
    for item in items:
        x, sep, y = item.partition(":")
        x, y = x.strip(), y.strip()
        if not sep or not x or not y or ":" in y:
            raise ValueError(f"--compare {item!r}: expected '<algo X>:<algo Y>', e.g. 'ace:sac'")
        if x == y:
            raise ValueError(f"--compare {item!r}: compares {x!r} with itself")
        if (x, y) not in pairs:
            pairs.append((x, y))
    return pairs


def _mean_std(values: np.ndarray[Any, Any]) -> tuple[float, float]:
    """Mean and sample std (ddof 1; 0 for one value) of the finite values; nan, nan for none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _cell_stats(scores: np.ndarray[Any, Any], kind: str, reps: int, seed: int) -> dict[str, Interval]:
    """The metrics of one (task, algo) cell with their intervals (optimality gap only for comparable scores)."""
    metrics = METRICS if kind in COMPARABLE else ("iqm", "mean", "median")
    stats = interval_estimates(scores[:, None], metrics, reps, seed)
    return {m: stats.get(m, NAN_INTERVAL) for m in METRICS}


def _csv_columns() -> list[str]:
    """The columns of ``<name>.csv``, in order."""
    cols = ["env", "algo", "score", "tasks", "seeds", "seed_list", "final_step", "evals"]
    for p in ("final", "auc"):
        cols += [f"{p}_mean", f"{p}_std"]
        for m in METRICS:
            cols += [f"{p}_{m}", f"{p}_{m}_low", f"{p}_{m}_high"]
    cols += ["final_return_mean", "final_return_std", "final_success_mean", "final_success_std", "final_per_seed",
             "causal_fits", "uniform_fits", "uniform_share", "skipped_fits", "weight_spread", "uniform_source"]
    return cols


def _put(row: dict[str, Any], prefix: str, stats: Mapping[str, Interval]) -> None:
    """Store each metric's interval in ``row`` as ``<prefix>_<metric>`` and its ``_low`` / ``_high``."""
    for m, iv in stats.items():
        row[f"{prefix}_{m}"], row[f"{prefix}_{m}_low"], row[f"{prefix}_{m}_high"] = iv.point, iv.low, iv.high


def _causal_summary(runs: Sequence[RunLog]) -> dict[str, Any]:
    """The uniform / skipped causal fits of ``runs`` summed, with the mean weight spread."""
    per_run = [uniform_fits(r.train) for r in runs]
    sources = sorted({p["source"] for p in per_run if p["source"] != "none"})
    counted = [p for p in per_run if p["source"] != "none"]
    if not counted:
        return {"causal_fits": math.nan, "uniform_fits": math.nan, "uniform_share": math.nan,
                "skipped_fits": math.nan, "weight_spread": math.nan, "uniform_source": "none"}
    fits = sum(p["fits"] for p in counted)
    uniform = sum(p["uniform"] for p in counted)
    spreads = [p["spread"] for p in counted if math.isfinite(p["spread"])]
    return {"causal_fits": fits, "uniform_fits": uniform, "uniform_share": uniform / fits if fits else math.nan,
            "skipped_fits": sum(p["skipped"] for p in counted),
            "weight_spread": float(np.mean(spreads)) if spreads else math.nan,
            "uniform_source": "+".join(sources) + (f" ({len(counted)} of {len(runs)} runs)" if len(counted) < len(runs) else "")}


def write_report(out: Path, results: Path, *, name: str = "study", refs: Mapping[str, tuple[float, float]] | None = None,
                 compare: Sequence[tuple[str, str]] = (), header: str = "", reps: int = 2000, seed: int = 0,
                 plots: bool = True, envs: Sequence[str] | None = None, algos: Sequence[str] | None = None,
                 runs: Sequence[RunLog] | None = None, reference_lines: Mapping[str, Mapping[str, float]] | None = None
                 ) -> dict[str, Any]:
    """Read every run under ``out`` and write ``<name>.md``, ``<name>.csv``,
    ``<name>_improvement.csv`` and the plots into ``results``.

    Args:
        out: root of the run folders (``<env-slug>/<algo>/seed_<seed>/eval.csv``).
        results: folder of the report files (created).
        name: stem of the report files.
        refs: ``{task: (random, expert)}`` reference returns (see :func:`parse_refs`).
        compare: ``(X, Y)`` pairs for P(X > Y) (see :func:`parse_compare`).
        header: markdown placed at the top (the study's command, say).
        reps: bootstrap replications of every interval.
        seed: seed of the bootstrap draws.
        plots: also write the PNGs (needs matplotlib).
        envs, algos: report only these tasks / algorithms (None: every run under ``out``;
            a study folder can hold runs of earlier studies).
        runs: the runs to report, already read and chosen (say, only the finished ones);
            None: every run under ``out`` (:func:`~integrations.analysis.logs.find_runs`).
        reference_lines: ``{task: {label: score}}``, horizontal lines drawn on that task's
            curve (a random policy's score, say).

    Returns:
        A summary: ``{"md", "csv", "improvement_csv", "pngs", "tasks": {env: kind}, "rows",
        "aggregate": {which: {algo: {metric: Interval}}}, "improvement": [...], "notes",
        "reps", "seed"}``.

    Raises:
        FileNotFoundError: ``out`` holds no run (or ``runs`` is empty).
        ValueError: a compared algorithm has no runs, or no task has common evaluations.
    """
    refs = dict(refs or {})
    notes: list[str] = []
    if runs is None:
        runs = find_runs(Path(out))
    elif not runs:
        raise FileNotFoundError(f"no runs given to report (of {out})")
    if envs is not None or algos is not None:
        wanted_envs = None if envs is None else {k for e in envs for k in (e, env_slug(e))}
        kept = [r for r in runs if (wanted_envs is None or r.env in wanted_envs) and (algos is None or r.algo in algos)]
        if not kept:
            raise FileNotFoundError(f"no runs under {out} for envs {envs} and algos {algos} "
                                    f"(found {sorted({(r.env, r.algo) for r in runs})})")
        if len(kept) < len(runs):
            notes.append(f"{len(runs) - len(kept)} runs under {out} of other tasks / algorithms are left out.")
        runs = kept
    tasks = build_tasks(runs, refs, notes)
    algos = list(dict.fromkeys(a for t in tasks for a in sorted(t.algos)))
    for x, y in compare:
        for a in (x, y):
            if a not in algos:
                raise ValueError(f"--compare {x}:{y}: no runs of algorithm {a!r} under {out} (found {algos})")
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)

    rows: list[dict[str, Any]] = []
    for t in tasks:
        for algo, (seeds, _score, ret, suc) in t.algos.items():
            row: dict[str, Any] = {"env": t.env, "algo": algo, "score": t.kind, "tasks": 1, "seeds": len(seeds),
                                   "seed_list": " ".join(map(str, seeds)), "final_step": int(t.steps[-1]),
                                   "evals": len(t.steps)}
            for prefix, values in (("final", t.final(algo)), ("auc", t.auc(algo))):
                row[f"{prefix}_mean"], row[f"{prefix}_std"] = _mean_std(values)
                _put(row, prefix, _cell_stats(values, t.kind, reps, seed))
            row["final_return_mean"], row["final_return_std"] = _mean_std(ret[:, -1])
            row["final_success_mean"], row["final_success_std"] = _mean_std(suc[:, -1])
            row["final_per_seed"] = " ".join(f"{x:.3g}" for x in t.final(algo))
            row.update(_causal_summary(t.runs[algo]))
            rows.append(row)

    comparable = [t for t in tasks if t.kind in COMPARABLE]
    raw = [t.env for t in tasks if t.kind not in COMPARABLE]
    aggregates: dict[str, dict[str, dict[str, Interval]]] = {"final": {}, "auc": {}}
    if len(comparable) >= 2:
        if raw:
            notes.append(f"aggregates over tasks leave out {', '.join(raw)}: scored by raw return, which is not "
                         "comparable across tasks (pass --ref random=...,expert=... to normalise it).")
        for algo in algos:
            per = {}
            for which in ("final", "auc"):
                m = aggregate_matrix(comparable, algo, which, notes if which == "final" else None)
                if m is None:
                    continue
                aggregates[which][algo] = per[which] = interval_estimates(m[0], METRICS, reps, seed)
            if not per:
                notes.append(f"no aggregate for {algo}: it has no runs on some of the comparable tasks.")
                continue
            mf = aggregate_matrix(comparable, algo, "final", None)
            assert mf is not None
            row = {"env": "aggregate", "algo": algo, "score": "/".join(sorted({t.kind for t in comparable})),
                   "tasks": len(comparable), "seeds": mf[0].shape[0], "seed_list": "",
                   "final_step": "", "evals": ""}
            for which, stats in per.items():
                mat = aggregate_matrix(comparable, algo, which, None)
                assert mat is not None
                row[f"{which}_mean"], row[f"{which}_std"] = _mean_std(mat[0].mean(axis=1))
                _put(row, which, stats)
            row.update(_causal_summary([r for t in comparable for r in t.runs[algo]]))
            rows.append(row)
    elif tasks:
        notes.append("no aggregate over tasks: " + (
            f"only {len(comparable)} task has success / normalised scores" if comparable else
            "every task is scored by its raw return, which is not comparable across tasks") + "; per-task results only.")

    improvement: list[dict[str, Any]] = []
    for x, y in compare:
        shared = [t for t in tasks if x in t.algos and y in t.algos]
        for t in shared:
            item: dict[str, Any] = {"x": x, "y": y, "task": t.env, "tasks": 1, "runs_x": len(t.final(x)),
                                    "runs_y": len(t.final(y))}
            for which in ("final", "auc"):
                iv = probability_of_improvement_interval(getattr(t, which)(x), getattr(t, which)(y), reps, seed)
                item |= {f"{which}_p": iv.point, f"{which}_low": iv.low, f"{which}_high": iv.high}
            improvement.append(item)
        if len(shared) >= 2:
            item = {"x": x, "y": y, "task": f"all {len(shared)} tasks", "tasks": len(shared),
                    "runs_x": span(len(t.final(x)) for t in shared), "runs_y": span(len(t.final(y)) for t in shared)}
            for which in ("final", "auc"):
                iv = probability_of_improvement_tasks([getattr(t, which)(x) for t in shared],
                                                      [getattr(t, which)(y) for t in shared], reps, seed)
                item |= {f"{which}_p": iv.point, f"{which}_low": iv.low, f"{which}_high": iv.high}
            improvement.append(item)
        if not shared:
            notes.append(f"P({x} > {y}): no task has runs of both.")

    pngs = report_figures(tasks, comparable, algos, results, name, reps, seed, notes,
                          reference_lines=reference_lines) if plots else []

    columns = _csv_columns()
    csv_path = results / f"{name}.csv"
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k, "")) for k in columns})
    imp_path = results / f"{name}_improvement.csv"
    with open(imp_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["x", "y", "task", "tasks", "runs_x", "runs_y", "final_p", "final_low",
                                                "final_high", "auc_p", "auc_low", "auc_high"])
        writer.writeheader()
        for item in improvement:
            writer.writerow({k: _csv_value(v) for k, v in item.items()})

    text = report_markdown(tasks, rows, improvement, notes, header, reps, seed, name, pngs)
    md_path = results / f"{name}.md"
    md_path.write_text(text)
    return {"md": md_path, "csv": csv_path, "improvement_csv": imp_path, "pngs": pngs,
            "tasks": {t.env: t.kind for t in tasks}, "rows": rows, "aggregate": aggregates,
            "improvement": improvement, "notes": notes, "reps": reps, "seed": seed, "text": text}


def _csv_value(v: Any) -> Any:
    """A CSV cell: a float as its repr (empty when not finite), anything else as it is."""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return v


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m integrations.analysis.report OUT [--results DIR] [--ref ...] [--compare ...]``."""
    import argparse

    from integrations.cli import prog

    p = argparse.ArgumentParser(prog=prog("python -m integrations.analysis.report"), description="Rebuild a study report from its run folders.")
    p.add_argument("out", type=Path)
    p.add_argument("--results", type=Path, default=None)
    p.add_argument("--name", default="study")
    p.add_argument("--ref", nargs="*", default=[])
    p.add_argument("--compare", nargs="*", default=[])
    p.add_argument("--reps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        summary = write_report(args.out, args.results or args.out, name=args.name, refs=parse_refs(args.ref),
                               compare=parse_compare(args.compare), reps=args.reps, seed=args.seed)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary["text"])
    return 0


if __name__ == "__main__":
    sys.exit(_main())
