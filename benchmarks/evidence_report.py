"""Rebuild the evidence study's report from its committed logs, and check the committed one.

    python benchmarks/evidence_report.py            # writes the report, the README block, the site page
    python benchmarks/evidence_report.py --check    # rebuilds in a temporary folder; exit 1 and a diff if they differ

The study is ``benchmarks/specs/evidence_long.toml`` (ACE, CausalSAC and SAC x seeds x
tasks); its per-run logs are committed under ``benchmarks/results/evidence/long/runs/``
and this script reads nothing else (no run folder outside the repository, no typed
number). It writes into ``benchmarks/results/evidence/long/``:

* ``report.md``: the status of every (task, arm) of the spec, finished or how far it ran;
  the answer per task to "does ACE beat SAC here, and by how much could it without these
  seeds showing it?" (P(X > Y) with its interval, the observed difference of the mean final
  score with its interval, and the minimum detectable effect of these seeds at 80% power,
  two-sided 5%, unpaired, from the study's own seed spread); the mechanism numbers
  (gradient dormancy per arm, ACE's resets); a "What this says / does not say" section
  generated from those numbers; then the tables of
  :func:`integrations.analysis.report.write_report` (final and AUC IQM with 95% CIs,
  P(X > Y), uniform / skipped causal fits);
* ``report.csv``, ``report_improvement.csv`` (write_report's), ``report_status.csv``,
  ``report_power.csv``, ``report_dormancy.csv``;
* ``report.png`` (IQM curves with each seed's trace, the return-0 line and the random
  policy's score measured in the runs' random warm-up), ``report_profiles.png`` and
  ``mechanism_<task>.png`` (dormancy and causal weights over training,
  :mod:`integrations.analysis.mechanism`);

and the generated parts elsewhere: the block between ``<!-- evidence:start -->`` and
``<!-- evidence:end -->`` of ``README.md`` and the site page ``docs/evidence/long.md``.

Arms of a task are compared only where every seed of both reached the spec's budget
(``total_steps``); an arm short of it is reported as running (how many seeds, at which
step), never compared at a shorter budget. Every interval uses :data:`REPS` bootstrap
replications with seed :data:`SEED`, so a rebuild gives the same text.
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import math
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from integrations.analysis.logs import RunLog, env_slug, find_runs, random_phase_episodes  # noqa: E402
from integrations.analysis.mechanism import dormancy_curves, write_mechanism_figures  # noqa: E402
from integrations.analysis.power import minimum_detectable_effect  # noqa: E402
from integrations.analysis.report import _csv_value, write_report  # noqa: E402
from integrations.analysis.scores import KINDS, TaskScores, build_tasks, time_average  # noqa: E402
from integrations.analysis.stats import (  # noqa: E402
    NAN_INTERVAL,
    Interval,
    interval_estimates,
    mean_difference_interval,
    probability_of_improvement_interval,
)
from integrations.study.spec import load_spec  # noqa: E402

SPEC = ROOT / "benchmarks" / "specs" / "evidence_long.toml"
RESULTS = ROOT / "benchmarks" / "results" / "evidence" / "long"
RUNS = RESULTS / "runs"
README = ROOT / "README.md"
PAGE = ROOT / "docs" / "evidence" / "long.md"
NAME = "report"
#: Bootstrap replications and seed of every interval.
REPS, SEED = 2000, 0
#: Power and two-sided level of the minimum detectable effect.
POWER, ALPHA = 0.8, 0.05
#: The pairs (X, Y) of P(X > Y), and what each contrasts.
COMPARE: tuple[tuple[str, str, str], ...] = (
    ("ace", "sac", "ACE against its baseline"),
    ("causal-sac", "sac", "the causality-aware entropy alone"),
    ("ace", "causal-sac", "the reset's part: CausalSAC is ACE without the reset"),
)
LABELS = {"ace": "ACE", "causal-sac": "CausalSAC", "sac": "SAC"}
START, END = "<!-- evidence:start -->", "<!-- evidence:end -->"


def _label(algo: str) -> str:
    return LABELS.get(algo, algo)


def _rel(path: Path) -> str:
    """``path`` relative to the repository when inside it (the generated text never names a temporary folder)."""
    try:
        return path.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return path.name


def _digits(kind: str) -> int:
    return 1 if kind == "return" else 2


@dataclass(frozen=True)
class Arm:
    """One (task, algorithm) of the spec and how far its seeds ran."""

    env: str
    algo: str
    budget: int
    seeds: tuple[int, ...]
    #: the last evaluation step of each spec seed that has logged one
    last: Mapping[int, int]

    @property
    def finished(self) -> tuple[int, ...]:
        return tuple(s for s in self.seeds if self.last.get(s, -1) >= self.budget)

    @property
    def done(self) -> bool:
        return len(self.finished) == len(self.seeds)

    def status(self) -> str:
        """``finished: 10 seeds at 100,000 steps``, ``running: 7 of 10 seeds at 15,000 steps (budget 100,000)``
        or ``not started``."""
        if self.done:
            return f"finished: {len(self.seeds)} seeds at {self.budget:,} steps"
        if not self.last:
            return "not started"
        lo, hi = min(self.last.values()), max(self.last.values())
        at = f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"
        done = f", {len(self.finished)} of them at the budget" if self.finished else ""
        return f"running: {len(self.last)} of {len(self.seeds)} seeds at {at} steps (budget {self.budget:,}{done})"


def study_arms(spec: Path, runs: Sequence[RunLog]) -> list[Arm]:
    """Every (task, algorithm) of the spec with the last evaluation step of each of its seeds."""
    data, env_settings = load_spec(spec)
    arms = []
    for env in data["envs"]:
        settings = env_settings.get(env)
        budget = int(settings.total_steps if settings is not None and settings.total_steps else data["total_steps"])
        for algo in data["algos"]:
            last = {r.seed: int(r.steps.max()) for r in runs
                    if r.env in (env, env_slug(env)) and r.algo == algo and r.seed in data["seeds"] and len(r.steps)}
            arms.append(Arm(env, algo, budget, tuple(data["seeds"]), dict(sorted(last.items()))))
    return arms


def _finished_runs(arms: Sequence[Arm], runs: Sequence[RunLog]) -> list[RunLog]:
    done = {(a.env, a.algo): a for a in arms if a.done}
    out = []
    for r in runs:
        arm = done.get((r.env, r.algo))
        if arm is not None and r.seed in arm.seeds:
            out.append(r)
    return out


def random_references(tasks: Sequence[TaskScores]) -> dict[str, tuple[float, int, int]]:
    """Per task: the random policy's mean score over the warm-up episodes of each seed
    (:func:`~integrations.analysis.logs.random_phase_episodes`; the arms of one seed share
    them, so each seed counts once), with the numbers of episodes and seeds."""
    out: dict[str, tuple[float, int, int]] = {}
    for t in tasks:
        by_seed: dict[int, np.ndarray[Any, Any]] = {}
        for algo in sorted(t.runs):
            for run in t.runs[algo]:
                if run.seed not in by_seed:
                    returns, success = random_phase_episodes(run)
                    by_seed[run.seed] = success if t.kind == "success" else returns
        values = np.concatenate(list(by_seed.values())) if by_seed else np.array([])
        values = values[np.isfinite(values)]
        if t.kind in ("success", "return") and values.size:
            out[t.env] = (float(values.mean()), int(values.size), len(by_seed))
    return out


@dataclass(frozen=True)
class Power:
    """What one comparison could detect and what it saw, on one task's final scores.

    A raw return's effects are relative to Y's mean (0.2: 20% of it); a success rate's are
    absolute (0.2: 20 percentage points; a relative effect means little near a rate of 0).
    """

    env: str
    x: str
    y: str
    kind: str
    n: int
    mean_x: float
    mean_y: float
    std_x: float
    std_y: float
    #: pooled std (equal-variance t test) over :attr:`scale`
    cv: float
    #: minimum detectable effect in units of :attr:`scale` (nan where cv is 0 or not finite)
    mde: float
    #: mean(X) - mean(Y) over :attr:`scale` (relative for returns), with its bootstrap CI
    difference: Interval
    p: Interval

    @property
    def relative(self) -> bool:
        return self.kind != "success"

    @property
    def scale(self) -> float:
        """What an effect is a fraction of: |Y's mean| (returns) or a success rate of 1."""
        return abs(self.mean_y) if self.relative else 1.0

    @property
    def pooled_std(self) -> float:
        return math.sqrt((self.std_x**2 + self.std_y**2) / 2.0)


def power_of(t: TaskScores, x: str, y: str, p: Interval) -> Power:
    """The power statement of ``x`` against ``y`` on ``t``: the minimum detectable effect of
    their seeds (:func:`~integrations.analysis.power.minimum_detectable_effect`, unpaired, at
    the pooled seed spread over :attr:`Power.scale`) and the observed difference of the mean
    final scores with its bootstrap interval."""
    fx, fy = t.final(x), t.final(y)
    n = min(len(fx), len(fy))
    sx, sy = float(np.std(fx, ddof=1)), float(np.std(fy, ddof=1))
    pw = Power(t.env, x, y, t.kind, n, float(np.mean(fx)), float(np.mean(fy)), sx, sy, math.nan, math.nan,
               NAN_INTERVAL, p)
    cv = pw.pooled_std / pw.scale if pw.scale > 0 else math.inf
    mde = minimum_detectable_effect(n, cv, power=POWER, alpha=ALPHA) if math.isfinite(cv) and cv > 0 and n >= 2 else math.nan
    diff = mean_difference_interval(fx, fy, REPS, SEED, relative=pw.relative)
    return replace(pw, cv=cv, mde=mde, difference=diff)


@dataclass(frozen=True)
class Dormancy:
    """One arm's gradient dormancy on one task: the IQM over seeds of each seed's
    time-averaged dormancy, the per-seed values, and the arm's resets."""

    env: str
    algo: str
    per_seed: np.ndarray[Any, Any]
    iqm: Interval
    resets: tuple[int, int]  # fewest and most resets of a run (0, 0 without a reset)
    etas: tuple[float, ...]  # the eta of every reset of every seed

    @property
    def eta(self) -> float:
        """The mean eta of the resets (nan without one)."""
        return float(np.mean(self.etas)) if self.etas else math.nan


def _resets(run: RunLog) -> tuple[int, list[float]]:
    """A run's number of soft resets and the eta of each one seen in ``train.csv``."""
    count, etas = 0.0, []
    for row in run.train:
        try:
            c = float(row.get("reset/count") or "nan")
        except ValueError:
            continue
        if math.isfinite(c) and c > count:
            count = c
            try:
                etas.append(float(row.get("reset/last_eta") or "nan"))
            except ValueError:
                pass
    return int(count), [e for e in etas if math.isfinite(e)]


def dormancy_of(runs: Sequence[RunLog]) -> list[Dormancy]:
    """Per (task, arm) of ``runs``: dormancy (:func:`~integrations.analysis.mechanism.dormancy_curves`)
    averaged over training per seed, and the resets."""
    out = []
    by_arm: dict[tuple[str, str], list[RunLog]] = {}
    for r in runs:
        by_arm.setdefault((r.env, r.algo), []).append(r)
    for env, curves in sorted(dormancy_curves(runs).items()):
        for algo, c in sorted(curves.items()):
            per_seed = np.array([time_average(c.steps, trace) for trace in c.per_seed])
            iqm = interval_estimates(per_seed[:, None], ("iqm",), REPS, SEED)["iqm"]
            resets = [_resets(r) for r in by_arm[(env, algo)]]
            counts = [k for k, _ in resets]
            etas = [e for _, es in resets for e in es]
            out.append(Dormancy(env, algo, per_seed, iqm, (min(counts), max(counts)), tuple(etas)))
    return out


def _verdict(iv: Interval, x: str, y: str, what: str) -> str:
    """Whether the interval of P(X > Y) lies above, below or across 0.5, in words."""
    p = f"P({_label(x)} > {_label(y)}) = {iv.format(2)}"
    if iv.low > 0.5:
        return f"{_label(x)}'s {what} beat {_label(y)}'s ({p}, an interval above 0.5)"
    if iv.high < 0.5:
        return f"{_label(y)}'s {what} beat {_label(x)}'s ({p}, an interval below 0.5)"
    return f"no difference of {what} is shown ({p} contains 0.5)"


def _effect(value: float, pw: Power, sign: bool = False) -> str:
    """An effect of ``pw``'s scale: ``21%`` of Y's mean (returns) or ``0.39`` of a success rate."""
    if pw.relative:
        return f"{value:+.0%}" if sign else f"{value:.0%}"
    return f"{value:+.2f}" if sign else f"{value:.2f}"


def _difference(pw: Power) -> str:
    iv = pw.difference
    if not math.isfinite(iv.point):
        return f"not defined ({_label(pw.y)}'s mean is 0 or its resamples change sign)"
    return f"{_effect(iv.point, pw, True)} [{_effect(iv.low, pw, True)}, {_effect(iv.high, pw, True)}]"


def _of(pw: Power) -> str:
    return f"of {_label(pw.y)}'s mean" if pw.relative else "in success rate"


def _power_sentence(pw: Power) -> str:
    what = f"final {KINDS[pw.kind]}"
    d = _digits(pw.kind)
    means = f"{_label(pw.x)}'s mean {pw.mean_x:.{d}f}, {_label(pw.y)}'s {pw.mean_y:.{d}f}"
    if not math.isfinite(pw.mde):
        why = "no spread over seeds" if pw.cv == 0 else f"{_label(pw.y)}'s mean is 0"
        return f"{pw.n} seeds per arm: no detectable effect can be given ({why}); {means}."
    spread = (f"pooled std {pw.pooled_std:.{d}f}, {pw.cv:.0%} of {_label(pw.y)}'s mean" if pw.relative else
              f"pooled std {pw.pooled_std:.{d}f}")
    return (f"With {pw.n} seeds per arm and the spread these runs show ({spread}), a two-sided t test at "
            f"{ALPHA:.0%} detects with {POWER:.0%} power a difference of the mean {what} of {_effect(pw.mde, pw)}"
            + (f" {_of(pw)} ({pw.mde * pw.scale:.{d}f})" if pw.relative else "")
            + f"; {means}: a difference of {_difference(pw)} (95% bootstrap CI).")


def _find(items: Sequence[Mapping[str, Any]], **keys: Any) -> Mapping[str, Any] | None:
    return next((i for i in items if all(i.get(k) == v for k, v in keys.items())), None)


@dataclass
class Built:
    """What :func:`build` wrote and generated."""

    files: list[Path]
    text: str
    readme_block: str
    page: str


def build(results: Path, runs_dir: Path = RUNS, spec: Path = SPEC) -> Built:
    """Write the report into ``results`` from the logs under ``runs_dir``; returns the files
    and the generated README block and site page (not written: see :func:`write_generated`)."""
    results.mkdir(parents=True, exist_ok=True)
    runs = find_runs(runs_dir)
    arms = study_arms(spec, runs)
    finished = _finished_runs(arms, runs)
    done = {(a.env, a.algo) for a in arms if a.done}
    envs = list(dict.fromkeys(a.env for a in arms))
    algos = list(dict.fromkeys(a.algo for a in arms))
    tasks = {t.env: t for t in build_tasks(finished, {}, [])} if finished else {}
    pairs = [(x, y) for x, y, _ in COMPARE if any((e, x) in done and (e, y) in done for e in envs)]
    refs = random_references(list(tasks.values()))
    ref_lines = {env: {f"random actions ({n} warm-up episodes, {k} seeds)": v} for env, (v, n, k) in refs.items()}
    budgets = sorted({a.budget for a in arms})
    seeds = arms[0].seeds if arms else ()
    header = (f"# Evidence: {', '.join(map(_label, algos))} on {len(envs)} tasks, {len(seeds)} seeds, "
              f"{'/'.join(f'{b:,}' for b in budgets)} steps\n\n"
              "Generated by `python benchmarks/evidence_report.py` from the study's committed per-run logs "
              f"(`{_rel(RUNS)}/`) and its spec (`{_rel(spec)}`); do not edit it by hand. Arms of a task are "
              "compared only when every seed of both reached the spec's budget.")
    files: list[Path] = []
    summary: dict[str, Any] = {"rows": [], "improvement": [], "text": header + "\n\n", "pngs": []}
    if finished:
        summary = write_report(runs_dir, results, name=NAME, compare=pairs, header=header, reps=REPS, seed=SEED,
                               runs=finished, reference_lines=ref_lines)
        files += [summary["md"], summary["csv"], summary["improvement_csv"], *summary["pngs"]]
        files += write_mechanism_figures(finished, results, "mechanism")
    powers = [power_of(tasks[env], x, y, Interval(i["final_p"], i["final_low"], i["final_high"]))
              for env in envs for x, y, _ in COMPARE
              if (env, x) in done and (env, y) in done
              and (i := _find(summary["improvement"], x=x, y=y, task=env)) is not None]
    dormancy = dormancy_of(finished)
    config = _config(finished)
    sections = _sections(arms, envs, tasks, summary, powers, dormancy, refs, config)
    text = summary["text"]
    assert text.startswith(header + "\n\n"), "write_report moved the header"
    text = header + "\n\n" + sections + text[len(header) + 2:]
    md = results / f"{NAME}.md"
    md.write_text(text)
    files.append(md)
    files += _write_csvs(results, arms, powers, dormancy)
    figures = [p for p in files if p.suffix == ".png"]
    return Built(sorted(set(files)), text, _readme_block(arms, envs, summary, powers), _page(figures))


def _config(runs: Sequence[RunLog]) -> dict[str, Any]:
    """The ``config.json`` of the first run (the settings every run of the study shares)."""
    for run in sorted(runs, key=lambda r: (r.env, r.algo, r.seed)):
        try:
            return dict(json.loads((run.path / "config.json").read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return {}


def _sections(arms: Sequence[Arm], envs: Sequence[str], tasks: Mapping[str, TaskScores], summary: Mapping[str, Any],
              powers: Sequence[Power], dormancy: Sequence[Dormancy], refs: Mapping[str, tuple[float, int, int]],
              config: Mapping[str, Any]) -> str:
    """The report's own sections: status, the answer per task, mechanisms, what it says and does not."""
    lines = ["## Status", "", "| task | arm | status |", "|---|---|---|"]
    lines += [f"| {a.env} | {_label(a.algo)} | {a.status()} |" for a in arms]
    lines += ["", f"{sum(a.done for a in arms)} of {len(arms)} arms finished."]
    says: list[str] = []
    lines += ["", "## Does ACE beat SAC, and by how much could it without these seeds showing it?", ""]
    for env in envs:
        by = {a.algo: a for a in arms if a.env == env}
        t = tasks.get(env)
        lines += [f"**{env}** " + (f"(score: final {KINDS[t.kind]} at step {int(t.steps[-1]):,})" if t else
                                   "(no arm finished)") + ".", ""]
        items = []
        for x, y, why in COMPARE:
            if x not in by or y not in by:
                continue
            if not (by[x].done and by[y].done):
                waiting = ", ".join(f"{_label(a)} {by[a].status()}" for a in (x, y) if not by[a].done)
                items.append(f"- {_label(x)} vs {_label(y)} ({why}): not compared yet; {waiting}.")
                continue
            pw = next((p for p in powers if (p.env, p.x, p.y) == (env, x, y)), None)
            if pw is None:  # finished, but write_report left runs out (see its Notes)
                items.append(f"- {_label(x)} vs {_label(y)} ({why}): not compared; see the Notes below.")
                continue
            items.append(f"- {_label(x)} vs {_label(y)} ({why}): P({_label(x)} > {_label(y)}) of the final scores = "
                         f"{pw.p.format(2)}. {_power_sentence(pw)}")
            said = f"{env}, {_label(x)} vs {_label(y)}: {_verdict(pw.p, x, y, f'final {KINDS[pw.kind]}s')}"
            if math.isfinite(pw.mde):
                said += (f"; these seeds would have seen a true difference of {_effect(pw.mde, pw)} {_of(pw)} or more "
                         f"with {POWER:.0%} probability, so a smaller one can be there unseen; the observed "
                         f"difference is {_difference(pw)}")
            says.append(said + ".")
        lines += items or ["- no pair of the spec's arms on this task."]
        if t is not None and env in refs:
            v, n, k = refs[env]
            lines += ["", f"Reference: uniformly random actions score {v:.{_digits(t.kind)}f} ({KINDS[t.kind]}, mean of "
                      f"the {n} warm-up episodes of {k} seeds, before any update; dotted line on the curves)"
                      + ("; the dashed line is a return of 0, about what a policy that does nothing scores on a "
                         "locomotion task." if t.kind == "return" else ".")]
        lines.append("")
    says[:0] = _baseline_learned(envs, tasks, refs)
    lines += ["## Mechanisms: gradient dormancy and causal weights", ""]
    if dormancy:
        lines += [f"The policy's gradient dormancy (the share of its neurons whose gradient is dormant at tau = "
                  f"{config.get('dormancy_tau', math.nan)}, Definition 3.2), averaged over training per seed, then the "
                  "IQM over seeds [95% CI]; the paper's claim is that the reset lowers it. Figures: "
                  "`mechanism_<task>.png` (left: dormancy, each seed and the mean; right: the causal weight of each "
                  "action dimension over training, mean of the seeds).",
                  "", "| task | arm | seeds | mean dormancy, IQM [95% CI] | resets per run | mean reset eta | "
                  "resets with eta 0 |", "|---|---|---:|---:|---:|---:|---:|"]
        for d in dormancy:
            resets = f"{d.resets[0]}" if d.resets[0] == d.resets[1] else f"{d.resets[0]}-{d.resets[1]}"
            eta = f"{d.eta:.3f}" if math.isfinite(d.eta) else "–"
            zero = f"{sum(e == 0 for e in d.etas)} of {len(d.etas)}" if d.etas else "–"
            lines.append(f"| {d.env} | {_label(d.algo)} | {len(d.per_seed)} | {d.iqm.format(4)} | {resets} | {eta} | "
                         f"{zero} |")
        says += _dormancy_says(envs, dormancy)
    else:
        lines.append("No finished arm yet: no dormancy or causal-weight figure.")
    for env in envs:
        fits = [f"{_label(r['algo'])} {int(r['uniform_fits'])} of {int(r['causal_fits'])} uniform, "
                f"{int(r['skipped_fits'])} skipped" + (f", largest / smallest weight at the end {r['weight_spread']:.2f}"
                                                       if math.isfinite(r["weight_spread"]) else "")
                for r in summary["rows"] if r["env"] == env and r["uniform_source"] != "none"
                and math.isfinite(r["causal_fits"])]
        if fits:
            says.append(f"{env}, causal fits (a uniform one makes the causality-aware entropy SAC's; mean over seeds "
                        f"of the weight ratio): {'; '.join(fits)}.")
    lines += ["", "## What this says", ""]
    lines += [f"- {s}" for s in says] or ["- Nothing yet: no two arms of a task have finished."]
    lines += ["", "## What this does not say", ""] + [f"- {s}" for s in _not_says(arms, envs, config)]
    return "\n".join(lines) + "\n\n"


def _baseline_learned(envs: Sequence[str], tasks: Mapping[str, TaskScores],
                      refs: Mapping[str, tuple[float, int, int]]) -> list[str]:
    """Whether SAC learned each task within the budget (the study's premise: a comparison
    means something only where the baseline learns): on a success task how many seeds end
    with a nonzero success rate; on a return task whether the bootstrap interval of SAC's
    final IQM lies above the random policy's score."""
    out = []
    for env in envs:
        t = tasks.get(env)
        if t is None or "sac" not in t.algos:
            continue
        final = t.final("sac")
        if t.kind == "success":
            k, n = int((final > 0).sum()), len(final)
            verdict = ("learned it in most seeds" if 2 * k > n else
                       "learned it only in part: an effect on success is measured on few successes")
            out.append(f"{env}, did SAC learn it within the budget? {k} of {n} seeds end with a nonzero success rate "
                       f"(mean {float(final.mean()):.2f}): SAC {verdict}.")
        elif env in refs:
            random = refs[env][0]
            lo = interval_estimates(final[:, None], reps=REPS, seed=SEED)["iqm"].low  # the table's interval
            verdict = "above" if lo > random else "not above"
            out.append(f"{env}, did SAC learn it within the budget? Its final IQM's 95% interval starts at {lo:.1f}, "
                       f"{verdict} the random policy's {random:.1f}.")
    return out


def _dormancy_says(envs: Sequence[str], dormancy: Sequence[Dormancy]) -> list[str]:
    """Per task: whether ACE's dormancy was lower than each other finished arm's, and its resets."""
    says = []
    for env in envs:
        ace = next((d for d in dormancy if (d.env, d.algo) == (env, "ace")), None)
        others = [d for d in dormancy if d.env == env and d.algo != "ace"]
        if ace is None or not others:
            continue
        verdicts = []
        for other in others:
            iv = probability_of_improvement_interval(other.per_seed, ace.per_seed, REPS, SEED)
            p = f"P({_label(other.algo)}'s dormancy > ACE's) = {iv.format(2)}"
            if iv.low > 0.5:
                verdicts.append(f"the reset lowered it against {_label(other.algo)}, as the paper claims ({p})")
            elif iv.high < 0.5:
                verdicts.append(f"ACE's policy was more dormant than {_label(other.algo)}'s, against the paper's "
                                f"claim ({p})")
            else:
                verdicts.append(f"no effect of the reset on it against {_label(other.algo)} is shown ({p} contains 0.5)")
        means = ", ".join(f"{d.iqm.point:.4f} ({_label(d.algo)})" for d in (ace, *others))
        resets = (f"each of ACE's resets moved the weights a fraction eta = {ace.eta:.3f} (mean) toward a fresh "
                  f"initialisation (Eq. 4); {sum(e == 0 for e in ace.etas)} of its {len(ace.etas)} resets had eta 0 "
                  "(no dormant neuron) and left the weights as they were" if ace.etas else "ACE made no reset")
        says.append(f"{env}, dormancy: IQM of the mean dormancy {means}; {'; '.join(verdicts)}; {resets}.")
    return says


def _not_says(arms: Sequence[Arm], envs: Sequence[str], config: Mapping[str, Any]) -> list[str]:
    """The "What this does not say" items: unfinished arms, the scale, what the numbers measure."""
    out = []
    unfinished = {e: [_label(a.algo) for a in arms if a.env == e and not a.done] for e in envs}
    if any(unfinished.values()):
        out.append("Anything about the arms not finished (see Status): " + "; ".join(
            f"{e}: {', '.join(names)}" for e, names in unfinished.items() if names) + ". They are not compared at a "
            "shorter budget.")
    for env in envs:
        by = {a.algo: a for a in arms if a.env == env}
        if "ace" in by and "sac" in by and not (by["ace"].done and by["sac"].done):
            out.append(f"Whether ACE beats SAC on {env}: not answered until both arms finish.")
    if config:
        budgets = "/".join(f"{b:,}" for b in sorted({a.budget for a in arms}))
        out.append(f"How ACE compares at the paper's scale: these runs use {config.get('hidden')}x{config.get('layers')} "
                   f"networks, batch {config.get('batch_size')} and {budgets} steps (the spec's settings; the paper "
                   "trains larger networks for longer), on the tasks above only.")
    out.append("P(X > Y) and the differences are about the final scores at the budget; the AUC columns below compare "
               "the whole learning curves. The detectable effects assume a roughly normal spread over seeds (Student "
               "t); they are an order of magnitude, not the bootstrap's statistics.")
    return out


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row[k]) for k in columns})
    return path


def _write_csvs(results: Path, arms: Sequence[Arm], powers: Sequence[Power], dormancy: Sequence[Dormancy]) -> list[Path]:
    status = [{"env": a.env, "algo": a.algo, "budget": a.budget, "seeds": len(a.seeds), "logged": len(a.last),
               "finished": len(a.finished), "first_step": min(a.last.values(), default=""),
               "last_step": max(a.last.values(), default=""), "status": a.status()} for a in arms]
    power = [{"env": p.env, "x": p.x, "y": p.y, "score": p.kind, "seeds": p.n, "mean_x": p.mean_x, "mean_y": p.mean_y,
              "std_x": p.std_x, "std_y": p.std_y, "pooled_std": p.pooled_std, "cv": p.cv, "power": POWER,
              "alpha": ALPHA, "mde": p.mde, "mde_abs": p.mde * abs(p.mean_y), "difference": p.difference.point,
              "difference_low": p.difference.low, "difference_high": p.difference.high, "p": p.p.point,
              "p_low": p.p.low, "p_high": p.p.high} for p in powers]
    dorm = [{"env": d.env, "algo": d.algo, "seeds": len(d.per_seed), "dormancy_iqm": d.iqm.point,
             "dormancy_low": d.iqm.low, "dormancy_high": d.iqm.high, "resets_min": d.resets[0],
             "resets_max": d.resets[1], "eta_mean": d.eta, "resets_eta_0": sum(e == 0 for e in d.etas)}
            for d in dormancy]
    return [_write_csv(results / f"{NAME}_status.csv", status, list(status[0]) if status else ["env"]),
            _write_csv(results / f"{NAME}_power.csv", power, list(power[0]) if power else ["env"]),
            _write_csv(results / f"{NAME}_dormancy.csv", dorm, list(dorm[0]) if dorm else ["env"])]


def _readme_block(arms: Sequence[Arm], envs: Sequence[str], summary: Mapping[str, Any], powers: Sequence[Power]) -> str:
    """The README's generated "Evidence" text (between :data:`START` and :data:`END`)."""
    n_done = sum(a.done for a in arms)
    algos = list(dict.fromkeys(a.algo for a in arms))
    seeds = arms[0].seeds if arms else ()
    budgets = "/".join(f"{b:,}" for b in sorted({a.budget for a in arms}))
    state = "finished" if n_done == len(arms) else f"running: {n_done} of its {len(arms)} arms are finished"
    lines = [START,
             f"Does ACE beat SAC? The evidence study (`{_rel(SPEC)}`: {', '.join(map(_label, algos))}, {len(seeds)} "
             f"seeds, {budgets} steps on {', '.join(envs)}) is {state}; arms are compared only once they reach the full "
             f"budget. Report: [`{_rel(RESULTS / (NAME + '.md'))}`]({_rel(RESULTS / (NAME + '.md'))}), rebuilt from the "
             "committed logs by `python benchmarks/evidence_report.py` (this paragraph too).", ""]
    for env in envs:
        by = {a.algo: a for a in arms if a.env == env}
        done = [a for a in by.values() if a.done]
        if not done:
            lines.append(f"- **{env}**: no arm finished; " + "; ".join(
                f"{_label(a.algo)} {a.status()}" for a in by.values()) + ".")
            continue
        rows = {r["algo"]: r for r in summary["rows"] if r["env"] == env}
        kind = next(iter(rows.values()))["score"]
        d = _digits(kind)
        cells = [f"{_label(a)} " + (Interval(rows[a]["final_iqm"], rows[a]["final_iqm_low"], rows[a]["final_iqm_high"]
                                             ).format(d) if by[a].done else by[a].status()) for a in by]
        text = (f"- **{env}**, final {KINDS[kind]} at {by[done[0].algo].budget:,} steps, IQM [95% CI]: "
                + "; ".join(cells) + ".")
        for x, y, _ in COMPARE:
            if x not in by or y not in by:
                continue
            pw = next((p for p in powers if (p.env, p.x, p.y) == (env, x, y)), None)
            if pw is None:
                if (x, y) == ("ace", "sac"):
                    text += " P(ACE > SAC): not yet (" + ", ".join(
                        f"{_label(a)} {'running' if by[a].last else 'not started'}" for a in (x, y)
                        if not by[a].done) + ")."
                continue
            text += f" P({_label(x)} > {_label(y)}) = {pw.p.format(2)}"
            if math.isfinite(pw.mde):
                text += (f"; these seeds detect a difference of {_effect(pw.mde, pw)} {_of(pw)} ({POWER:.0%} power), "
                         f"observed {_difference(pw)}")
            text += "."
        lines.append(text)
    lines.append(END)
    return "\n".join(lines)


def _page(figures: Sequence[Path]) -> str:
    """The site page ``docs/evidence/long.md``: the report included, then its figures."""
    alt = {"report.png": "Final-score IQM curves per arm with each seed's curve, 95% bands and the reference lines",
           "report_profiles.png": "Performance profiles of the final scores per arm"}
    lines = [f'--8<-- "{_rel(RESULTS / (NAME + ".md"))}"', ""]
    for fig in sorted(figures, key=lambda p: (not p.name.startswith(NAME), p.name)):
        text = alt.get(fig.name, f"Mechanism figure: gradient dormancy per arm and ACE's causal weights over "
                                 f"training ({fig.stem.removeprefix('mechanism_')})")
        lines += [f"![{text}](../results/evidence/long/{fig.name}){{ .plot }}", ""]
    lines += ["---", "", f"Generated by `python benchmarks/evidence_report.py` (`--check` verifies that the committed "
              f"report is what the committed logs give). Source: `{_rel(RESULTS / (NAME + '.md'))}`; per-run logs: "
              f"`{_rel(RUNS)}/`."]
    return "\n".join(lines) + "\n"


def replace_block(readme: str, block: str) -> str:
    """``readme`` with the text from :data:`START` to :data:`END` replaced by ``block``."""
    start, end = readme.find(START), readme.find(END)
    if start < 0 or end < start:
        raise ValueError(f"README.md has no {START} ... {END} block to write the evidence into")
    return readme[:start] + block + readme[end + len(END):]


def write_generated(built: Built, readme: Path = README, page: Path = PAGE) -> None:
    """Write the README block and the site page of ``built``."""
    readme.write_text(replace_block(readme.read_text(), built.readme_block))
    page.write_text(built.page)


def _diff(want: str, have: str, name: str) -> str:
    return "".join(difflib.unified_diff(have.splitlines(True), want.splitlines(True), f"committed/{name}",
                                        f"rebuilt/{name}"))


def compare(built: Built, results: Path = RESULTS, readme: Path = README, page: Path = PAGE) -> list[str]:
    """One diff per generated file of ``built`` (its ``.md`` and ``.csv`` files, the README
    block, the site page) that differs from the committed one; none: they match."""
    diffs = []
    for path in built.files:
        if path.suffix not in (".md", ".csv"):
            continue
        committed = results / path.name
        have = committed.read_text() if committed.is_file() else ""
        if have != path.read_text():
            diffs.append(_diff(path.read_text(), have, path.name) or f"{committed}: missing")
    current = readme.read_text()
    start, end = current.find(START), current.find(END)
    have = current[start:end + len(END)] if 0 <= start < end else ""
    if have != built.readme_block:
        diffs.append(_diff(built.readme_block, have, readme.name))
    have = page.read_text() if page.is_file() else ""
    if have != built.page:
        diffs.append(_diff(built.page, have, _rel(page)))
    return diffs


def check(results: Path = RESULTS, runs_dir: Path = RUNS, spec: Path = SPEC, readme: Path = README,
          page: Path = PAGE) -> list[str]:
    """Rebuild from ``runs_dir`` into a temporary folder and :func:`compare` with the committed files."""
    with tempfile.TemporaryDirectory() as tmp:
        return compare(build(Path(tmp), runs_dir, spec), results, readme, page)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/evidence_report.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Arms are compared only where every seed reached the spec's budget; "
                                       f"intervals: {REPS} bootstrap replications, seed {SEED}.")
    p.add_argument("--check", action="store_true", help="rebuild in a temporary folder and exit 1 with a diff if "
                                                        "the committed report, README block or site page differ")
    p.add_argument("--runs", type=Path, default=RUNS, help=f"the per-run logs (default {_rel(RUNS)})")
    p.add_argument("--results", type=Path, default=RESULTS, help=f"the report's folder (default {_rel(RESULTS)})")
    p.add_argument("--spec", type=Path, default=SPEC, help=f"the study spec (default {_rel(SPEC)})")
    args = p.parse_args(argv)
    if args.check:
        diffs = check(args.results, args.runs, args.spec)
        for d in diffs:
            sys.stdout.write(d if d.endswith("\n") else d + "\n")
        print(f"{len(diffs)} generated file(s) differ from the committed ones" if diffs else
              "the committed report, README block and site page are what the committed logs give", file=sys.stderr)
        return 1 if diffs else 0
    built = build(args.results, args.runs, args.spec)
    if args.results.resolve() == RESULTS.resolve():
        write_generated(built)
    else:
        print(f"the README block and {_rel(PAGE)} are written only with the default --results", file=sys.stderr)
    for path in built.files:
        print(_rel(path) if path.resolve().is_relative_to(ROOT) else path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
