"""The schedule a study's runs actually took, read from their logs: ACE's soft resets and causal fits.

A spec's comment or a config says what was asked for (``--reset-interval``, ``--reset-start``,
``--causal-interval``); what a run did is in its logs, and a report states that. Per run
(:func:`run_schedule`):

* the **soft resets**: one row per reset of ``resets.csv`` (``step``: the environment step,
  ``update``: the policy update it came after); without that file, the steps where the
  ``reset/count`` of ``train.csv`` grew (the logged row's step, at or after the reset; the
  update unknown);
* the **causal fits**: the ``step`` of each row of ``fits.csv``; without it, the last
  ``causal/fits`` counter of ``train.csv`` (a count only).

:func:`describe_resets` and :func:`describe_fits` put the runs of one arm into words
(``4 per run, at updates 20,000, 40,000, 60,000 and 80,000 (environment steps 25,000, ...)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from integrations.analysis.logs import RunLog, _num, _read_csv

__all__ = ["RunSchedule", "describe_fits", "describe_resets", "run_schedule"]


@dataclass(frozen=True)
class RunSchedule:
    """What one run logged of its resets and causal fits."""

    seed: int
    #: the last step the run logged (train.csv or eval.csv)
    last_step: int
    #: (environment step, policy update) of each reset; update -1 where only train.csv told of it
    resets: tuple[tuple[int, int], ...]
    #: "resets.csv", "train.csv" or "none" (no reset logged at all: an arm without resets)
    reset_source: str
    #: the environment step of each causal fit (empty where only the count is known)
    fit_steps: tuple[int, ...]
    #: the number of causal fits (len(fit_steps), or train.csv's counter); 0 without fits
    fits: int
    #: "fits.csv", "train.csv" or "none"
    fit_source: str


def run_schedule(run: RunLog) -> RunSchedule:
    """The resets and causal fits of ``run`` from ``resets.csv`` / ``fits.csv`` in its folder,
    else from its ``train.csv`` counters (see the module's docstring)."""
    steps = [_num(r.get("step")) for r in run.train] + [float(s) for s in run.steps]
    last = int(max((s for s in steps if math.isfinite(s)), default=0))
    resets: list[tuple[int, int]] = []
    reset_rows = _read_csv(run.path / "resets.csv")
    if (run.path / "resets.csv").is_file():
        source = "resets.csv"
        for row in reset_rows:
            step, update = _num(row.get("step")), _num(row.get("update"))
            if math.isfinite(step):
                resets.append((int(step), int(update) if math.isfinite(update) else -1))
    else:
        source = "none"
        count = 0.0
        for row in run.train:
            c = _num(row.get("reset/count"))
            if math.isfinite(c):
                source = "train.csv"
                while c > count:
                    resets.append((int(_num(row.get("step"))), -1))
                    count += 1
    fit_rows = _read_csv(run.path / "fits.csv")
    if (run.path / "fits.csv").is_file():
        fit_steps = tuple(int(s) for s in (_num(r.get("step")) for r in fit_rows) if math.isfinite(s))
        fits, fit_source = len(fit_steps), "fits.csv"
    else:
        counts = [_num(r.get("causal/fits")) for r in run.train]
        counts = [c for c in counts if math.isfinite(c)]
        fit_steps, fits, fit_source = (), int(counts[-1]) if counts else 0, "train.csv" if counts else "none"
    return RunSchedule(run.seed, last, tuple(resets), source, fit_steps, fits, fit_source)


def _count(values: Sequence[int]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo}" if lo == hi else f"{lo}-{hi}"


def _listed(values: Sequence[int]) -> str:
    """``20,000, 40,000 and 60,000``."""
    text = [f"{v:,}" for v in values]
    return text[0] if len(text) == 1 else ", ".join(text[:-1]) + " and " + text[-1]


def describe_resets(schedules: Sequence[RunSchedule]) -> str:
    """The resets of one arm's runs in words: ``none`` (no ``resets.csv`` and no
    ``reset/count``: an arm without resets), ``4 per run, at updates 20,000, ...
    (environment steps 25,000, ...), in every seed`` where every run reset at the same
    updates, else the range of counts and of the first and last reset."""
    if not schedules or all(s.reset_source == "none" for s in schedules):
        return "none"
    counts = [len(s.resets) for s in schedules]
    if max(counts) == 0:
        return "0 per run"
    same = len({s.resets for s in schedules}) == 1
    resets = schedules[0].resets
    if same:
        updates = [u for _, u in resets]
        at = (f"at updates {_listed(updates)} (environment steps {_listed([s for s, _ in resets])})"
              if min(updates) >= 0 else f"logged at environment steps {_listed([s for s, _ in resets])}")
        return f"{counts[0]} per run, {at}, the same in every seed"
    with_any = [s.resets for s in schedules if s.resets]
    first, last = [r[0] for r in with_any], [r[-1] for r in with_any]
    what = "update" if all(u >= 0 for r in with_any for _, u in r) else "environment step"
    pick = 1 if what == "update" else 0
    return (f"{_count(counts)} per run; the first at {what} {_span([r[pick] for r in first])}, the last at "
            f"{what} {_span([r[pick] for r in last])} (seeds differ)")


def describe_fits(schedules: Sequence[RunSchedule]) -> str:
    """The causal fits of one arm's runs in words: ``96 per run, at environment steps 5,000
    to 100,000 (every 1,000)``; ``none`` for an arm without causal weights (no ``fits.csv``
    and no ``causal/fits``)."""
    if not schedules or all(s.fit_source == "none" for s in schedules):
        return "none"
    counts = [s.fits for s in schedules]
    steps = [s.fit_steps for s in schedules if s.fit_steps]
    if len(steps) < len(schedules):
        return f"{_count(counts)} per run (counter of train.csv; steps not logged)"
    firsts, lasts = [s[0] for s in steps], [s[-1] for s in steps]
    gaps = {b - a for s in steps for a, b in zip(s, s[1:], strict=False)}
    every = f" (every {next(iter(gaps)):,})" if len(gaps) == 1 else ""
    return f"{_count(counts)} per run, at environment steps {_span(firsts)} to {_span(lasts)}{every}"


def _span(values: Sequence[int]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


def schedule_rows(runs: Sequence[RunLog]) -> list[dict[str, Any]]:
    """One row per (task, algorithm) of ``runs``: seeds, the last logged step, the resets and
    the fits in words (:func:`describe_resets`, :func:`describe_fits`) and their counts."""
    groups: dict[tuple[str, str], list[RunLog]] = {}
    for r in runs:
        groups.setdefault((r.env, r.algo), []).append(r)
    rows = []
    for (env, algo), group in groups.items():
        sched = [run_schedule(r) for r in sorted(group, key=lambda r: r.seed)]
        resets = [len(s.resets) for s in sched]
        rows.append({"env": env, "algo": algo, "seeds": len(sched), "last_step_min": min(s.last_step for s in sched),
                     "last_step_max": max(s.last_step for s in sched), "resets_min": min(resets),
                     "resets_max": max(resets), "resets": describe_resets(sched),
                     "fits_min": min(s.fits for s in sched), "fits_max": max(s.fits for s in sched),
                     "fits": describe_fits(sched)})
    return rows
