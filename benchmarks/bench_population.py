"""Seed throughput of population training (``--population P``, issue 16).

A whole ACE training run (environment steps, causal refits, updates, logs; HalfCheetah-v5)
is timed for

* one ``P = 1`` process (the baseline),
* one population process of ``P`` members for P in {4, 8, 16},
* ``P`` separate ``P = 1`` processes, two at a time on this machine's 2 cores (what a study
  without ``--population`` does),
* stable-baselines3's ``SAC`` with the same network, batch and random steps,

at ``64x2`` / batch 128 and ``256x2`` / batch 256, every process with one torch thread,
measured one after another in this one run (compare the ratios, not absolute rates
across runs). The number is **seed-steps per second**: environment steps of all seeds
trained, divided by the seconds of training (``train()`` inside the process, imports
and the agents' construction excluded: the training loop alone, as SB3's ``learn()``; for
separate processes the wall time of the whole batch, start-up included,
is given too). Like stable-baselines3's ``learn()``, our runs are timed without the final
evaluation episode and the end-of-run plots (both patched out in the benchmark process).
The load average before and after is recorded.

Usage::

    python benchmarks/bench_population.py            # full (about 10 minutes on 2 cores)
    python benchmarks/bench_population.py --quick    # smoke test: seconds, to a temp folder

Writes ``benchmarks/results/population.md`` and ``population.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SIZES = {"64x2/128": (64, 128), "256x2/256": (256, 256)}

CHILD = r"""
import json, sys, time, tempfile
sys.path.insert(0, {root!r})
import torch
torch.set_num_threads(1)
kind, hidden, batch, steps, population, seed = {args!r}
out = tempfile.mkdtemp(prefix="bench_pop_")
if kind == "ours":
    import integrations.common.loop as loop
    from integrations.sac_ace import SACConfig, train
    # like SB3's learn(): no final evaluation episode, no plots (both would be timed otherwise)
    loop.evaluate = lambda *a, **k: {{"return_mean": 0.0, "return_std": 0.0, "length_mean": 0.0,
                                      "success_rate": float("nan")}}
    loop._final_plots = lambda *a, **k: {{}}
    timed = []  # the training loop only: building agents and envs (lazy torch imports) is not timed
    inner = loop.train_runs
    def train_runs(*a, **k):
        t = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            timed.append(time.perf_counter() - t)
    loop.train_runs = train_runs
    cfg = SACConfig(env="HalfCheetah-v5", algo="ace", hidden=hidden, batch_size=batch, total_steps=steps,
                    learning_starts=500, seed=seed, population=population, out=out, progress=False, threads=1,
                    eval_every=10**9, eval_episodes=1, checkpoint_every=10**9, causal_interval=1000,
                    causal_sample_size=1000, reset_interval=500, reset_start=0, log_every=1000)
    train(cfg); dt = timed[0]
else:
    import gymnasium as gym
    from stable_baselines3 import SAC
    env = gym.make("HalfCheetah-v5")
    model = SAC("MlpPolicy", env, learning_starts=500, batch_size=batch, seed=seed, device="cpu",
                policy_kwargs=dict(net_arch=[hidden, hidden]))
    t = time.perf_counter(); model.learn(steps); dt = time.perf_counter() - t
print("RESULT", json.dumps({{"seconds": dt}}))
"""


def child(kind: str, hidden: int, batch: int, steps: int, population: int = 1, seed: int = 0) -> subprocess.Popen:
    code = CHILD.format(root=str(ROOT), args=(kind, hidden, batch, steps, population, seed))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env=env)


def seconds_of(proc: subprocess.Popen) -> float:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({proc.returncode})")
    line = next(ln for ln in out.splitlines() if ln.startswith("RESULT "))
    return float(json.loads(line[7:])["seconds"])


def separate(hidden: int, batch: int, steps: int, population: int, jobs: int = 2) -> tuple[float, float]:
    """``population`` P = 1 processes, ``jobs`` at a time: (sum of train seconds / jobs, wall seconds)."""
    t0 = time.perf_counter()
    seeds = list(range(population))
    running: list[subprocess.Popen] = []
    times: list[float] = []
    while seeds or running:
        while seeds and len(running) < jobs:
            running.append(child("ours", hidden, batch, steps, 1, seeds.pop(0)))
        done = running.pop(0)
        times.append(seconds_of(done))
    return sum(times) / jobs, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny budgets, P in {1, 2}, to a temp folder")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "population")
    args = p.parse_args(argv)
    pops = (2,) if args.quick else (4, 8, 16)
    separate_pops = (2,) if args.quick else (4, 8)
    budgets = {"64x2/128": 2000, "256x2/256": 800} if not args.quick else {"64x2/128": 600, "256x2/256": 600}
    out = Path(tempfile.mkdtemp()) / "population" if args.quick else args.out
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    for size, (hidden, batch) in SIZES.items():
        steps = budgets[size]
        base = seconds_of(child("ours", hidden, batch, steps))
        rows.append(dict(size=size, setup="one P=1 process", P=1, seed_steps_per_s=steps / base, ratio=1.0))
        print(rows[-1], flush=True)
        for pop in pops:
            sec = seconds_of(child("ours", hidden, batch, steps, pop))
            rows.append(dict(size=size, setup=f"population P={pop}", P=pop, seed_steps_per_s=pop * steps / sec,
                             ratio=(pop * steps / sec) / (steps / base)))
            print(rows[-1], flush=True)
        for pop in separate_pops:
            train_s, wall = separate(hidden, batch, steps, pop)
            rows.append(dict(size=size, setup=f"{pop} separate P=1 processes, 2 at a time", P=pop,
                             seed_steps_per_s=pop * steps / train_s, ratio=(pop * steps / train_s) / (steps / base),
                             wall_seed_steps_per_s=pop * steps / wall))
            print(rows[-1], flush=True)
        sec = seconds_of(child("sb3", hidden, batch, steps))
        rows.append(dict(size=size, setup="stable-baselines3 SAC, one process", P=1, seed_steps_per_s=steps / sec,
                         ratio=(steps / sec) / (steps / base)))
        print(rows[-1], flush=True)
    load_after = os.getloadavg()
    import torch

    meta = dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), torch=torch.__version__,
                load_before=load_before, load_after=load_after, budgets=budgets)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    lines = ["# Population training: seed-steps per second", "",
             f"`python benchmarks/bench_population.py`{' --quick' if args.quick else ''}: a whole ACE run on "
             "HalfCheetah-v5 (env steps, causal refits every 1,000 steps, a reset every 500 policy updates, "
             "500 random steps), one torch thread per process, all measured one after another in one run. "
             "Seed-steps/s = environment steps of all seeds / training seconds (imports, the final evaluation and "
             "the plots excluded, as SB3's learn() has none); the ratio is "
             "against one P=1 process of the same size. Separate processes run 2 at a time on the 2 cores, so "
             "their ratio can reach 2 at most; a population uses one core.", "",
             f"CPU: {meta['cpu']}, {meta['cores']} cores, torch {meta['torch']}; load average before "
             f"{load_before[0]:.2f}, after {load_after[0]:.2f}. Steps per seed: {budgets}.", "",
             "| size | setup | seed-steps/s | x one P=1 process | wall seed-steps/s (start-up included) |",
             "|---|---|---|---|---|"]
    for r in rows:
        wall = f"{r['wall_seed_steps_per_s']:.0f}" if "wall_seed_steps_per_s" in r else ""
        lines.append(f"| {r['size']} | {r['setup']} | {r['seed_steps_per_s']:.0f} | {r['ratio']:.2f} | {wall} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
