"""The evidence studies' reports (benchmarks/evidence_report.py) are what their committed logs give.

The report, its CSVs, the README's Evidence block and the site page are rebuilt here from the
committed per-run logs and compared with the committed files; a changed log or a hand edit
of the report is caught; the numbers are checked against the logs read directly (IQM as
``scipy.stats.trim_mean``, the power statement as ``power.minimum_detectable_effect`` and,
paired by seed, on the per-seed differences; success rates by the exact tests of
``power.proportion_mde``; the schedule from ``resets.csv`` / ``fits.csv``), and an arm whose
seeds have not all reached the budget is reported as running, not compared. The second study
(200k) is rebuilt from its committed logs (none yet: its status) and from a partial study
made here of the long study's logs.
"""

from __future__ import annotations

import csv
import importlib.util
import math
import shutil
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import scipy.stats

from integrations.analysis.power import minimum_detectable_effect, paired_minimum_detectable_effect, proportion_mde

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # each rebuild draws the figures: a few seconds on a loaded 2-core machine


def _module() -> ModuleType:
    if "evidence_report" not in sys.modules:
        spec = importlib.util.spec_from_file_location("evidence_report", ROOT / "benchmarks" / "evidence_report.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["evidence_report"] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules["evidence_report"]


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The report rebuilt from the committed logs (once for this file)."""
    return _module().build(tmp_path_factory.mktemp("rebuilt"))


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_rows(path: Path, rows: list[dict[str, str]]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _final(env_slug: str, algo: str, budget: int, column: str = "return_mean") -> np.ndarray[Any, Any]:
    """Each seed's evaluation ``column`` at step ``budget``, read from the committed eval.csv files."""
    runs = _module().RUNS / env_slug / algo
    values = []
    for folder in sorted(runs.glob("seed_*")):
        row = next(r for r in _rows(folder / "eval.csv") if int(float(r["step"])) == budget)
        values.append(float(row[column]))
    return np.array(values)


def _copy_runs(tmp_path: Path) -> Path:
    runs = tmp_path / "runs"
    shutil.copytree(_module().RUNS, runs)
    return runs


def test_the_committed_report_is_what_the_committed_logs_give(rebuilt: Any) -> None:
    m = _module()
    assert m.compare(rebuilt) == []
    names = {p.name for p in rebuilt.files}
    assert {"report.md", "report.csv", "report_improvement.csv", "report_status.csv", "report_power.csv",
            "report_dormancy.csv", "report_schedule.csv"} <= names
    assert rebuilt.readme_block in m.README.read_text()  # the README's block is the generated one
    assert m.PAGE.read_text() == rebuilt.page
    for png in (p for p in rebuilt.files if p.suffix == ".png"):  # the page shows every figure
        assert f"../results/evidence/long/{png.name}" in rebuilt.page
        assert (m.RESULTS / png.name).is_file()


def test_an_edited_report_or_log_is_caught(rebuilt: Any, tmp_path: Path) -> None:
    m = _module()
    committed = tmp_path / "committed"
    committed.mkdir()
    for path in rebuilt.files:
        shutil.copy(m.RESULTS / path.name, committed / path.name)
    text = (committed / "report.md").read_text()
    (committed / "report.md").write_text(text.replace("of 6 arms finished", "of 6 arms done", 1))
    diffs = m.compare(rebuilt, committed)
    assert len(diffs) == 1 and "committed/report.md" in diffs[0] and "arms done" in diffs[0]
    # a finished run's final evaluation changed: the rebuilt report differs, through the data
    runs = _copy_runs(tmp_path)
    status = {(r["env"], r["algo"]): r for r in _rows(m.RESULTS / "report_status.csv")}
    env, algo = next(k for k, r in status.items() if r["status"].startswith("finished"))
    budget = int(status[(env, algo)]["budget"])
    eval_csv = runs / env.replace("/", "-") / algo / "seed_0" / "eval.csv"
    rows = _rows(eval_csv)
    for row in rows:
        if int(float(row["step"])) == budget:
            row["return_mean"] = str(float(row["return_mean"]) + 100.0)
    _write_rows(eval_csv, rows)
    out = tmp_path / "mutated"
    changed = m.build(out, runs)
    assert any("report.md" in d for d in m.compare(changed))
    before = next(r for r in _rows(m.RESULTS / "report.csv") if (r["env"], r["algo"]) == (env, algo))
    after = next(r for r in _rows(out / "report.csv") if (r["env"], r["algo"]) == (env, algo))
    if before["score"] == "return":
        n = int(before["seeds"])
        assert float(after["final_return_mean"]) == pytest.approx(float(before["final_return_mean"]) + 100.0 / n)


def test_the_numbers_are_the_logs(rebuilt: Any) -> None:
    m = _module()
    status = {(r["env"], r["algo"]): r for r in _rows(m.RESULTS / "report_status.csv")}
    report = {(r["env"], r["algo"]): r for r in _rows(m.RESULTS / "report.csv") if r["env"] != "aggregate"}
    for (env, algo), s in status.items():
        folder = m.RUNS / env.replace("/", "-") / algo
        budget = int(s["budget"])
        lasts = [max(int(float(r["step"])) for r in _rows(f / "eval.csv")) for f in sorted(folder.glob("seed_*"))]
        assert int(s["logged"]) == len(lasts) and int(s["finished"]) == sum(x >= budget for x in lasts)
        assert (env, algo) in report if s["finished"] == s["seeds"] else (env, algo) not in report
    assert report, "no finished arm: nothing to check"
    for (env, algo), row in report.items():
        budget = int(status[(env, algo)]["budget"])
        assert int(row["final_step"]) == budget and int(row["seeds"]) == int(status[(env, algo)]["seeds"])
        column = "success_rate" if row["score"] == "success" else "return_mean"
        final = _final(env.replace("/", "-"), algo, budget, column)
        assert float(row["final_iqm"]) == pytest.approx(scipy.stats.trim_mean(final, 0.25), rel=1e-12)
    powers = _rows(m.RESULTS / "report_power.csv")
    done = {k for k, s in status.items() if s["finished"] == s["seeds"]}
    expected = {(e, x, y) for e in {k[0] for k in status} for x, y, _ in m.COMPARE if (e, x) in done and (e, y) in done}
    assert {(p["env"], p["x"], p["y"]) for p in powers} == expected
    text = (m.RESULTS / "report.md").read_text()
    for p in powers:
        budget = int(status[(p["env"], p["x"])]["budget"])
        success = p["score"] == "success"
        column = "success_rate" if success else "return_mean"
        fx, fy = (_final(p["env"].replace("/", "-"), a, budget, column) for a in (p["x"], p["y"]))
        n = min(len(fx), len(fy))
        pooled = math.sqrt((np.var(fx, ddof=1) + np.var(fy, ddof=1)) / 2)
        assert float(p["pooled_std"]) == pytest.approx(pooled, rel=1e-9)
        d = fx - fy  # seed k of both arms: the same seed (the folders seed_0 ... in order)
        assert float(p["diff_sd"]) == pytest.approx(np.std(d, ddof=1), rel=1e-9) and int(p["pairs"]) == n
        if not success:
            cv = pooled / abs(fy.mean())
            assert p["test"] == "t" and float(p["cv"]) == pytest.approx(cv, rel=1e-9)
            mde = minimum_detectable_effect(n, cv, power=0.8, alpha=0.05)
            paired = paired_minimum_detectable_effect(n, np.std(d, ddof=1) / abs(fy.mean()))
            assert float(p["mde_abs"]) == pytest.approx(mde * abs(fy.mean()), rel=1e-9)
            assert float(p["pair_rho"]) == pytest.approx(scipy.stats.pearsonr(fx, fy).statistic, rel=1e-9)
            diff = fx.mean() / fy.mean() - 1
            assert f"power a difference of the mean final raw return of {mde:.0%}" in text
            assert f"a paired t test detects {paired:.0%} of" in text and f"a difference of {diff:+.0%} [" in text
        else:
            # 0/1 per seed (a deterministic evaluation of a fixed goal): Fisher's exact test, not a t test,
            # in units of a success rate (mde_abs = mde); no CV
            assert set(np.concatenate([fx, fy])) <= {0.0, 1.0} and p["test"] == "Fisher exact" and p["cv"] == ""
            mde = proportion_mde(len(fx), fy.mean(), n_y=len(fy))
            rho = scipy.stats.pearsonr(fx, fy).statistic if fx.std() > 0 and fy.std() > 0 else 0.0
            paired = proportion_mde(n, fy.mean(), paired=True, rho=max(rho, 0.0))
            assert float(p["mde_abs"]) == pytest.approx(mde, rel=1e-9)
            assert (int(p["only_x"]), int(p["only_y"]), int(p["both"])) == (
                int(((fx == 1) & (fy == 0)).sum()), int(((fx == 0) & (fy == 1)).sum()), int(((fx == 1) & (fy == 1)).sum()))
            diff = fx.mean() - fy.mean()
            assert f"it detects with 80% power an increase of {mde:.2f} over" in text
        assert float(p["mde"]) == pytest.approx(mde, rel=1e-9)
        assert float(p["paired_mde"]) == pytest.approx(paired, rel=1e-9)
        assert float(p["mde_ratio"]) == pytest.approx(paired / mde, rel=1e-9)
        assert float(p["mde_bonferroni"]) > float(p["mde"]) and int(p["comparisons"]) == 3
        assert float(p["difference"]) == pytest.approx(diff, rel=1e-9, abs=1e-12)
        assert float(p["paired_difference"]) == pytest.approx(diff, rel=1e-9, abs=1e-12)
        assert float(p["difference_low"]) <= float(p["difference"]) <= float(p["difference_high"])
        assert float(p["paired_low"]) <= float(p["paired_difference"]) <= float(p["paired_high"])
    assert "**Multiple comparisons.** 3 comparisons per task (6 in all)" in text


def test_the_schedule_is_read_from_the_logs(rebuilt: Any) -> None:
    """Resets per run and when, fits per run and their first and last step, from each run's
    resets.csv / fits.csv (the spec's comment is not a source)."""
    m = _module()
    rows = {(r["env"], r["algo"]): r for r in _rows(m.RESULTS / "report_schedule.csv")}
    for (env, algo), row in rows.items():
        folders = sorted((m.RUNS / env.replace("/", "-") / algo).glob("seed_*"))
        resets = [_rows(f / "resets.csv") if (f / "resets.csv").is_file() else [] for f in folders]
        fits = [[int(float(r["step"])) for r in _rows(f / "fits.csv")] if (f / "fits.csv").is_file() else []
                for f in folders]
        assert (int(row["resets_min"]), int(row["resets_max"])) == (min(map(len, resets)), max(map(len, resets)))
        assert (int(row["fits_min"]), int(row["fits_max"])) == (min(map(len, fits)), max(map(len, fits)))
        if algo == "ace":
            updates = sorted({int(float(r["update"])) for rs in resets for r in rs})
            assert len(updates) == len(resets[0])  # the same updates in every seed
            assert ", ".join(f"{u:,}" for u in updates[:-1]) + f" and {updates[-1]:,}" in row["resets"]
        if fits[0]:
            assert f"at environment steps {min(f[0] for f in fits):,} to {max(f[-1] for f in fits):,}" in row["fits"]
        assert f"| {env} | {m.LABELS[algo]} | {len(folders)} | " in rebuilt.text
    assert rows[("HalfCheetah-v5", "ace")]["resets"].startswith("4 per run, at updates 20,000, 40,000, 60,000 and 80,000")
    assert rows[("HalfCheetah-v5", "ace")]["fits"].startswith("96 per run")


def test_success_means_beside_iqms_and_the_reset_isolated(rebuilt: Any) -> None:
    """The README gives a success task's mean beside its IQM (the IQM trims a quarter of the
    seeds at each end, here every success); the reset's effect on dormancy is ACE vs
    CausalSAC only (ACE vs SAC differs by the entropy too)."""
    m = _module()
    line = next(x for x in rebuilt.readme_block.splitlines() if x.startswith("- **metaworld/hammer**"))
    for algo in ("ace", "causal-sac", "sac"):
        final = _final("metaworld-hammer", algo, 100_000, "success_rate")
        iqm = scipy.stats.trim_mean(final, 0.25)
        assert f"{m.LABELS[algo]} {iqm:.2f} [" in line and f"(mean {final.mean():.2f})" in line
    cheetah = next(x for x in rebuilt.readme_block.splitlines() if x.startswith("- **HalfCheetah-v5**"))
    assert "(mean " not in cheetah
    says = rebuilt.text.split("## What this says")[1].split("## What this does not say")[0]
    assert "against SAC, as the paper claims" not in says
    for env in ("HalfCheetah-v5", "metaworld/hammer"):
        item = next(x for x in says.splitlines() if x.startswith(f"- {env}, dormancy:"))
        assert "the reset's effect, ACE vs CausalSAC (they differ by the reset alone):" in item
        assert "ACE differs from SAC by the reset and the causal entropy together, so this is not the reset's effect" \
            in item


def test_the_random_reference_is_the_warm_up_episodes(rebuilt: Any) -> None:
    m = _module()
    for env in {r["env"] for r in _rows(m.RESULTS / "report.csv") if r["env"] != "aggregate"}:
        folder = m.RUNS / env.replace("/", "-")
        algo = sorted(p.name for p in folder.iterdir())[0]
        values = [float(r["return"]) for f in sorted((folder / algo).glob("seed_*"))
                  for r in _rows(f / "episodes.csv") if float(r["step"]) <= 5000]
        if next(r for r in _rows(m.RESULTS / "report.csv") if r["env"] == env)["score"] == "return":
            assert f"uniformly random actions score {np.mean(values):.1f} (raw return, mean of the {len(values)} " \
                   in rebuilt.text


def test_whether_sac_learned_is_read_from_its_logs(rebuilt: Any) -> None:
    """The study's premise per task: on a success task, the seeds of SAC with a nonzero final
    success rate, counted here from eval.csv; on a return task, the IQM interval's low end
    against the random reference (the report's own table)."""
    hammer = _final("metaworld-hammer", "sac", 100_000, "success_rate")
    k = int((hammer > 0).sum())
    assert f"metaworld/hammer, did SAC learn it within the budget? {k} of {len(hammer)} seeds end with a nonzero " \
           f"success rate (mean {hammer.mean():.2f})" in rebuilt.text
    row = next(r for r in _rows(_module().RESULTS / "report.csv") if (r["env"], r["algo"]) == ("HalfCheetah-v5", "sac"))
    assert f"Its final IQM's 95% interval starts at {float(row['final_iqm_low']):.1f}, above the random policy's" \
           in rebuilt.text


def test_an_arm_short_of_the_budget_is_running_not_compared(tmp_path: Path) -> None:
    m = _module()
    runs = _copy_runs(tmp_path)
    eval_csv = runs / "HalfCheetah-v5" / "ace" / "seed_3" / "eval.csv"
    _write_rows(eval_csv, [r for r in _rows(eval_csv) if int(float(r["step"])) <= 50_000])
    out = tmp_path / "report"
    built = m.build(out, runs)
    status = {(r["env"], r["algo"]): r for r in _rows(out / "report_status.csv")}
    assert status[("HalfCheetah-v5", "ace")]["status"] == (
        "running: 10 of 10 seeds at 50,000-100,000 steps (budget 100,000, 9 of them at the budget)")
    assert "| HalfCheetah-v5 | ACE | running: 10 of 10 seeds at 50,000-100,000 steps" in built.text
    assert "- ACE vs CausalSAC (the reset's part: CausalSAC is ACE without the reset): not compared yet; ACE running" \
        in built.text
    assert not any("ace" in (r["x"], r["y"]) and r["env"] == "HalfCheetah-v5" for r in _rows(out / "report_power.csv"))
    assert not any((r["env"], r["algo"]) == ("HalfCheetah-v5", "ace") for r in _rows(out / "report.csv"))
    assert "ACE running: 10 of 10 seeds at 50,000-100,000 steps" in built.readme_block
    cheetah = next(line for line in built.readme_block.splitlines() if line.startswith("- **HalfCheetah-v5**"))
    assert "P(ACE > CausalSAC) =" not in cheetah and "P(ACE > SAC) =" not in cheetah  # the truncated arm's task only


def test_help_and_a_readme_without_the_block(capsys: pytest.CaptureFixture[str]) -> None:
    m = _module()
    with pytest.raises(SystemExit) as exit_:
        m.main(["--help"])
    assert exit_.value.code == 0 and "--check" in capsys.readouterr().out
    with pytest.raises(ValueError, match="evidence:start"):
        m.replace_block("# no block\n", "x")
    assert m.replace_block(f"a\n{m.START}\nold\n{m.END}\nb\n", "new") == "a\nnew\nb\n"


def _partial_200k(tmp_path: Path) -> tuple[Path, Path]:
    """A 200k-like study made of the long study's HalfCheetah logs: the 200k spec with a budget
    of 100,000 steps and seeds 0-9; ACE and SAC finished, CausalSAC stopped at 50,000 steps."""
    m = _module()
    text = m.STUDIES["200k"].spec.read_text()
    lines = [("total_steps = 100_000" if x.startswith("total_steps") else
              "seeds = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]" if x.startswith("seeds") else x) for x in text.splitlines()]
    spec = tmp_path / "spec.toml"
    spec.write_text("\n".join(lines) + "\n")
    runs = tmp_path / "runs"
    for algo in ("ace", "sac", "causal-sac"):
        shutil.copytree(m.RUNS / "HalfCheetah-v5" / algo, runs / "HalfCheetah-v5" / algo)
    for folder in (runs / "HalfCheetah-v5" / "causal-sac").glob("seed_*"):
        for name in ("eval.csv", "train.csv", "fits.csv"):
            _write_rows(folder / name, [r for r in _rows(folder / name) if int(float(r["step"])) <= 50_000])
    return spec, runs


def test_the_200k_study_is_what_its_committed_logs_give(tmp_path: Path) -> None:
    m = _module()
    st = m.STUDIES["200k"]
    built = m.build(tmp_path / "200k", study="200k")
    assert m.compare(built) == []
    assert built.readme_block in m.README.read_text() and st.page.read_text() == built.page
    status = _rows(tmp_path / "200k" / "report_status.csv")
    if not any(r["status"].startswith("finished") for r in status):  # nothing finished: its status line only
        assert built.readme_block.count("\n") == 2
        assert all(f"{m.LABELS[r['algo']]} {r['status']}" in built.readme_block for r in status)
    # with no logs at all (before the first sync) it says so
    empty = m.build(tmp_path / "empty", tmp_path / "no-runs", study="200k")
    assert "has no committed run logs yet: 0 of its 3 arms finished" in empty.readme_block
    assert "No run logs are committed under `benchmarks/results/evidence/200k/runs/` yet." in empty.text
    # the long study's block comes first and is left as it is
    readme = m.README.read_text()
    assert readme.index(m.END) < readme.index(st.start)


def test_a_second_study_reports_its_finished_arms_only(tmp_path: Path) -> None:
    m = _module()
    spec, runs = _partial_200k(tmp_path)
    out = tmp_path / "report"
    built = m.build(out, runs, spec, study="200k")
    status = {r["algo"]: r["status"] for r in _rows(out / "report_status.csv")}
    assert status == {"ace": "finished: 10 seeds at 100,000 steps", "sac": "finished: 10 seeds at 100,000 steps",
                      "causal-sac": "running: 10 of 10 seeds at 50,000 steps (budget 100,000)"}
    assert [(r["x"], r["y"]) for r in _rows(out / "report_power.csv")] == [("ace", "sac")]
    long_power = next(r for r in _rows(m.RESULTS / "report_power.csv") if (r["env"], r["x"], r["y"]) ==
                      ("HalfCheetah-v5", "ace", "sac"))
    power = _rows(out / "report_power.csv")[0]
    assert power["comparisons"] == "1" and power["paired_mde"] == long_power["paired_mde"]  # one comparison made
    assert float(power["mde_bonferroni"]) == pytest.approx(float(power["mde"]))
    assert ("| HalfCheetah-v5 | CausalSAC (running) | 10 | 50,000 | none | 46 per run, at environment steps 5,000 to "
            "50,000 (every 1,000) |") in built.text  # what it did so far
    assert "Generated by `python benchmarks/evidence_report.py --study 200k`" in built.text
    block = built.readme_block
    assert block.startswith(m.STUDIES["200k"].start) and block.endswith(m.STUDIES["200k"].end)
    assert "P(ACE > SAC) = " in block and "P(CausalSAC > SAC)" not in block and "CausalSAC running" in block
    assert "../results/evidence/200k/report.png" in built.page
    # a README with only the long study's block gets the second one right after it
    readme = f"# x\n{m.START}\nlong\n{m.END}\n\n## next\n"
    once = m.replace_block(readme, block, "200k")
    assert once == f"# x\n{m.START}\nlong\n{m.END}\n\n{block}\n\n## next\n"
    assert m.replace_block(once, block, "200k") == once
    with pytest.raises(ValueError, match="evidence-200k:start"):
        m.replace_block("# no block\n", block, "200k")
