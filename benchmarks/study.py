"""A small study: algorithms x environments x seeds, then a results table and a plot.

Every run is one ``integrations/sac_ace.py`` process (so a crash stays in its run, and
``--jobs`` runs several at once), with its logs, checkpoints and plots in
``<out>/<env>/<algo>/seed_<seed>/``. The study is resume-friendly: a run that finished
with the same command line is skipped (marker ``study_done.json``), and any other run is
started with the agent's ``--resume``, so a killed study continues from each run's last
checkpoint (``--checkpoint-every`` sets how much a kill can lose).

Aggregation reads each run's ``eval.csv`` (evaluation every ``--eval-every`` steps and at
the end) and reports, per environment and algorithm, over seeds (mean, std, n):

* final: the last evaluation's mean return (and success rate where the environment
  reports success);
* AUC: the area under the evaluation curve divided by its step span, i.e. the
  time-averaged evaluation return (or success rate) over training.

Outputs: ``study.md`` and ``study.csv`` (the table) and ``study.png`` (mean curves with a
band of one standard deviation over seeds) in ``--results`` (default: ``--out``).

Usage::

    python benchmarks/study.py --algos ace sac --envs HalfCheetah-v5 metaworld/reach --seeds 0 1 2 \\
        --total-steps 20000 --eval-every 2000 --out benchmarks/_runs/study --jobs 2 \\
        --hidden 256 --batch-size 256 --learning-starts 2000

Options this script does not know (``--hidden``, ``--batch-size``, ``--causal-interval``,
...) are passed to every run unchanged; see ``python integrations/sac_ace.py --help``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: ``--algo`` -> (agent script, module, config class): every online reference agent.
AGENTS: dict[str, tuple[str, str, str]] = {
    **{a: ("sac_ace.py", "integrations.sac_ace", "SACConfig") for a in ("ace", "causal-sac", "sac-reset", "sac")},
    **{a: ("redq_ace.py", "integrations.redq_ace", "REDQConfig") for a in ("redq", "ace-redq")},
    **{a: ("bac_ace.py", "integrations.bac_ace", "BACConfig") for a in ("bac", "ace-bac")},
    **{a: ("drm_ace.py", "integrations.drm_ace", "DrMConfig") for a in ("drm", "ace-drm")},
}
AGENT = ROOT / "integrations" / "sac_ace.py"  # the default agent (kept for callers of this module)


def agent_script(algo: str) -> Path:
    """The agent script that trains ``algo``."""
    try:
        return ROOT / "integrations" / AGENTS[algo][0]
    except KeyError:
        raise SystemExit(f"unknown --algos entry {algo!r}; choose from {sorted(AGENTS)}") from None
DONE = "study_done.json"
#: Flags the study sets for every run itself; passing them through would be ambiguous.
OWNED_FLAGS = ("--env", "--algo", "--seed", "--total-steps", "--eval-every", "--out", "--resume", "--progress")


@dataclass(frozen=True)
class Run:
    """One training run of the study."""

    env: str
    algo: str
    seed: int
    out: Path
    argv: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.algo} {self.env} seed {self.seed}"

    def finished(self) -> bool:
        """Done before with exactly this command line."""
        marker = self.out / DONE
        if not marker.is_file():
            return False
        try:
            return tuple(json.loads(marker.read_text()).get("argv", ())) == self.argv
        except (OSError, json.JSONDecodeError):
            return False


def env_slug(env: str) -> str:
    """A folder name for an environment name (``metaworld/reach`` -> ``metaworld-reach``)."""
    return env.replace("/", "-")


def plan_runs(args: argparse.Namespace, passthrough: Sequence[str]) -> list[Run]:
    """All runs, ordered seed-major so that the algorithms of one (env, seed) run close
    together in time (under parallel jobs they share the machine's load)."""
    runs = []
    for seed in args.seeds:
        for env in args.envs:
            for algo in args.algos:
                out = args.out / env_slug(env) / algo / f"seed_{seed}"
                argv = (
                    "--env", env, "--algo", algo, "--seed", str(seed), "--total-steps", str(args.total_steps),
                    "--eval-every", str(args.eval_every), "--out", str(out), "--no-progress", *passthrough,
                )
                runs.append(Run(env, algo, seed, out, argv))
    return runs


def check_passthrough(passthrough: Sequence[str], algos: Sequence[str] = ("ace",)) -> None:
    """Fail fast on a misspelt or study-owned agent option (before hours of runs): the
    options must parse for the agent of every algorithm in the study."""
    for flag_ in passthrough:
        name = flag_.split("=", 1)[0]
        if name in OWNED_FLAGS or name == "--no-progress":
            raise SystemExit(f"{name} is set by the study itself; use the study's own option")
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import importlib

    from integrations.common.config import build_parser

    for _script, module, config in dict.fromkeys(AGENTS[a] for a in algos if a in AGENTS):
        cfg_cls = getattr(importlib.import_module(module), config)
        build_parser(cfg_cls).parse_args(list(passthrough))  # exits with argparse's message on error


def execute(run: Run, threads: int) -> tuple[Run, int, float]:
    """Run one training process (resuming from its checkpoint if any); returns its exit code."""
    run.out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, str(agent_script(run.algo)), *run.argv, "--resume"]
    t0 = time.perf_counter()
    with open(run.out / "study_stdout.log", "a") as log:
        log.write(f"\n$ {shlex.join(cmd)}\n")
        log.flush()
        rc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    seconds = time.perf_counter() - t0
    if rc == 0:
        (run.out / DONE).write_text(json.dumps({"argv": list(run.argv), "seconds": seconds}, indent=2))
    return run, rc, seconds


def run_all(runs: Sequence[Run], jobs: int, threads: int) -> list[Run]:
    """Run the unfinished runs, ``jobs`` at a time; returns the failed ones."""
    todo = [r for r in runs if not r.finished()]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run, {jobs} at a time", flush=True)
    failed: list[Run] = []
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(execute, r, threads) for r in todo]
        for done, fut in enumerate(as_completed(futures), 1):
            run, rc, seconds = fut.result()
            status = "ok" if rc == 0 else f"FAILED (exit {rc}, see {run.out / 'study_stdout.log'})"
            print(f"[{done}/{len(todo)}] {run.name}: {status} in {seconds / 60:.1f} min "
                  f"(study {(time.perf_counter() - t0) / 60:.1f} min)", flush=True)
            if rc != 0:
                failed.append(run)
    return failed


# ----------------------------------------------------------------------------- aggregation


def read_eval(path: Path) -> dict[str, np.ndarray]:
    """Columns of an ``eval.csv`` as float arrays (empty dict if missing)."""
    if not path.is_file():
        return {}
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r.get(k) not in ("", None) else math.nan for r in rows]) for k in rows[0]}


def time_average(steps: np.ndarray, values: np.ndarray) -> float:
    """Area under the curve divided by its step span (the value itself for one point)."""
    if len(steps) == 0:
        return math.nan
    if len(steps) == 1:
        return float(values[0])
    return float(np.trapezoid(values, steps) / (steps[-1] - steps[0]))


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1; 0 for one value), NaNs dropped."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


@dataclass
class Curves:
    """Evaluation curves of one (env, algo) over seeds, on the common steps."""

    steps: np.ndarray
    returns: np.ndarray  # (seeds, steps)
    success: np.ndarray | None  # (seeds, steps), None when the env reports no success
    seeds: list[int]


def collect(runs: Sequence[Run]) -> dict[tuple[str, str], Curves]:
    """Curves per (env, algo), truncated to the steps that every seed reached."""
    grouped: dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]] = {}
    for run in runs:
        ev = read_eval(run.out / "eval.csv")
        if ev and len(ev.get("step", [])):
            grouped.setdefault((run.env, run.algo), []).append((run.seed, ev))
    curves: dict[tuple[str, str], Curves] = {}
    for key, items in grouped.items():
        common = sorted(set.intersection(*(set(ev["step"].tolist()) for _, ev in items)))
        if not common:
            continue
        steps = np.asarray(common)

        def on_common(ev: dict[str, np.ndarray], col: str, common: list[int] = common) -> np.ndarray:
            index = {s: i for i, s in enumerate(ev["step"].tolist())}
            return np.array([ev[col][index[s]] for s in common]) if col in ev else np.full(len(common), math.nan)

        returns = np.stack([on_common(ev, "return_mean") for _, ev in items])
        success = np.stack([on_common(ev, "success_rate") for _, ev in items])
        curves[key] = Curves(steps, returns, success if np.isfinite(success).any() else None, [s for s, _ in items])
    return curves


def summarise(curves: dict[tuple[str, str], Curves]) -> list[dict[str, Any]]:
    """One table row per (env, algo)."""
    rows = []
    for (env, algo), c in curves.items():
        row: dict[str, Any] = {"env": env, "algo": algo, "seeds": len(c.seeds), "final_step": int(c.steps[-1])}
        metrics = [("return", c.returns)] + ([("success", c.success)] if c.success is not None else [])
        for name, values in metrics:
            finals = values[:, -1].tolist()
            aucs = [time_average(c.steps, v) for v in values]
            row[f"final_{name}_mean"], row[f"final_{name}_std"] = mean_std(finals)
            row[f"auc_{name}_mean"], row[f"auc_{name}_std"] = mean_std(aucs)
            row[f"final_{name}_per_seed"] = " ".join(f"{x:.3g}" for x in finals)
        rows.append(row)
    return rows


def _pm(row: dict[str, Any], key: str, digits: int) -> str:
    mean, std = row.get(f"{key}_mean", math.nan), row.get(f"{key}_std", math.nan)
    return "–" if not math.isfinite(mean) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def write_table(rows: list[dict[str, Any]], results: Path, header: str, stem: str = "study") -> str:
    """``<stem>.csv`` and ``<stem>.md``; returns the markdown."""
    columns = ["env", "algo", "seeds", "final_step"]
    for name in ("return", "success"):
        for kind in ("final", "auc"):
            columns += [f"{kind}_{name}_mean", f"{kind}_{name}_std"]
        columns.append(f"final_{name}_per_seed")
    with open(results / f"{stem}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k, "") for k in columns})
    lines = [header, "",
             "| env | algo | seeds | step | final return | AUC return | final success | AUC success | final return per seed |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        lines.append(
            f"| {row['env']} | {row['algo']} | {row['seeds']} | {row['final_step']:,} | {_pm(row, 'final_return', 1)} | "
            f"{_pm(row, 'auc_return', 1)} | {_pm(row, 'final_success', 2)} | {_pm(row, 'auc_success', 2)} | "
            f"{row.get('final_return_per_seed', '')} |")
    lines += ["", "Values are mean ± sample standard deviation over seeds. AUC is the area under the evaluation "
              "curve divided by its step span (the time-averaged evaluation value). Success is the fraction of "
              "evaluation episodes that reached the task's success flag ('–': the environment reports none)."]
    text = "\n".join(lines) + "\n"
    (results / f"{stem}.md").write_text(text)
    return text


def plot(curves: dict[tuple[str, str], Curves], path: Path) -> Path | None:
    """Mean evaluation curves with a one-std band: one panel per env and metric."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot", file=sys.stderr)
        return None
    envs = list(dict.fromkeys(env for env, _ in curves))
    panels = [(env, "return") for env in envs]
    panels += [(env, "success") for env in envs if any(c.success is not None for (e, _), c in curves.items() if e == env)]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    algos = list(dict.fromkeys(algo for _, algo in curves))
    colors = {a: f"C{i}" for i, a in enumerate(algos)}
    for ax, (env, metric) in zip(axes[0], panels, strict=True):
        for (e, algo), c in curves.items():
            values = c.returns if metric == "return" else c.success
            if e != env or values is None:
                continue
            mean = np.nanmean(values, axis=0)
            std = np.nanstd(values, axis=0, ddof=1) if len(values) > 1 else np.zeros_like(mean)
            ax.plot(c.steps, mean, color=colors[algo], label=f"{algo} (n={len(c.seeds)})")
            low, high = mean - std, mean + std
            if metric == "success":  # a rate: keep the band inside [0, 1]
                low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
            ax.fill_between(c.steps, low, high, color=colors[algo], alpha=0.2, linewidth=0)
        ax.set_title(f"{env}: eval {'return' if metric == 'return' else 'success rate'}")
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("mean over seeds, band: ± 1 std", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- command line


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[str]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog="Unknown options are passed to every run (see integrations/sac_ace.py --help).")
    p.add_argument("--algos", nargs="+", default=["ace", "sac"], help="--algo values of integrations/sac_ace.py")
    p.add_argument("--envs", nargs="+", default=["HalfCheetah-v5"], help="make_env names")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--total-steps", type=int, default=20_000)
    p.add_argument("--eval-every", type=int, default=2_000)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "_runs" / "study", help="root of the run folders")
    p.add_argument("--results", type=Path, default=None, help="folder of study.md/csv/png (default: --out)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel (processes)")
    p.add_argument("--threads", type=int, default=1, help="torch / OpenMP threads per run")
    p.add_argument("--report-only", action="store_true", help="only aggregate the runs already in --out")
    p.add_argument("--dry-run", action="store_true", help="print the runs' commands and exit")
    p.add_argument("--name", default="study", help="stem of the result files (<name>.md/.csv/.png)")
    args, passthrough = p.parse_known_args(argv)
    return args, passthrough


def main(argv: Sequence[str] | None = None) -> int:
    args, passthrough = parse_args(argv)
    check_passthrough(passthrough, args.algos)
    runs = plan_runs(args, passthrough)
    if args.dry_run:
        for run in runs:
            print(shlex.join([sys.executable, str(agent_script(run.algo)), *run.argv, "--resume"]))
        return 0
    failed: list[Run] = []
    t0 = time.perf_counter()
    if not args.report_only:
        failed = run_all(runs, args.jobs, args.threads)
    results = args.results or args.out
    results.mkdir(parents=True, exist_ok=True)
    curves = collect(runs)
    command = "python benchmarks/study.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    header = (f"# Study: {', '.join(args.algos)} on {', '.join(args.envs)}, seeds {' '.join(map(str, args.seeds))}, "
              f"{args.total_steps:,} steps\n\nCommand: `{command}`")
    if not args.report_only:
        header += f"\n\nWall time of the runs: {(time.perf_counter() - t0) / 60:.1f} min with {args.jobs} parallel jobs."
    text = write_table(summarise(curves), results, header, args.name)
    png = plot(curves, results / f"{args.name}.png")
    print("\n" + text)
    print(f"table: {results / (args.name + '.md')}, {results / (args.name + '.csv')}" + (f"; plot: {png}" if png else ""))
    if failed:
        print(f"{len(failed)} runs failed: " + ", ".join(r.name for r in failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
