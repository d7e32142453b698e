"""A short HalfCheetah-v5 comparison of every wrapped SB3 algorithm against the unwrapped one.

    python benchmarks/compare_sb3_family.py --steps 5000 --seeds 0 1 2 --jobs 2

Each (algorithm, wrapped or not, seed) is one process running ``examples/sb3_family.py``'s
``train`` (SB3 defaults: 256x2 networks, batch 256, CrossQ its own 1,024-wide critics; 1,000 random steps; TD3/DDPG Gaussian
noise 0.1, causal in the wrapped one; ACE's refits and resets scaled to the run so that both
happen). Each run's result is written as it finishes (``benchmarks/_runs/sb3_family/*.json``)
and a rerun skips finished runs; the table goes to
``benchmarks/results/sb3_family_halfcheetah.md``. At a CPU budget of a few thousand steps
this checks that each wrapped algorithm trains like its backbone; it says nothing about the
paper's gains.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: Ablations of a wrapped algorithm: name -> (the algorithm, ACE options over the defaults).
#: Their unwrapped arm is the algorithm's own run (the same files, not rerun).
ABLATIONS: dict[str, tuple[str, dict[str, bool]]] = {
    "td3-noreset": ("td3", {"reset": False}),  # the causal noise alone
    "td3-nocausal": ("td3", {"causal": False}),  # the soft reset alone (SB3's isotropic noise)
}
ALGOS = ["sac", "tqc", "crossq", "td3", "ddpg", "td3-callback", *ABLATIONS]
WRAPPED = {"sac": "ACESAC", "tqc": "ACETQC", "crossq": "ACECrossQ", "td3": "ACETD3", "ddpg": "ACEDDPG",
           "td3-callback": "TD3 + ACECallback", "td3-noreset": "ACETD3(reset=False)",
           "td3-nocausal": "ACETD3(causal=False)"}
ONE_RUN = """
import importlib.util, json, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
spec = importlib.util.spec_from_file_location("sb3_family", {example!r})
mod = importlib.util.module_from_spec(spec); sys.modules["sb3_family"] = mod; spec.loader.exec_module(mod)
t = time.time()
ret = mod.train({algo!r}, {wrapped!r}, {env!r}, {steps!r}, {seed!r}, Path({out!r}), {options!r})
Path({result!r}).write_text(json.dumps({{"return": ret, "seconds": time.time() - t}}))
"""


def run_one(algo: str, wrapped: bool, seed: int, args: argparse.Namespace, runs: Path) -> dict:
    base, options = ABLATIONS.get(algo, (algo, {}))
    name = f"ace-{algo}_s{seed}" if wrapped else f"{base}_s{seed}"  # an ablation's unwrapped arm is its base's
    result = runs / f"{name}.json"
    if not result.is_file():
        code = ONE_RUN.format(example=str(ROOT / "examples" / "sb3_family.py"), algo=base, wrapped=wrapped,
                              env=args.env, steps=args.steps, seed=seed, out=str(runs / name), result=str(result),
                              options=options if wrapped else None)
        log = runs / f"{name}.log"
        with open(log, "w") as fh:
            proc = subprocess.run([sys.executable, "-c", code], stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT,
                                  env={**os.environ, "PYTHONPATH": str(ROOT)})
        if proc.returncode != 0:
            raise RuntimeError(f"{name} failed (exit {proc.returncode}); see {log}")
    return {"algo": algo, "wrapped": wrapped, "seed": seed, **json.loads(result.read_text())}


def paired_interval(a: list[float], b: list[float]) -> str:
    """``mean [lo, hi]`` of ``a - b`` per seed: the 95% Student-t interval (n - 1 degrees of freedom).

    >>> paired_interval([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    '2.0 [-0.5, 4.5]'
    >>> paired_interval([1.0], [0.0])  # one seed: no interval
    '1.0 [n/a]'
    """
    from scipy import stats

    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if len(d) < 2:
        return f"{d.mean():.1f} [n/a]"
    half = float(stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)))
    return f"{d.mean():.1f} [{d.mean() - half:.1f}, {d.mean() + half:.1f}]"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--steps", type=int, default=5_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--algos", nargs="+", default=ALGOS, choices=ALGOS)
    p.add_argument("--runs", default=str(ROOT / "benchmarks" / "_runs" / "sb3_family"))
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "sb3_family_halfcheetah.md"))
    args = p.parse_args(argv)
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    t0 = time.time()
    jobs = [(a, w, s) for a in args.algos for s in args.seeds for w in (False, True)]
    with ThreadPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(lambda j: run_one(*j, args, runs), jobs))
    lines = [
        f"# stable-baselines3 family with and without ACE on {args.env} (benchmarks/compare_sb3_family.py)", "",
        f"Command: `python benchmarks/compare_sb3_family.py --env {args.env} --steps {args.steps} --seeds "
        f"{' '.join(map(str, args.seeds))} --jobs {args.jobs}`. {args.steps:,} environment steps per run (1,000 "
        f"random), SB3's and sb3-contrib's defaults otherwise (256x2 networks, batch 256; CrossQ: its own defaults, a 256x2 "
        f"actor, 1,024x2 batch-renormalised critics, learning rate 1e-3, policy delay 3), one torch thread per run; mean return of 5 "
        f"deterministic evaluation episodes at the end. ACE refits every {max(args.steps // 5, 200):,} steps and "
        f"resets every {2 * max(args.steps // 5, 200):,} actor updates (scaled to the run). Load average at the "
        f"start {[round(x, 2) for x in load0]}, at the end {[round(x, 2) for x in os.getloadavg()]}; "
        f"{(time.time() - t0) / 60:.1f} min wall for the runs not already finished.", "",
        "| algorithm | unwrapped: return per seed | mean | wrapped | wrapped: return per seed | mean "
        "| wrapped - unwrapped, mean [95% t-interval] | seeds wrapped better |",
        "|---|---|---:|---|---|---:|---:|---:|",
    ]
    for a in args.algos:
        by_seed = {(r["seed"], r["wrapped"]): r["return"] for r in rows if r["algo"] == a}
        plain = [by_seed[s, False] for s in args.seeds]
        wrapped = [by_seed[s, True] for s in args.seeds]
        fmt = ", ".join
        lines.append(f"| {a} | {fmt(f'{x:.1f}' for x in plain)} | {np.mean(plain):.1f} | {WRAPPED[a]} | "
                     f"{fmt(f'{x:.1f}' for x in wrapped)} | {np.mean(wrapped):.1f} | "
                     f"{paired_interval(wrapped, plain)} | {sum(w > u for w, u in zip(wrapped, plain, strict=True))} of "
                     f"{len(args.seeds)} |")
    lines += ["", f"{len(args.seeds)} seeds per arm at {args.steps:,} steps; the interval is Student's t over the "
              "per-seed paired differences (same seed, same environment seeds). At this budget the table checks that "
              "every wrapped algorithm trains as its backbone does; it is not a test of the paper's gains."]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
