"""ACE-DrM vs DrM on a state-based DeepMind Control task at a CPU-sized budget.

Runs ``integrations/drm_ace.py --obs state`` for both variants and several seeds (side by
side, ``--jobs`` at a time, one torch thread each), then prints a table and writes
``benchmarks/results/drm.md``: final and best evaluation return per seed, mean +- std, the
last gradient dormancy / activation dormant ratio, the noise std and wall time.

The schedules are shortened to the budget (the std decay after awakening over
``--std-duration`` steps instead of 500,000, a perturbation every ``--perturb-interval``
steps instead of 100,000, causal refits every ``--causal-interval`` steps): at this size
the comparison checks that both variants learn under identical settings, not the paper's
asymptotic claim.

Usage::

    python benchmarks/bench_drm.py                       # dmc/walker-walk, 3,000 steps, 3 seeds
    python benchmarks/bench_drm.py --steps 20000 --hidden 256 --batch-size 256 --env dmc/cheetah-run --jobs 6

For the pixel agent on a GPU see ``benchmarks/bench_drm_pixels.sh``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from integrations.common.runlog import read_csv  # noqa: E402


def _run(algo: str, seed: int, args: argparse.Namespace, out: Path) -> dict:
    cmd = [
        sys.executable, str(ROOT / "integrations" / "drm_ace.py"), "--obs", "state", "--env", args.env, "--algo", algo,
        "--seed", str(seed), "--total-steps", str(args.steps), "--learning-starts", str(args.learning_starts),
        "--hidden", str(args.hidden), "--batch-size", str(args.batch_size), "--eval-every", str(args.eval_every),
        "--eval-episodes", str(args.eval_episodes), "--log-every", "500", "--checkpoint-every", str(args.steps),
        "--std-duration", str(args.std_duration), "--perturb-interval", str(args.perturb_interval),
        "--causal-sample-size", str(args.causal_interval), "--causal-interval", str(args.causal_interval),
        "--buffer-size", str(args.steps), "--device", "cpu", "--no-progress", "--out", str(out),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    evals = read_csv(out / "eval.csv") if (out / "eval.csv").is_file() else []
    if not evals or int(evals[-1]["step"]) != args.steps:
        raise RuntimeError(f"{algo} seed {seed} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    if proc.returncode != 0:  # finished (final eval and checkpoint written) but died while exiting
        print(f"warning: {algo} seed {seed} exited with {proc.returncode} after finishing", file=sys.stderr)
    train = read_csv(out / "train.csv")
    returns = [float(r["return_mean"]) for r in evals]
    return {"algo": algo, "seed": seed, "final": returns[-1], "best": max(returns), "curve": returns,
            "steps": [int(r["step"]) for r in evals], "dormancy": float(train[-1]["dormancy"]),
            "noise_std": float(train[-1]["noise_std"]), "wall": wall}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="dmc/walker-walk")
    p.add_argument("--steps", type=int, default=3_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--learning-starts", type=int, default=500)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--eval-every", type=int, default=1_500)
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--std-duration", type=int, default=2_000)
    p.add_argument("--perturb-interval", type=int, default=1_500)
    p.add_argument("--causal-interval", type=int, default=1_000)
    p.add_argument("--jobs", type=int, default=3)
    p.add_argument("--runs", default=str(ROOT / "benchmarks" / "_runs" / "drm"), help="run directories (emptied first)")
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "drm.md"))
    args = p.parse_args(argv)

    import shutil

    shutil.rmtree(args.runs, ignore_errors=True)  # never mix with an earlier run's logs
    jobs = [(algo, seed) for seed in range(args.seeds) for algo in ("ace-drm", "drm")]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda j: _run(j[0], j[1], args, Path(args.runs) / f"{j[0]}_s{j[1]}"), jobs))
    total = time.perf_counter() - t0

    lines = [
        f"# ACE-DrM vs DrM, state-based `{args.env}`, {args.steps:,} agent steps, {args.seeds} seeds",
        "",
        "Command: `python benchmarks/bench_drm.py " + " ".join(argv if argv is not None else sys.argv[1:]) + "`",
        "",
        f"Settings: action repeat 2, learning starts {args.learning_starts}, hidden {args.hidden}, batch "
        f"{args.batch_size}, n-step 3, update every 2 steps, std decay over {args.std_duration} steps after "
        f"awakening, perturbation every {args.perturb_interval} steps, causal refit every {args.causal_interval} "
        f"steps (reward-row), {args.eval_episodes} eval episodes every {args.eval_every} steps. CPU, one torch "
        f"thread per run, {args.jobs} runs at a time; total wall time {total / 60:.1f} min.",
        "",
        "| algo | seed | eval return (final) | best eval | last beta | last mean noise std | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(results, key=lambda r: (r["algo"], r["seed"])):
        lines.append(f"| {r['algo']} | {r['seed']} | {r['final']:.1f} | {r['best']:.1f} | {r['dormancy']:.3f} | "
                     f"{r['noise_std']:.3f} | {r['wall']:.0f} |")
    lines += ["", "| algo | final return mean +- std | best return mean +- std | eval curve (mean over seeds) |",
              "|---|---|---|---|"]
    for algo in ("ace-drm", "drm"):
        rs = [r for r in results if r["algo"] == algo]
        fin, best = [r["final"] for r in rs], [r["best"] for r in rs]
        curve = [statistics.mean(c) for c in zip(*(r["curve"] for r in rs), strict=False)]
        steps = rs[0]["steps"]
        lines.append(f"| {algo} | {statistics.mean(fin):.1f} +- {statistics.pstdev(fin):.1f} | "
                     f"{statistics.mean(best):.1f} +- {statistics.pstdev(best):.1f} | "
                     + ", ".join(f"{s}: {c:.1f}" for s, c in zip(steps, curve, strict=True)) + " |")
    lines += ["", "beta: gradient dormancy degree of the actor (ace-drm) or DrM's activation dormant ratio (drm)."]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    Path(args.results).write_text(text)


if __name__ == "__main__":
    main()
