"""Rebuild an evidence study's report from its committed logs, and check the committed one.

    python benchmarks/evidence_report.py                      # the long study: report, README block, site page
    python benchmarks/evidence_report.py --check              # rebuilds in a temporary folder; exit 1 and a diff if they differ
    python benchmarks/evidence_report.py --study 200k         # the 200k-step study (--study all: every study)

The studies are the rows of :data:`STUDIES`: a spec (ACE, CausalSAC and SAC x seeds x
tasks), the folder of its report with its committed per-run logs under ``runs/``, its site
page and the markers of its README block; this script reads nothing else (no run folder
outside the repository, no typed number). For the long study
(``benchmarks/specs/evidence_long.toml``) it writes into ``benchmarks/results/evidence/long/``:

* ``report.md``: the status of every (task, arm) of the spec, finished or how far it ran;
  the schedule the runs took (soft resets and causal fits, and when, per arm), read from
  their logs (:mod:`integrations.analysis.schedule`), not from the spec's comments; the
  answer per task to "does ACE beat SAC here, and by how much could it without these seeds
  showing it?" (:mod:`integrations.analysis.comparison`: P(X > Y) with its interval, the
  observed difference of the mean final score, the minimum detectable effect at 80% power,
  two-sided 5%, from the study's own seed spread, unpaired and paired by seed, with a
  Bonferroni view of the comparisons per task; for success rates exact tests of proportions,
  not a t test); the mechanism numbers (gradient dormancy per arm, ACE's resets; the reset's
  effect only as ACE vs CausalSAC, which differ by nothing else); a "What this says / does
  not say" section generated from those numbers; then the tables of
  :func:`integrations.analysis.report.write_report` (final and AUC IQM with 95% CIs,
  P(X > Y), uniform / skipped causal fits);
* ``report.csv``, ``report_improvement.csv`` (write_report's), ``report_status.csv``,
  ``report_schedule.csv``, ``report_power.csv``, ``report_dormancy.csv``;
* ``report.png`` (IQM curves with each seed's trace, the return-0 line and the random
  policy's score measured in the runs' random warm-up), ``report_profiles.png`` and
  ``mechanism_<task>.png`` (dormancy and causal weights over training,
  :mod:`integrations.analysis.mechanism`);

and the generated parts elsewhere: the study's block of ``README.md`` (the long study's
between ``<!-- evidence:start -->`` and ``<!-- evidence:end -->``; a study whose markers are
missing gets its block right after the one named by :attr:`Study.after`) and its site page
(``docs/evidence/long.md``).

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from integrations.analysis.comparison import FISHER, MCNEMAR, PAIRED_T, RANK_SIM, Comparison, compare_arms  # noqa: E402
from integrations.analysis.logs import RunLog, env_slug, find_runs, random_phase_episodes  # noqa: E402
from integrations.analysis.mechanism import dormancy_curves, write_mechanism_figures  # noqa: E402
from integrations.analysis.report import _csv_value, write_report  # noqa: E402
from integrations.analysis.schedule import schedule_rows  # noqa: E402
from integrations.analysis.scores import KINDS, TaskScores, build_tasks, time_average  # noqa: E402
from integrations.analysis.stats import (  # noqa: E402
    Interval,
    interval_estimates,
    paired_difference_interval,
    probability_of_improvement_interval,
)
from integrations.study.spec import load_spec  # noqa: E402

EVIDENCE = ROOT / "benchmarks" / "results" / "evidence"
SPECS = ROOT / "benchmarks" / "specs"
README = ROOT / "README.md"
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


@dataclass(frozen=True)
class Study:
    """One evidence study: where its spec, logs, report, site page and README block are."""

    key: str
    spec: Path
    #: the report's folder; the committed per-run logs are its ``runs/``
    results: Path
    page: Path
    #: the markers of its README block
    start: str
    end: str
    #: a README without this study's markers gets its block right after this marker (None: refuse)
    after: str | None
    #: the README block's first words
    intro: str
    #: the title of its site page in mkdocs.yml's nav
    nav: str

    @property
    def runs(self) -> Path:
        return self.results / "runs"

    @property
    def command(self) -> str:
        return "python benchmarks/evidence_report.py" + ("" if self.key == "long" else f" --study {self.key}")


#: The studies this script reports (``--study``).
STUDIES: dict[str, Study] = {
    "long": Study("long", SPECS / "evidence_long.toml", EVIDENCE / "long", ROOT / "docs" / "evidence" / "long.md",
                  "<!-- evidence:start -->", "<!-- evidence:end -->", None, "Does ACE beat SAC? The evidence study",
                  "Evidence: ACE vs CausalSAC vs SAC, the powered study"),
    "200k": Study("200k", SPECS / "evidence_200k.toml", EVIDENCE / "200k", ROOT / "docs" / "evidence" / "200k.md",
                  "<!-- evidence-200k:start -->", "<!-- evidence-200k:end -->", "<!-- evidence:end -->",
                  "The 200k-step locomotion study, powered for a 10% difference",
                  "Evidence: HalfCheetah, 24 paired seeds, 200,000 steps"),
}
LONG = STUDIES["long"]
#: The long study's places (the defaults of every function below).
SPEC, RESULTS, RUNS, PAGE, START, END = LONG.spec, LONG.results, LONG.runs, LONG.page, LONG.start, LONG.end


def _study(study: Study | str) -> Study:
    if isinstance(study, Study):
        return study
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; choose from {', '.join(STUDIES)}")
    return STUDIES[study]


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


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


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


def _spec_runs(arms: Sequence[Arm], runs: Sequence[RunLog]) -> list[RunLog]:
    """The runs of the spec's arms and seeds (finished or not)."""
    keys = {(a.env, a.algo) for a in arms}
    seeds = {(a.env, a.algo): set(a.seeds) for a in arms}
    return [r for r in runs if (r.env, r.algo) in keys and r.seed in seeds[(r.env, r.algo)]]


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


def comparison_of(t: TaskScores, x: str, y: str, comparisons: int, episodes: int = 1) -> Comparison:
    """The comparison of ``x`` against ``y`` on ``t``'s final scores
    (:func:`~integrations.analysis.comparison.compare_arms`: unpaired and paired by seed, MDEs
    at :data:`POWER` and :data:`ALPHA`, and at ``ALPHA / comparisons``)."""
    seeds_x, _, ret_x, _ = t.algos[x]
    seeds_y, _, ret_y, _ = t.algos[y]
    return compare_arms(t.env, t.kind, x, y, seeds_x, t.final(x), seeds_y, t.final(y), comparisons=comparisons,
                        power=POWER, alpha=ALPHA, reps=REPS, seed=SEED, episodes=episodes,
                        steps=[int(s) for s in t.steps], curves_x=ret_x, curves_y=ret_y)


@dataclass(frozen=True)
class Dormancy:
    """One arm's gradient dormancy on one task: the IQM over seeds of each seed's
    time-averaged dormancy, the per-seed values, and the arm's resets."""

    env: str
    algo: str
    seeds: tuple[int, ...]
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
            out.append(Dormancy(env, algo, tuple(c.seeds), per_seed, iqm, (min(counts), max(counts)), tuple(etas)))
    return out


def _verdict(iv: Interval, x: str, y: str, what: str) -> str:
    """Whether the interval of P(X > Y) lies above, below or across 0.5, in words."""
    p = f"P({_label(x)} > {_label(y)}) = {iv.format(2)}"
    if iv.low > 0.5:
        return f"{_label(x)}'s {what} beat {_label(y)}'s ({p}, an interval above 0.5)"
    if iv.high < 0.5:
        return f"{_label(y)}'s {what} beat {_label(x)}'s ({p}, an interval below 0.5)"
    return f"no difference of {what} is shown ({p} contains 0.5)"


def _effect(value: float, c: Comparison, sign: bool = False) -> str:
    """An effect of ``c``'s scale: ``21%`` of Y's mean (returns) or ``0.39`` of a success rate."""
    if c.relative:
        return f"{value:+.0%}" if sign else f"{value:.0%}"
    return f"{value:+.2f}" if sign else f"{value:.2f}"


def _interval(iv: Interval, c: Comparison) -> str:
    if not math.isfinite(iv.point):
        return f"not defined ({_label(c.y)}'s mean is 0 or its resamples change sign)"
    return f"{_effect(iv.point, c, True)} [{_effect(iv.low, c, True)}, {_effect(iv.high, c, True)}]"


def _of(c: Comparison) -> str:
    return f"of {_label(c.y)}'s mean" if c.relative else "in success rate"


def _mde(value: float, c: Comparison) -> str:
    """``15%`` / ``0.67``, or ``none`` where it is not defined."""
    return _effect(value, c) if math.isfinite(value) else "none"


def _identical(until: int | None, steps: Sequence[int]) -> str:
    if until is None or until < 0:
        return ""
    if steps and until >= steps[-1]:
        return "; their evaluations were identical at every step in every seed"
    if steps and until == steps[0]:
        return f"; their first evaluations, at step {until:,}, were identical in every seed"
    return f"; their evaluations were identical up to step {until:,} in every seed"


def _seeds(n_x: int, n_y: int) -> str:
    return f"{n_x} seeds per arm" if n_x == n_y else f"{n_x} and {n_y} seeds"


def _unpaired_sentence(c: Comparison, t: TaskScores, episodes: int) -> str:
    """The unpaired power statement of ``c``: the test, what it detects, the observed difference."""
    d = _digits(c.kind)
    means = f"{_label(c.x)}'s mean {c.mean_x:.{d}f}, {_label(c.y)}'s {c.mean_y:.{d}f}"
    observed = f"{means}: a difference of {_interval(c.difference, c)} (95% bootstrap CI, the arms resampled independently)"
    if c.relative:
        if not math.isfinite(c.mde):
            why = "no spread over seeds" if c.pooled_std == 0 else f"{_label(c.y)}'s mean is 0"
            return f"Unpaired, {c.n} seeds per arm: no detectable effect can be given ({why}); {observed}."
        return (f"Unpaired: with {c.n} seeds per arm and the spread these runs show (pooled std {c.pooled_std:.{d}f}, "
                f"{c.cv:.0%} of {_label(c.y)}'s mean), a two-sided t test at {c.alpha:.0%} detects with {c.power:.0%} "
                f"power a difference of the mean final {KINDS[c.kind]} of {_effect(c.mde, c)} {_of(c)} "
                f"({c.mde_abs:.{d}f}); {observed}.")
    fx, fy = t.final(c.x), t.final(c.y)
    if c.test == FISHER:
        what = (f"Unpaired: each seed's final success rate is 0 or 1 ({int(fx.sum())} of {fx.size} seeds of "
                f"{_label(c.x)} succeeded, {int(fy.sum())} of {fy.size} of {_label(c.y)}), so a seed is one success "
                "or failure and the test is Fisher's exact test on them (a t test on 0/1 outcomes understates what it "
                f"takes): with {_seeds(fx.size, fy.size)}, two-sided at {c.alpha:.0%}, it detects with "
                f"{c.power:.0%} power")
    else:
        what = (f"Unpaired: each seed's final success rate is a fraction of its {episodes} evaluation episodes, so the "
                "test is a rank test on the per-seed fractions (Mann-Whitney, two-sided at "
                f"{c.alpha:.0%}), its power simulated from a beta-binomial model of the seeds (intra-seed correlation "
                f"{c.icc:.2f}): with {_seeds(fx.size, fy.size)} it detects with {c.power:.0%} power")
    if not math.isfinite(c.mde):
        return f"{what} no increase over {_label(c.y)}'s rate of {c.mean_y:.2f}, not even to 1; {observed}."
    return (f"{what} an increase of {c.mde:.2f} over {_label(c.y)}'s rate of {c.mean_y:.2f} (to "
            f"{c.mean_y + c.mde:.2f}); {observed}.")


def _rho_words(c: Comparison) -> str:
    assert c.paired is not None
    rho = c.paired.rho
    if not math.isfinite(rho):
        return "the pairs' correlation, which cannot be estimated where an arm's scores are all alike, taken as 0"
    if c.paired.test == MCNEMAR and rho < 0:
        return f"the pairs' correlation r = {rho:.2f} taken as 0"
    return f"at the pairs' correlation r = {rho:.2f}"


def _paired_sentence(c: Comparison, steps: Sequence[int]) -> str:
    """The paired statement of ``c``: what the seeds shared, the paired test's MDE and the
    per-seed differences."""
    p = c.paired
    if p is None:
        return "Not paired: fewer than 2 seeds ran both arms."
    d = _digits(c.kind)
    scale = c.scale
    shared = f"Paired by seed ({p.n} seeds ran both arms{_identical(p.identical_until, steps)}"
    diff = (f"the mean per-seed difference is {_interval(p.difference, c)} (95% bootstrap CI over seeds, each "
            "seed's pair kept together)")
    ratio = f", {c.ratio:.2f} times the unpaired MDE" if math.isfinite(c.ratio) else ""
    if p.test == PAIRED_T:
        rho = f"; correlation of their final {KINDS[c.kind]}s r = {p.rho:.2f}" if math.isfinite(p.rho) else ""
        if not math.isfinite(p.mde):
            return f"{shared}{rho}): no paired MDE (the differences have no spread); {diff}."
        return (f"{shared}{rho}): the per-seed differences have std {p.sd:.{d}f} ({p.sd / scale:.0%} of "
                f"{_label(c.y)}'s mean), so a paired t test detects {_effect(p.mde, c)} {_of(c)} "
                f"({p.mde * scale:.{d}f}) with {c.power:.0%} power{ratio}; {diff}.")
    if p.test == MCNEMAR:
        counts = (f"{_label(c.x)} alone succeeded on {_plural(p.only_x, 'seed')}, {_label(c.y)} alone on {p.only_y}, "
                  f"both on {p.both}")
        gain = ("; pairing buys nothing without a positive correlation of the seeds' outcomes"
                if math.isfinite(c.ratio) and c.ratio >= 1 else "")
        mde = (f"an increase of {p.mde:.2f} over {_label(c.y)}'s rate" if math.isfinite(p.mde) else
               "no increase, not even to 1,")
        return (f"{shared}; {counts}): the exact McNemar test of these pairs detects with {c.power:.0%} power {mde}"
                f"{ratio} ({_rho_words(c)}){gain}; {diff}.")
    return f"{shared}): {diff}; no paired MDE is computed for fractional success rates."


def _find(items: Sequence[Mapping[str, Any]], **keys: Any) -> Mapping[str, Any] | None:
    return next((i for i in items if all(i.get(k) == v for k, v in keys.items())), None)


@dataclass
class Built:
    """What :func:`build` wrote and generated."""

    files: list[Path]
    text: str
    readme_block: str
    page: str
    study: Study = LONG


def _read_runs(runs_dir: Path) -> list[RunLog]:
    """The runs under ``runs_dir``; none when it is missing or empty (a study whose logs are not committed yet)."""
    if not runs_dir.is_dir() or not any(runs_dir.rglob("eval.csv")):
        return []
    return find_runs(runs_dir)


def _episodes(config: Mapping[str, Any]) -> int:
    try:
        return max(1, int(config.get("eval_episodes", 1)))
    except (TypeError, ValueError):
        return 1


def build(results: Path, runs_dir: Path | None = None, spec: Path | None = None, study: Study | str = "long") -> Built:
    """Write ``study``'s report into ``results`` from the logs under ``runs_dir`` (default: the
    study's ``runs/``) and ``spec`` (default: the study's); returns the files and the
    generated README block and site page (not written: see :func:`write_generated`)."""
    st = _study(study)
    runs_dir = st.runs if runs_dir is None else runs_dir
    spec = st.spec if spec is None else spec
    results.mkdir(parents=True, exist_ok=True)
    all_runs = _read_runs(runs_dir)
    arms = study_arms(spec, all_runs)
    runs = _spec_runs(arms, all_runs)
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
    header = (f"# Evidence: {', '.join(map(_label, algos))} on {_plural(len(envs), 'task')}, {len(seeds)} seeds, "
              f"{'/'.join(f'{b:,}' for b in budgets)} steps\n\n"
              f"Generated by `{st.command}` from the study's committed per-run logs "
              f"(`{_rel(st.runs)}/`) and its spec (`{_rel(spec)}`); do not edit it by hand. Arms of a task are "
              "compared only when every seed of both reached the spec's budget.")
    files: list[Path] = []
    summary: dict[str, Any] = {"rows": [], "improvement": [], "text": header + "\n\n", "pngs": []}
    if finished:
        summary = write_report(runs_dir, results, name=NAME, compare=pairs, header=header, reps=REPS, seed=SEED,
                               runs=finished, reference_lines=ref_lines)
        files += [summary["md"], summary["csv"], summary["improvement_csv"], *summary["pngs"]]
        files += write_mechanism_figures(finished, results, "mechanism")
    config = _config(finished or runs)
    comparisons: list[Comparison] = []
    for env in envs:
        made = [(x, y) for x, y, _ in COMPARE if (env, x) in done and (env, y) in done and env in tasks
                and _find(summary["improvement"], x=x, y=y, task=env) is not None]
        comparisons += [comparison_of(tasks[env], x, y, len(made), _episodes(config)) for x, y in made]
    dormancy = dormancy_of(finished)
    schedule = schedule_rows(runs)
    sections = _sections(arms, envs, tasks, summary, comparisons, dormancy, refs, config, schedule,
                         _ace_config(runs, config), bool(all_runs), st)
    text = summary["text"]
    assert text.startswith(header + "\n\n"), "write_report moved the header"
    text = header + "\n\n" + sections + text[len(header) + 2:]
    md = results / f"{NAME}.md"
    md.write_text(text)
    files.append(md)
    files += _write_csvs(results, arms, comparisons, dormancy, schedule)
    figures = [p for p in files if p.suffix == ".png"]
    return Built(sorted(set(files)), text, _readme_block(st, arms, envs, summary, comparisons, bool(all_runs)),
                 _page(st, figures), st)


def _config(runs: Sequence[RunLog]) -> dict[str, Any]:
    """The ``config.json`` of the first run (the settings every run of the study shares)."""
    for run in sorted(runs, key=lambda r: (r.env, r.algo, r.seed)):
        try:
            return dict(json.loads((run.path / "config.json").read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return {}


def _ace_config(runs: Sequence[RunLog], config: Mapping[str, Any]) -> Mapping[str, Any]:
    """The config of an ACE run (its reset settings apply), else ``config``."""
    ace = [r for r in runs if r.algo == "ace"]
    return _config(ace) or config


def _schedule_lines(schedule: Sequence[Mapping[str, Any]], arms: Sequence[Arm], config: Mapping[str, Any]) -> list[str]:
    lines = ["## Schedule, from the logs", ""]
    if not schedule:
        return lines + ["No run has logged anything yet.", ""]
    asked = ""
    if config:
        try:
            asked = (f" Asked for (the runs' `config.json`): {int(config['learning_starts']):,} random steps; a causal "
                     f"fit every {int(config['causal_interval']):,} environment steps on the "
                     f"{int(config['causal_sample_size']):,} most recent transitions; a soft reset every "
                     f"{int(config['reset_interval']):,} policy updates, none before update "
                     f"{int(config['reset_start']):,}.")
        except (KeyError, TypeError, ValueError):
            asked = ""
    running = {(a.env, a.algo) for a in arms if not a.done}
    lines += ["What the runs did, read from each run's `resets.csv` and `fits.csv` (the counters of `train.csv` where "
              "those are missing), not from the spec's comments; an arm still running shows what it did so far."
              + asked, "",
              "| task | arm | seeds | logged to step | soft resets | causal fits |", "|---|---|---:|---:|---|---|"]
    for r in schedule:
        to = (f"{r['last_step_max']:,}" if r["last_step_min"] == r["last_step_max"] else
              f"{r['last_step_min']:,}-{r['last_step_max']:,}")
        tag = " (running)" if (r["env"], r["algo"]) in running else ""
        lines.append(f"| {r['env']} | {_label(r['algo'])}{tag} | {r['seeds']} | {to} | {r['resets']} | {r['fits']} |")
    return lines + [""]


def _multiple_lines(comparisons: Sequence[Comparison]) -> list[str]:
    """The note on the number of comparisons: per comparison, and the Bonferroni view."""
    if not comparisons:
        return []
    per_task = {c.env: c.comparisons for c in comparisons}
    ks = sorted(set(per_task.values()))
    many = (f"{ks[0]} comparisons per task" if len(ks) == 1 else
            "; ".join(f"{k} on {e}" for e, k in per_task.items()))
    level = ", ".join(f"{ALPHA:.0%}/{k} = {ALPHA / k:.2%}" for k in ks)

    def mdes(c: Comparison) -> str:
        paired = c.paired.mde_bonferroni if c.paired is not None else math.nan
        return f"{_label(c.x)} vs {_label(c.y)} {_mde(c.mde_bonferroni, c)} unpaired / {_mde(paired, c)} paired"

    grown = "; ".join(f"{env}: " + ", ".join(mdes(c) for c in comparisons if c.env == env) for env in per_task)
    shown = []
    for c in comparisons:
        pd = c.paired.difference if c.paired is not None else None
        pd_b = c.paired.difference_bonferroni if c.paired is not None else None
        excl = c.p.low > 0.5 or c.p.high < 0.5 or (pd is not None and (pd.low > 0 or pd.high < 0))
        if not excl:
            continue
        holds = c.p_bonferroni.low > 0.5 or c.p_bonferroni.high < 0.5 or (
            pd_b is not None and (pd_b.low > 0 or pd_b.high < 0))
        shown.append(f"{c.env}, {_label(c.x)} vs {_label(c.y)}: " + (
            "it holds at the Bonferroni level" if holds else "it does not hold at the Bonferroni level"))
    verdict = ("No comparison's 95% interval (of P(X > Y), or of the paired difference) excludes 'no difference', so "
               "no verdict depends on the adjustment." if not shown else
               "Where a 95% interval excludes 'no difference': " + "; ".join(shown) + ".")
    total = len(comparisons)
    return [f"**Multiple comparisons.** {many} ({total} in all). Every interval and detectable effect above is per "
            f"comparison (95% intervals, two-sided {ALPHA:.0%} tests), not adjusted for the others. At the Bonferroni "
            f"level ({level} per test, intervals of {1 - ALPHA / ks[-1]:.1%}) the detectable effects become: {grown} "
            f"(`{NAME}_power.csv`: the `*_bonferroni` columns). {verdict}", ""]


def _sections(arms: Sequence[Arm], envs: Sequence[str], tasks: Mapping[str, TaskScores], summary: Mapping[str, Any],
              comparisons: Sequence[Comparison], dormancy: Sequence[Dormancy],
              refs: Mapping[str, tuple[float, int, int]], config: Mapping[str, Any],
              schedule: Sequence[Mapping[str, Any]], schedule_config: Mapping[str, Any], has_runs: bool,
              st: Study) -> str:
    """The report's own sections: status, schedule, the answer per task, mechanisms, what it says and does not."""
    lines = ["## Status", "", "| task | arm | status |", "|---|---|---|"]
    lines += [f"| {a.env} | {_label(a.algo)} | {a.status()} |" for a in arms]
    lines += ["", f"{sum(a.done for a in arms)} of {len(arms)} arms finished."
              + ("" if has_runs else f" No run logs are committed under `{_rel(st.runs)}/` yet."), ""]
    lines += _schedule_lines(schedule, arms, schedule_config)
    says: list[str] = []
    lines += ["## Does ACE beat SAC, and by how much could it without these seeds showing it?", ""]
    if comparisons:
        lines += ["The arms run the same seeds, and a seed fixes the initial networks, the random warm-up actions and the "
                  "environment resets: ACE and CausalSAC compute the same run until ACE's first reset, SAC and "
                  "CausalSAC while the causal weights are uniform. So each comparison is given unpaired (the arms as "
                  "independent samples) and paired by seed (the per-seed differences).", ""]
    episodes = _episodes(config)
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
            c = next((c for c in comparisons if (c.env, c.x, c.y) == (env, x, y)), None)
            if c is None or t is None:  # finished, but write_report left runs out (see its Notes)
                items.append(f"- {_label(x)} vs {_label(y)} ({why}): not compared; see the Notes below.")
                continue
            steps = [int(s) for s in t.steps]
            items.append(f"- {_label(x)} vs {_label(y)} ({why}): P({_label(x)} > {_label(y)}) of the final scores = "
                         f"{c.p.format(2)}. {_unpaired_sentence(c, t, episodes)} {_paired_sentence(c, steps)}")
            said = f"{env}, {_label(x)} vs {_label(y)}: {_verdict(c.p, x, y, f'final {KINDS[c.kind]}s')}"
            if math.isfinite(c.mde):
                what = "difference" if c.relative else "increase"
                paired = (f" ({_effect(c.paired.mde, c)} paired by seed)" if c.paired is not None
                          and math.isfinite(c.paired.mde) else "")
                said += (f"; these seeds would have seen a true {what} of {_effect(c.mde, c)} {_of(c)} or more with "
                         f"{POWER:.0%} probability{paired}, so a smaller one can be there unseen")
            said += f"; the observed difference is {_interval(c.difference, c)}"
            if c.paired is not None:
                said += f" (paired by seed: {_interval(c.paired.difference, c)})"
            says.append(said + ".")
        lines += items or ["- no pair of the spec's arms on this task."]
        if t is not None and env in refs:
            v, n, k = refs[env]
            lines += ["", f"Reference: uniformly random actions score {v:.{_digits(t.kind)}f} ({KINDS[t.kind]}, mean of "
                      f"the {n} warm-up episodes of {k} seeds, before any update; dotted line on the curves)"
                      + ("; the dashed line is a return of 0, about what a policy that does nothing scores on a "
                         "locomotion task." if t.kind == "return" else ".")]
        lines.append("")
    lines += _multiple_lines(comparisons)
    says[:0] = _baseline_learned(envs, tasks, refs)
    lines += ["## Mechanisms: gradient dormancy and causal weights", ""]
    if dormancy:
        lines += [f"The policy's gradient dormancy (the share of its neurons whose gradient is dormant at tau = "
                  f"{config.get('dormancy_tau', math.nan)}, Definition 3.2), averaged over training per seed, then the "
                  "IQM over seeds [95% CI]; the paper's claim is that the reset lowers it. Only ACE vs CausalSAC "
                  "isolates the reset (CausalSAC is ACE without it); ACE differs from SAC by the reset and the "
                  "causal entropy together. Figures: "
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
    lines += ["", "## What this does not say", ""] + [f"- {s}" for s in _not_says(arms, envs, config, comparisons)]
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


def _dormancy_pair(high: Dormancy, low: Dormancy) -> tuple[Interval, Interval | None]:
    """P(high's dormancy > low's) and, over the seeds both ran, the paired mean difference low - high."""
    iv = probability_of_improvement_interval(high.per_seed, low.per_seed, REPS, SEED)
    shared = sorted(set(high.seeds) & set(low.seeds))
    if len(shared) < 2:
        return iv, None
    a = low.per_seed[[low.seeds.index(s) for s in shared]]
    b = high.per_seed[[high.seeds.index(s) for s in shared]]
    return iv, paired_difference_interval(a, b, REPS, SEED)


def _compared(iv: Interval, low: str, high: str) -> str:
    """``ACE's was lower than SAC's (P(SAC's dormancy > ACE's) = ...)`` from the interval of
    P(high's dormancy > low's), or that no difference is shown."""
    p = f"P({high}'s dormancy > {low}'s) = {iv.format(2)}"
    if iv.low > 0.5:
        return f"{low}'s was lower than {high}'s ({p})"
    if iv.high < 0.5:
        return f"{low}'s was higher than {high}'s ({p})"
    return f"no difference between {low}'s and {high}'s is shown ({p} contains 0.5)"


def _dormancy_says(envs: Sequence[str], dormancy: Sequence[Dormancy]) -> list[str]:
    """Per task: the reset's effect on dormancy (ACE vs CausalSAC, the only pair that differs by
    the reset alone), ACE vs SAC and CausalSAC vs SAC as what they are, and ACE's resets."""
    says = []
    for env in envs:
        by = {d.algo: d for d in dormancy if d.env == env}
        ace = by.get("ace")
        if ace is None or len(by) < 2:
            continue
        means = ", ".join(f"{d.iqm.point:.4f} ({_label(d.algo)})" for d in (ace, *(d for a, d in by.items() if a != "ace")))
        parts = [f"IQM of the mean dormancy {means}"]
        causal = by.get("causal-sac")
        if causal is not None:
            iv, pd = _dormancy_pair(causal, ace)
            p = f"P(CausalSAC's dormancy > ACE's) = {iv.format(2)}"
            paired = f"; paired by seed, ACE's minus CausalSAC's {pd.format(4)}" if pd is not None else ""
            if iv.low > 0.5:
                verdict = f"the reset lowered it, as the paper claims ({p}{paired})"
            elif iv.high < 0.5:
                verdict = f"ACE's policy was more dormant than CausalSAC's, against the paper's claim ({p}{paired})"
            else:
                verdict = f"no effect of the reset on it is shown ({p} contains 0.5{paired})"
            parts.append(f"the reset's effect, ACE vs CausalSAC (they differ by the reset alone): {verdict}")
        else:
            parts.append("the reset's effect cannot be isolated: CausalSAC (ACE without the reset) is not in the "
                         "finished arms")
        sac = by.get("sac")
        if sac is not None:
            iv, _ = _dormancy_pair(sac, ace)
            parts.append(f"{_compared(iv, 'ACE', 'SAC')}, but ACE differs from SAC by the reset and the causal entropy "
                         "together, so this is not the reset's effect")
        if sac is not None and causal is not None:
            iv, _ = _dormancy_pair(sac, causal)
            parts.append(f"the causal entropy alone (CausalSAC vs SAC): {_compared(iv, 'CausalSAC', 'SAC')}")
        resets = (f"each of ACE's resets moved the weights a fraction eta = {ace.eta:.3f} (mean) toward a fresh "
                  f"initialisation (Eq. 4); {sum(e == 0 for e in ace.etas)} of its {len(ace.etas)} resets had eta 0 "
                  "(no dormant neuron) and left the weights as they were" if ace.etas else "ACE made no reset")
        says.append(f"{env}, dormancy: {'; '.join(parts)}; {resets}.")
    return says


def _not_says(arms: Sequence[Arm], envs: Sequence[str], config: Mapping[str, Any],
              comparisons: Sequence[Comparison]) -> list[str]:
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
    tests = {c.test for c in comparisons} | {c.paired.test for c in comparisons if c.paired is not None}
    how = []
    if "t" in tests or PAIRED_T in tests:
        how.append("for returns they assume a roughly normal spread over seeds (Student t, two-sample and on the "
                   "per-seed differences) and are an order of magnitude")
    if FISHER in tests or MCNEMAR in tests:
        how.append("for success rates of 0 or 1 per seed they are exact (Fisher's test unpaired, McNemar's paired, by "
                   "enumeration) and are increases over the baseline's observed rate")
    if RANK_SIM in tests:
        how.append("for fractional success rates they are simulated (a rank test on the per-seed fractions)")
    if not comparisons:
        return out
    out.append("P(X > Y) and the differences are about the final scores at the budget; the AUC columns below compare "
               "the whole learning curves. The detectable effects are those of the test named with each"
               + (": " + "; ".join(how) if how else "") + "; they are not the bootstrap's statistics, and every one is "
               "per comparison.")
    return out


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row[k]) for k in columns})
    return path


#: ``report_power.csv``'s columns. Effects (``mde*``, ``difference*``, ``paired_difference*``) are
#: relative to mean(Y) for returns and absolute for success rates; ``*_abs`` are in the score's
#: units (a return, a success rate); ``cv`` (pooled std / |mean(Y)|) and ``diff_cv`` (std of the
#: per-seed differences / |mean(Y)|) only for returns; ``pooled_std`` and ``diff_sd`` in the
#: score's units; ``only_x`` / ``only_y`` / ``both``: seeds that succeeded in one or both arms
#: (success 0/1 only); ``identical_until``: the last evaluation step up to which every pair's
#: evaluations were identical (-1: none).
POWER_COLUMNS = ("env", "x", "y", "score", "seeds_x", "seeds_y", "mean_x", "mean_y", "std_x", "std_y", "pooled_std",
                 "cv", "power", "alpha", "comparisons", "test", "mde", "mde_abs", "mde_bonferroni",
                 "mde_bonferroni_abs", "difference", "difference_low", "difference_high", "p", "p_low", "p_high",
                 "p_bonferroni_low", "p_bonferroni_high", "pairs", "pair_rho", "pair_rho_used", "diff_sd", "diff_cv",
                 "paired_test", "paired_mde", "paired_mde_abs", "paired_mde_bonferroni", "paired_mde_bonferroni_abs",
                 "mde_ratio", "paired_difference", "paired_low", "paired_high", "paired_bonferroni_low",
                 "paired_bonferroni_high", "only_x", "only_y", "both", "identical_until", "icc")


def _power_row(c: Comparison) -> dict[str, Any]:
    nan = math.nan
    p = c.paired
    row: dict[str, Any] = {
        "env": c.env, "x": c.x, "y": c.y, "score": c.kind, "seeds_x": c.n_x, "seeds_y": c.n_y, "mean_x": c.mean_x,
        "mean_y": c.mean_y, "std_x": c.std_x, "std_y": c.std_y, "pooled_std": c.pooled_std, "cv": c.cv,
        "power": c.power, "alpha": c.alpha, "comparisons": c.comparisons, "test": c.test, "mde": c.mde,
        "mde_abs": c.mde_abs, "mde_bonferroni": c.mde_bonferroni, "mde_bonferroni_abs": c.mde_bonferroni * c.scale,
        "difference": c.difference.point, "difference_low": c.difference.low, "difference_high": c.difference.high,
        "p": c.p.point, "p_low": c.p.low, "p_high": c.p.high, "p_bonferroni_low": c.p_bonferroni.low,
        "p_bonferroni_high": c.p_bonferroni.high, "icc": c.icc}
    row |= {"pairs": p.n if p else 0, "pair_rho": p.rho if p else nan, "pair_rho_used": p.rho_used if p else nan,
            "diff_sd": p.sd if p else nan, "diff_cv": p.sd / c.scale if p and c.relative and c.scale > 0 else nan,
            "paired_test": p.test if p else "", "paired_mde": p.mde if p else nan,
            "paired_mde_abs": p.mde * c.scale if p else nan, "paired_mde_bonferroni": p.mde_bonferroni if p else nan,
            "paired_mde_bonferroni_abs": p.mde_bonferroni * c.scale if p else nan, "mde_ratio": c.ratio,
            "paired_difference": p.difference.point if p else nan, "paired_low": p.difference.low if p else nan,
            "paired_high": p.difference.high if p else nan,
            "paired_bonferroni_low": p.difference_bonferroni.low if p else nan,
            "paired_bonferroni_high": p.difference_bonferroni.high if p else nan,
            "only_x": p.only_x if p and p.only_x >= 0 else "", "only_y": p.only_y if p and p.only_y >= 0 else "",
            "both": p.both if p and p.both >= 0 else "",
            "identical_until": p.identical_until if p and p.identical_until is not None else ""}
    return row


def _write_csvs(results: Path, arms: Sequence[Arm], comparisons: Sequence[Comparison], dormancy: Sequence[Dormancy],
                schedule: Sequence[Mapping[str, Any]]) -> list[Path]:
    status = [{"env": a.env, "algo": a.algo, "budget": a.budget, "seeds": len(a.seeds), "logged": len(a.last),
               "finished": len(a.finished), "first_step": min(a.last.values(), default=""),
               "last_step": max(a.last.values(), default=""), "status": a.status()} for a in arms]
    power = [_power_row(c) for c in comparisons]
    dorm = [{"env": d.env, "algo": d.algo, "seeds": len(d.per_seed), "dormancy_iqm": d.iqm.point,
             "dormancy_low": d.iqm.low, "dormancy_high": d.iqm.high, "resets_min": d.resets[0],
             "resets_max": d.resets[1], "eta_mean": d.eta, "resets_eta_0": sum(e == 0 for e in d.etas)}
            for d in dormancy]
    sched_cols = ["env", "algo", "seeds", "last_step_min", "last_step_max", "resets_min", "resets_max", "resets",
                  "fits_min", "fits_max", "fits"]
    return [_write_csv(results / f"{NAME}_status.csv", status, list(status[0]) if status else ["env"]),
            _write_csv(results / f"{NAME}_schedule.csv", schedule, sched_cols),
            _write_csv(results / f"{NAME}_power.csv", power, POWER_COLUMNS),
            _write_csv(results / f"{NAME}_dormancy.csv", dorm, list(dorm[0]) if dorm else ["env"])]


def _readme_cell(algo: str, arm: Arm, row: Mapping[str, Any] | None, kind: str) -> str:
    """One arm's final score in the README: its IQM [95% CI], and for a success rate its mean
    beside it (the IQM trims a quarter of the seeds at each end, and with them up to that many
    successes; the mean is the share of the seeds' successes); a running arm's status."""
    if not arm.done or row is None:
        return f"{_label(algo)} {arm.status()}"
    d = _digits(kind)
    iqm = Interval(row["final_iqm"], row["final_iqm_low"], row["final_iqm_high"]).format(d)
    return f"{_label(algo)} {iqm}" + (f" (mean {row['final_mean']:.{d}f})" if kind == "success" else "")


def _readme_block(st: Study, arms: Sequence[Arm], envs: Sequence[str], summary: Mapping[str, Any],
                  comparisons: Sequence[Comparison], has_runs: bool) -> str:
    """The README's generated text of ``st`` (between :attr:`Study.start` and :attr:`Study.end`):
    a status line while no arm has finished, else the finished arms' scores and comparisons."""
    n_done = sum(a.done for a in arms)
    algos = list(dict.fromkeys(a.algo for a in arms))
    seeds = arms[0].seeds if arms else ()
    budgets = "/".join(f"{b:,}" for b in sorted({a.budget for a in arms}))
    report = _rel(st.results / (NAME + ".md"))
    what = (f"{st.intro} (`{_rel(st.spec)}`: {', '.join(map(_label, algos))}, {len(seeds)} seeds, {budgets} steps on "
            f"{', '.join(envs)})")
    tail = (f"Report: [`{report}`]({report}), rebuilt from the committed logs by `{st.command}` (this paragraph too).")
    if n_done == 0:
        if not has_runs:
            state = f"has no committed run logs yet: 0 of its {len(arms)} arms finished"
        else:
            where = (lambda a: "") if len(envs) == 1 else (lambda a: f" on {a.env}")
            state = (f"is running, 0 of its {len(arms)} arms finished: " + "; ".join(
                f"{_label(a.algo)}{where(a)} {a.status()}" for a in arms))
        return "\n".join([st.start, f"{what} {state}; arms are compared only once they reach the full budget. {tail}",
                          st.end])
    state = "finished" if n_done == len(arms) else f"running: {n_done} of its {len(arms)} arms are finished"
    lines = [st.start,
             f"{what} is {state}; arms are compared only once they reach the full budget. The arms run the same "
             "seeds, so each comparison is given unpaired and paired by seed; intervals (95%) and detectable effects "
             f"(80% power) are per comparison, {len(COMPARE)} per task. {tail}", ""]
    for env in envs:
        by = {a.algo: a for a in arms if a.env == env}
        done = [a for a in by.values() if a.done]
        if not done:
            lines.append(f"- **{env}**: no arm finished; " + "; ".join(
                f"{_label(a.algo)} {a.status()}" for a in by.values()) + ".")
            continue
        rows = {r["algo"]: r for r in summary["rows"] if r["env"] == env}
        kind = next(iter(rows.values()))["score"]
        head = "IQM [95% CI] (mean)" if kind == "success" else "IQM [95% CI]"
        text = f"- **{env}**, final {KINDS[kind]} at {by[done[0].algo].budget:,} steps, {head}: " + "; ".join(
            _readme_cell(a, by[a], rows.get(a), kind) for a in by) + "."
        if any(c.env == env and c.test == FISHER for c in comparisons):
            text += (" Each seed's final success is 0 or 1: the detectable increases come from exact tests of those "
                     "outcomes (Fisher's unpaired, McNemar's paired).")
        for x, y, _ in COMPARE:
            if x not in by or y not in by:
                continue
            c = next((c for c in comparisons if (c.env, c.x, c.y) == (env, x, y)), None)
            if c is None:
                if (x, y) == ("ace", "sac"):
                    text += " P(ACE > SAC): not yet (" + ", ".join(
                        f"{_label(a)} {'running' if by[a].last else 'not started'}" for a in (x, y)
                        if not by[a].done) + ")."
                continue
            text += f" P({_label(x)} > {_label(y)}) = {c.p.format(2)}; observed {_interval(c.difference, c)}"
            if c.paired is not None:
                text += f" (paired by seed {_interval(c.paired.difference, c)})"
            paired = c.paired.mde if c.paired is not None else math.nan
            if math.isfinite(c.mde) or math.isfinite(paired):
                if c.relative:
                    text += (f"; detectable: {_mde(c.mde, c)} {_of(c)} unpaired, {_mde(paired, c)} paired")
                else:
                    text += (f"; detectable: an increase of {_mde(c.mde, c)} unpaired, {_mde(paired, c)} paired"
                             if c.test == FISHER else f"; detectable: an increase of {_mde(c.mde, c)} {_of(c)} unpaired")
            text += "."
        lines.append(text)
    lines.append(st.end)
    return "\n".join(lines)


def _page(st: Study, figures: Sequence[Path]) -> str:
    """The study's site page (``docs/evidence/<key>.md``): the report included, then its figures."""
    alt = {"report.png": "Final-score IQM curves per arm with each seed's curve, 95% bands and the reference lines",
           "report_profiles.png": "Performance profiles of the final scores per arm"}
    published = "../results/" + st.results.relative_to(ROOT / "benchmarks" / "results").as_posix()
    lines = [f'--8<-- "{_rel(st.results / (NAME + ".md"))}"', ""]
    for fig in sorted(figures, key=lambda p: (not p.name.startswith(NAME), p.name)):
        text = alt.get(fig.name, f"Mechanism figure: gradient dormancy per arm and ACE's causal weights over "
                                 f"training ({fig.stem.removeprefix('mechanism_')})")
        lines += [f"![{text}]({published}/{fig.name}){{ .plot }}", ""]
    check = st.command + " --check"
    lines += ["---", "", f"Generated by `{st.command}` (`{check}` verifies that the committed "
              f"report is what the committed logs give). Source: `{_rel(st.results / (NAME + '.md'))}`; per-run logs: "
              f"`{_rel(st.runs)}/`."]
    return "\n".join(lines) + "\n"


def replace_block(readme: str, block: str, study: Study | str = "long") -> str:
    """``readme`` with ``study``'s block (from :attr:`Study.start` to :attr:`Study.end`) replaced
    by ``block``; where the markers are missing and the study names :attr:`Study.after`, the
    block goes right after that marker (a blank line between)."""
    st = _study(study)
    start, end = readme.find(st.start), readme.find(st.end)
    if start >= 0 and end > start:
        return readme[:start] + block + readme[end + len(st.end):]
    after = readme.find(st.after) if st.after else -1
    if after < 0:
        raise ValueError(f"README.md has no {st.start} ... {st.end} block to write the evidence into"
                         + (f", nor {st.after} to put it after" if st.after else ""))
    at = after + len(st.after or "")
    return readme[:at] + "\n\n" + block + readme[at:]


def write_generated(built: Built, readme: Path = README, page: Path | None = None) -> None:
    """Write the README block and the site page of ``built``."""
    readme.write_text(replace_block(readme.read_text(), built.readme_block, built.study))
    (built.study.page if page is None else page).write_text(built.page)


def _diff(want: str, have: str, name: str) -> str:
    return "".join(difflib.unified_diff(have.splitlines(True), want.splitlines(True), f"committed/{name}",
                                        f"rebuilt/{name}"))


def compare(built: Built, results: Path | None = None, readme: Path = README, page: Path | None = None) -> list[str]:
    """One diff per generated file of ``built`` (its ``.md`` and ``.csv`` files, the README
    block, the site page) that differs from the committed one; none: they match."""
    st = built.study
    results = st.results if results is None else results
    page = st.page if page is None else page
    diffs = []
    for path in built.files:
        if path.suffix not in (".md", ".csv"):
            continue
        committed = results / path.name
        have = committed.read_text() if committed.is_file() else ""
        if have != path.read_text():
            diffs.append(_diff(path.read_text(), have, path.name) or f"{committed}: missing")
    current = readme.read_text()
    start, end = current.find(st.start), current.find(st.end)
    have = current[start:end + len(st.end)] if 0 <= start < end else ""
    if have != built.readme_block:
        diffs.append(_diff(built.readme_block, have, readme.name))
    have = page.read_text() if page.is_file() else ""
    if have != built.page:
        diffs.append(_diff(built.page, have, _rel(page)))
    return diffs


def check(results: Path | None = None, runs_dir: Path | None = None, spec: Path | None = None, readme: Path = README,
          page: Path | None = None, study: Study | str = "long") -> list[str]:
    """Rebuild from ``runs_dir`` into a temporary folder and :func:`compare` with the committed files."""
    with tempfile.TemporaryDirectory() as tmp:
        return compare(build(Path(tmp), runs_dir, spec, study), results, readme, page)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/evidence_report.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Arms are compared only where every seed reached the spec's budget; "
                                       f"intervals: {REPS} bootstrap replications, seed {SEED}. Studies: "
                                       + "; ".join(f"{k}: {_rel(s.spec)} -> {_rel(s.results)}/"
                                                   for k, s in STUDIES.items()) + ".")
    p.add_argument("--check", action="store_true", help="rebuild in a temporary folder and exit 1 with a diff if "
                                                        "the committed report, README block or site page differ")
    p.add_argument("--study", choices=[*STUDIES, "all"], default="long",
                   help="which study (default long; all: each in turn)")
    p.add_argument("--runs", type=Path, default=None, help="the per-run logs (default: the study's runs/)")
    p.add_argument("--results", type=Path, default=None, help="the report's folder (default: the study's)")
    p.add_argument("--spec", type=Path, default=None, help="the study spec (default: the study's)")
    args = p.parse_args(argv)
    studies = list(STUDIES.values()) if args.study == "all" else [STUDIES[args.study]]
    if len(studies) > 1 and (args.runs or args.results or args.spec):
        p.error("--runs, --results and --spec name one study's files: give --study too")
    failed = 0
    for st in studies:
        if args.check:
            diffs = check(args.results, args.runs, args.spec, study=st)
            for d in diffs:
                sys.stdout.write(d if d.endswith("\n") else d + "\n")
            print(f"{st.key}: {len(diffs)} generated file(s) differ from the committed ones" if diffs else
                  f"{st.key}: the committed report, README block and site page are what the committed logs give",
                  file=sys.stderr)
            failed += bool(diffs)
            continue
        results = st.results if args.results is None else args.results
        built = build(results, args.runs, args.spec, st)
        if results.resolve() == st.results.resolve():
            write_generated(built)
        else:
            print(f"the README block and {_rel(st.page)} are written only with the default --results", file=sys.stderr)
        for path in built.files:
            print(_rel(path) if path.resolve().is_relative_to(ROOT) else path, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
