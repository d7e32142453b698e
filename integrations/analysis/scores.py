"""The study's scores: each task's runs on their common evaluation steps, scored by success
rate, normalised return (reference returns given) or raw return; final and AUC scores.

* **score per task**: the success rate on tasks whose evaluation reports one, the return
  normalised as ``(R - random) / (expert - random)`` where reference returns are given
  (they win over the success rate: the user asked for them), else the raw return;
* **final score** (the last evaluation step every run of the task reached) and **AUC
  score** (area under the evaluation curve over those steps divided by their span, the
  time-averaged score).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from integrations.analysis.logs import RunLog, env_slug

#: Score kinds that are comparable across tasks (0 = nothing, 1 = solved / expert).
COMPARABLE: tuple[str, ...] = ("success", "normalised")
#: How the report names each score kind.
KINDS: dict[str, str] = {"success": "success rate", "normalised": "normalised return", "return": "raw return"}


def parse_refs(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Reference returns per task: ``["HalfCheetah-v5:random=-280,expert=12000"]`` ->
    ``{"HalfCheetah-v5": (-280.0, 12000.0)}``.

    The task may be omitted (``"random=0,expert=1"``): it is stored under ``"*"`` and used
    for every task without its own entry. Raises ValueError naming the bad item.

    >>> parse_refs(["HalfCheetah-v5:random=-280,expert=12000", "random=0,expert=1"])
    {'HalfCheetah-v5': (-280.0, 12000.0), '*': (0.0, 1.0)}
    """
    refs: dict[str, tuple[float, float]] = {}
    for item in items:
        task, sep, spec = item.rpartition(":")
        task = task.strip() if sep else "*"
        if sep and not task:
            raise ValueError(f"--ref {item!r}: empty task name before ':'")
        values: dict[str, float] = {}
        for part in spec.split(","):
            key, eq, value = part.partition("=")
            key = key.strip()
            if not eq or key not in ("random", "expert"):
                raise ValueError(f"--ref {item!r}: expected 'random=<number>,expert=<number>', got {part!r}")
            if key in values:
                raise ValueError(f"--ref {item!r}: {key!r} given twice")
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"--ref {item!r}: {key}={value!r} is not a number") from None
            if not math.isfinite(values[key]):
                raise ValueError(f"--ref {item!r}: {key}={value!r} is not finite")
        if set(values) != {"random", "expert"}:
            raise ValueError(f"--ref {item!r}: needs both random= and expert=, got {sorted(values)}")
        if values["expert"] == values["random"]:
            raise ValueError(f"--ref {item!r}: expert equals random ({values['random']}), nothing to normalise by")
        if task in refs:
            raise ValueError(f"--ref {item!r}: task {task!r} given twice")
        refs[task] = (values["random"], values["expert"])
    return refs


def time_average(steps: np.ndarray[Any, Any], values: np.ndarray[Any, Any]) -> float:
    """Area under the curve divided by its step span (the value itself for one point)."""
    if len(steps) == 0:
        return math.nan
    if len(steps) == 1:
        return float(values[0])
    return float(np.trapezoid(values, steps) / (steps[-1] - steps[0]))


@dataclass
class TaskScores:
    """The runs of one task on its common evaluation steps."""

    env: str
    kind: str  # "success", "normalised" or "return"
    steps: np.ndarray[Any, Any]
    #: algo -> (seeds, curves (runs, steps) of the score, raw returns (runs, steps), success (runs, steps))
    algos: dict[str, tuple[list[int], np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]]
    runs: dict[str, list[RunLog]]

    def final(self, algo: str) -> np.ndarray[Any, Any]:
        """``algo``'s score of each run at the task's last common step."""
        return self.algos[algo][1][:, -1]

    def auc(self, algo: str) -> np.ndarray[Any, Any]:
        """``algo``'s time-averaged score of each run (:func:`time_average`)."""
        return np.array([time_average(self.steps, c) for c in self.algos[algo][1]])


def _ref_for(env: str, refs: Mapping[str, tuple[float, float]]) -> tuple[float, float] | None:
    """The reference returns of ``env`` (by name, folder name, else ``*``), None if none."""
    for key in (env, env_slug(env), "*"):
        if key in refs:
            return refs[key]
    return None


def build_tasks(runs: Sequence[RunLog], refs: Mapping[str, tuple[float, float]], notes: list[str]) -> list[TaskScores]:
    """Group runs by task, truncate them to the task's common steps and score them."""
    by_env: dict[str, list[RunLog]] = {}
    for run in runs:
        by_env.setdefault(run.env, []).append(run)
    unused = set(refs) - {"*"} - {k for env in by_env for k in (env, env_slug(env))}
    if unused:
        notes.append(f"--ref given for tasks without runs (ignored): {', '.join(sorted(unused))}.")
    tasks: list[TaskScores] = []
    for env, env_runs in by_env.items():
        empty = [r for r in env_runs if len(r.steps) == 0]
        for r in empty:
            notes.append(f"{env}: {r.algo} seed {r.seed} has no evaluation yet ({r.path / 'eval.csv'}); left out.")
        env_runs = [r for r in env_runs if len(r.steps)]
        if not env_runs:
            continue
        common = sorted(set.intersection(*(set(r.steps.tolist()) for r in env_runs)))
        if not common:
            notes.append(f"{env}: its runs share no evaluation step; task left out.")
            continue
        last = common[-1]
        if any(len(r.steps) > len(common) for r in env_runs):
            limiting = [r for r in env_runs if len(set(r.steps.tolist())) == len(common)]
            names = [f"{r.algo} seed {r.seed} ({len(r.steps)} evals to step {int(r.steps.max()):,})" for r in limiting]
            if len(names) > 6:
                names = [*names[:6], f"{len(names) - 6} more"]
            others = max(int(r.steps.max()) for r in env_runs)
            notes.append(f"{env}: runs have different evaluation steps (up to step {others:,}); all runs of the task "
                         f"are truncated to the {len(common)} steps they share (to step {last:,}), "
                         + (f"set by {', '.join(names)}." if names else "as their evaluation grids differ."))
        steps = np.asarray(common, dtype=np.int64)

        def on_common(r: RunLog, values: np.ndarray[Any, Any], steps: np.ndarray[Any, Any] = steps) -> np.ndarray[Any, Any]:
            index = {int(s): i for i, s in enumerate(r.steps.tolist())}
            return np.array([values[index[int(s)]] for s in steps])

        returns = {id(r): on_common(r, r.returns) for r in env_runs}
        success = {id(r): on_common(r, r.success) for r in env_runs}
        ref = _ref_for(env, refs)
        has_success = [np.isfinite(success[id(r)]).all() for r in env_runs]
        if ref is not None:
            kind = "normalised"
            if any(has_success):
                notes.append(f"{env}: scored by the normalised return (--ref given), not by its success rate.")
        elif all(has_success):
            kind = "success"
        else:
            kind = "return"
            if any(has_success):
                missing = [f"{r.algo} seed {r.seed}" for r, ok in zip(env_runs, has_success, strict=True) if not ok]
                notes.append(f"{env}: success rate missing (nan) at some common steps in {len(missing)} of "
                             f"{len(env_runs)} runs ({', '.join(missing)}); the task is scored by its raw return.")
        bad = [f"{r.algo} seed {r.seed}" for r in env_runs if not np.isfinite(returns[id(r)]).all()]
        if bad and kind != "success":
            notes.append(f"{env}: non-finite evaluation return in {', '.join(bad)}; those runs are left out.")
        algos: dict[str, tuple[list[int], np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]] = {}
        kept: dict[str, list[RunLog]] = {}
        for r in sorted(env_runs, key=lambda r: (r.algo, r.seed)):
            if kind != "success" and not np.isfinite(returns[id(r)]).all():
                continue
            kept.setdefault(r.algo, []).append(r)
        for algo, rs in kept.items():
            ret = np.stack([returns[id(r)] for r in rs])
            suc = np.stack([success[id(r)] for r in rs])
            if kind == "success":
                score = suc
            elif kind == "normalised":
                assert ref is not None
                score = (ret - ref[0]) / (ref[1] - ref[0])
            else:
                score = ret
            algos[algo] = ([r.seed for r in rs], score, ret, suc)
        if algos:
            counts = {a: len(v[0]) for a, v in algos.items()}
            if len(set(counts.values())) > 1:
                notes.append(f"{env}: algorithms have different numbers of seeds ("
                             + ", ".join(f"{a} {n}" for a, n in counts.items()) + ").")
            tasks.append(TaskScores(env, kind, steps, algos, kept))
    if not tasks:
        raise ValueError("no task has evaluations that every one of its runs reached; nothing to report")
    return tasks


def aggregate_matrix(tasks: Sequence[TaskScores], algo: str, which: str, notes: list[str] | None
                      ) -> tuple[np.ndarray[Any, Any], list[list[int]]] | None:
    """(runs, tasks) matrix of ``algo`` over ``tasks``; tasks must share the number of runs,
    so each task keeps its first ``min`` seeds (noted)."""
    if not all(algo in t.algos for t in tasks):
        return None
    cols = [t.final(algo) if which == "final" else t.auc(algo) for t in tasks]
    seeds = [t.algos[algo][0] for t in tasks]
    n = min(len(c) for c in cols)
    if notes is not None and len({len(c) for c in cols}) > 1:
        notes.append(f"aggregate of {algo}: tasks have different numbers of seeds ("
                     + ", ".join(f"{t.env} {len(c)}" for t, c in zip(tasks, cols, strict=True))
                     + f"); each task's {n} lowest seeds are used (rliable needs a runs x tasks matrix).")
    return np.stack([c[:n] for c in cols], axis=1), [s[:n] for s in seeds]
