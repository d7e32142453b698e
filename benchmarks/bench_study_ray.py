"""Benchmark of the study command's Ray backend against its local one (issue 12, "Measure").

Three timings of the same tiny runs (the runs only; the report is the same work on both
backends and is not timed) (SAC on Pendulum-v1, a 16-unit network, a few hundred
steps: most of a run is its process start and imports, which is what a backend's overhead
adds to):

1. local, one run after another (``--jobs 1``): ``--runs`` runs;
2. Ray embedded with 1 CPU (``ray.init(num_cpus=1)``, ``--cpus-per-run 1``, so again one run
   after another): the first 2 of those runs. Start-up = ``ray.init``; per-run overhead =
   (Ray's wall time of the runs) / 2 - (local wall time) / ``--runs``;
3. Ray embedded with 2 CPUs and ``--cpus-per-run 1``: all ``--runs`` runs, two at a time,
   against (1). On 2 idle cores the ratio is about 0.5.

The machine's load average is recorded before and after: on a shared machine the ratios
are noisy (another job takes a core from the two parallel runs).

Usage::

    python benchmarks/bench_study_ray.py --runs 4 --out benchmarks/results
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations import study  # noqa: E402

TINY = ["--algos", "sac", "--envs", "Pendulum-v1", "--eval-every", "100", "--learning-starts", "100",
        "--hidden", "16", "--batch-size", "32", "--eval-episodes", "1", "--checkpoint-every", "100",
        "--buffer-size", "1000", "--device", "cpu", "--threads", "1"]


def timed_study(argv: Sequence[str]) -> float:
    """Wall seconds of the runs of one study command line (its report is not timed: it is
    the same work on both backends); every run must succeed."""
    args, rest = study.parse_args(list(argv))
    runs = study.plan_runs(study.build_study(args, rest))
    t0 = time.perf_counter()
    if args.backend == "ray":
        failed = study.run_ray(runs, threads=args.threads, cpus_per_run=args.cpus_per_run)
    else:
        failed = study.run_local(runs, args.jobs, args.threads)
    if failed:
        raise SystemExit(f"runs failed: {[r.name for r in failed]}")
    return time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=4, help="runs of the parallel comparison (seeds 0..runs-1)")
    p.add_argument("--steps", type=int, default=300, help="environment steps per run")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = p.parse_args(argv)
    import ray

    scratch = Path(tempfile.mkdtemp(prefix="bench_study_ray_"))
    seeds = [str(s) for s in range(args.runs)]
    common = [*TINY, "--total-steps", str(args.steps)]
    load_before = os.getloadavg()
    try:
        local = timed_study([*common, "--seeds", *seeds, "--out", str(scratch / "local"), "--jobs", "1"])

        t0 = time.perf_counter()
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
        init1 = time.perf_counter() - t0
        ray_seq = timed_study([*common, "--seeds", *seeds[:2], "--out", str(scratch / "ray1"), "--backend", "ray"])
        ray.shutdown()

        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        init2 = time.perf_counter() - t0
        ray_par = timed_study([*common, "--seeds", *seeds, "--out", str(scratch / "ray2"), "--backend", "ray",
                               "--cpus-per-run", "1"])
        ray.shutdown()
        same = all((scratch / "local" / "Pendulum-v1" / "sac" / f"seed_{s}" / "eval.csv").read_text()
                   == (scratch / "ray2" / "Pendulum-v1" / "sac" / f"seed_{s}" / "eval.csv").read_text() for s in seeds)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    load_after = os.getloadavg()
    result = {
        "runs": args.runs, "steps": args.steps, "local_sequential_s": local, "local_per_run_s": local / args.runs,
        "ray_init_1cpu_s": init1, "ray_sequential_2_runs_s": ray_seq, "ray_per_run_s": ray_seq / 2,
        "ray_overhead_per_run_s": ray_seq / 2 - local / args.runs, "ray_init_2cpu_s": init2,
        "ray_parallel_s": ray_par, "parallel_ratio": ray_par / local, "eval_csv_equal": same,
        "load_before": load_before, "load_after": load_after, "cpus": os.cpu_count(), "ray": ray.__version__,
    }
    lines = [
        "# Study: Ray backend against local processes (`benchmarks/bench_study_ray.py`)", "",
        f"Command: `python benchmarks/bench_study_ray.py --runs {args.runs} --steps {args.steps}`; "
        f"{os.cpu_count()} CPUs, Ray {ray.__version__}; runs: SAC on Pendulum-v1, 16 hidden units, "
        f"{args.steps} steps (each run is mostly its process start and imports).", "",
        f"Load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in load_before)}; "
        f"after: {', '.join(f'{x:.2f}' for x in load_after)}.", "",
        "| measurement | seconds |", "|---|---:|",
        f"| local, {args.runs} runs one after another | {local:.1f} |",
        f"| local, per run | {local / args.runs:.1f} |",
        f"| Ray start-up (`ray.init`, embedded, 1 CPU) | {init1:.1f} |",
        f"| Ray, 2 runs one after another (1 CPU) | {ray_seq:.1f} |",
        f"| Ray, per run | {ray_seq / 2:.1f} |",
        f"| Ray overhead per run (Ray per run - local per run) | {ray_seq / 2 - local / args.runs:+.1f} |",
        f"| Ray start-up (embedded, 2 CPUs) | {init2:.1f} |",
        f"| Ray, {args.runs} runs on 2 CPUs, `--cpus-per-run 1` | {ray_par:.1f} |",
        "", f"Parallel / sequential: **{ray_par / local:.2f}x** (2 runs at a time; ideal 0.5x on 2 idle cores). "
        f"eval.csv of the parallel Ray runs equal the local ones: {same}.", "",
        "The machine is shared (the load average above) and the ratios are noisy. When the load average is "
        f"well above the {os.cpu_count()} cores, the cores are already split among that many runnable processes, "
        "so two runs at a time get little more CPU than one and the ratio moves toward 1x; the 0.5x of the "
        "issue needs idle cores. Rerun on a quiet machine for a firm number.",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_study_ray.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()
