"""Seed throughput of population training (``--population P``, issues 16 and 28), against
another checkout and against the machine's limit.

A whole ACE training run on HalfCheetah-v5 (environment steps, causal refits, soft resets,
updates, logs) is timed for each network size (``64x2`` / batch 128 and ``256x2`` / batch
256) and each population size P (default 1, 4, 8, 16, 32; ``P = 1`` is the plain agent),
every process with one torch thread, and reported as **seed-steps per second**:

* ``steady``: environment steps of all members after the random warm-up (500 steps, when
  the updates start) and the first update, divided by the seconds from the end of the
  first update to the end: the rate a long run trains at (a ``--config compile=on`` run
  compiles in its first update);
* ``whole``: all steps over the whole training loop (``train_runs``: the warm-up included;
  imports, building the agents, the final evaluation and the plots excluded, as in
  stable-baselines3's ``learn()``).

``--config KEY=VALUE`` adds settings to this tree's runs and ``--baseline-config`` to the
baseline's: ``--baseline-tree . --config compile=on --baseline-config compile=off`` times
two settings of this tree side by side.

With ``--baseline-tree PATH`` the same runs of another checkout (``git worktree add
/tmp/base <commit>``) are timed side by side, alternating which goes first, and the table
gives the ratio (this tree / the baseline), per round and its median: compare ratios
measured in one run, not rates across runs (the machine is shared and noisy).

**The limit.** One seed-step costs at least one update's matmul FLOPs at the machine's
measured matmul rate (:func:`integrations.common.fast.update_flops` at the run's sizes,
:func:`integrations.common.fast.matmul_rate` on the population's own batched shapes)
plus one environment step (HalfCheetah-v5 through our wrappers, measured here). The
``of limit`` column is the steady rate over ``1 / (flops / rate + env step)``: what share
of that floor the loop reaches (activations, the optimiser, the causal fits and all
Python come on top of it).

The load average before and after is recorded: a result measured beside other work says
so. stable-baselines3's ``SAC`` (same network, batch and warm-up) is timed once per size.

Usage::

    python benchmarks/bench_population.py --baseline-tree /tmp/base   # about 10-15 minutes
    python benchmarks/bench_population.py --quick                     # smoke test: seconds, to a temp folder
    python benchmarks/bench_population.py --sizes 64x2/128 --pops 16 --profile 16   # + where the time goes

Writes ``benchmarks/results/population.md`` and ``population.json`` (``--out`` stem).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
#: size -> (hidden, batch)
SIZES = {"64x2/128": (64, 128), "256x2/256": (256, 256)}
#: random warm-up steps of every timed run (the updates start after them)
WARMUP = 500
#: HalfCheetah-v5's observation and action sizes (the FLOP count's inputs)
OBS_DIM, ACTION_DIM = 17, 6

CHILD = r"""
import json, sys, time, tempfile
sys.path.insert(0, {root!r})
import torch
torch.set_num_threads(1)
kind, hidden, batch, steps, population, warmup, extra = {args!r}
if kind == "ours":
    import integrations.common.loop as loop
    try:  # the loop split by job: patch the modules that read the names
        from integrations.common.runtime import run as run_mod, training as train_mod
    except ImportError:  # a baseline tree from before the split: loop.py is the whole loop
        run_mod = train_mod = loop
    from integrations.sac_ace import SACConfig, train
    # like SB3's learn(): no final evaluation episode, no plots (both would be timed otherwise)
    train_mod.evaluate_due = lambda *a, **k: None  # no evaluations (a baseline tree without it: the next line)
    run_mod.evaluate = lambda *a, **k: {{"return_mean": 0.0, "return_std": 0.0, "length_mean": 0.0,
                                         "success_rate": float("nan")}}
    run_mod.final_figures = lambda *a, **k: {{}}
    loop._final_plots = lambda *a, **k: {{}}  # a baseline tree from before the figures hook
    marks = {{}}
    inner = train_mod.train_runs
    def train_runs(runs, cfg, act, update, *a, **k):
        def timed_update():
            out = update()
            marks.setdefault("first_update", time.perf_counter())  # after it: a --compile run compiles in it
            return out
        marks["start"] = time.perf_counter()
        try:
            return inner(runs, cfg, act, timed_update, *a, **k)
        finally:
            marks["end"] = time.perf_counter()
    train_mod.train_runs = train_runs
    cfg = SACConfig(env="HalfCheetah-v5", algo="ace", hidden=hidden, batch_size=batch, total_steps=steps,
                    learning_starts=warmup, seed=0, population=population, out=tempfile.mkdtemp(prefix="bench_pop_"),
                    progress=False, threads=1, eval_every=10**9, eval_episodes=1, checkpoint_every=10**9,
                    causal_interval=1000, causal_sample_size=1000, reset_interval=500, reset_start=0,
                    log_every=1000, **extra)
    train(cfg)
    whole = marks["end"] - marks["start"]
    steady = marks["end"] - marks["first_update"]
else:
    import gymnasium as gym
    from stable_baselines3 import SAC
    env = gym.make("HalfCheetah-v5")
    model = SAC("MlpPolicy", env, learning_starts=warmup, batch_size=batch, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[hidden, hidden]))
    t = time.perf_counter(); model.learn(steps); whole = time.perf_counter() - t
    steady = float("nan")
print("RESULT", json.dumps({{"whole": whole, "steady": steady}}))
"""

LIMIT_CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r})
import numpy as np, torch
torch.set_num_threads(1)
from integrations.common.envs import make_env
from integrations.common.fast import matmul_rate, update_flops
hidden, batch, pops, obs_dim, act_dim = {args!r}
env = make_env("HalfCheetah-v5", seed=0)
env.reset(seed=0)
rng = np.random.default_rng(0)
actions = rng.uniform(env.action_space.low, env.action_space.high, size=(3000, env.action_space.shape[0])).astype(np.float32)
for a in actions[:200]:
    env.step(a)
t = time.perf_counter()
for a in actions:
    _, _, term, trunc, _ = env.step(a)
    if term or trunc:
        env.reset()
env_s = (time.perf_counter() - t) / len(actions)
out = {{"env_step_s": env_s, "flops": update_flops(obs_dim, act_dim, hidden, 2, batch), "rate": {{}}}}
for p in pops:
    shapes = [(2 * p, batch, obs_dim + act_dim, hidden), (2 * p, batch, hidden, hidden), (2 * p, batch, hidden, 1),
              (p, batch, obs_dim, hidden), (p, batch, hidden, hidden), (p, batch, hidden, 2 * act_dim)]
    out["rate"][str(p)] = matmul_rate(shapes, seconds=0.5)
print("RESULT", json.dumps(out))
"""


PROFILE_CHILD = r"""
import json, sys, tempfile
sys.path.insert(0, {root!r})
import torch
from torch.profiler import ProfilerActivity, profile
torch.set_num_threads(1)
import integrations.common.population as popmod
from integrations.common.runtime import run as run_mod, training as train_mod
from integrations.sac_ace import SACConfig, train
hidden, batch, population, warmup, skip, updates = {args!r}
train_mod.evaluate_due = lambda *a, **k: None
run_mod.final_figures = lambda *a, **k: {{}}
prof = profile(activities=[ProfilerActivity.CPU])
count = [0]
inner = popmod.Population.update
def update(self):
    count[0] += 1
    if count[0] == skip + 1:
        prof.__enter__()
    out = inner(self)
    if count[0] == skip + updates:
        prof.__exit__(None, None, None)
    return out
popmod.Population.update = update
cfg = SACConfig(env="HalfCheetah-v5", algo="ace", hidden=hidden, batch_size=batch, total_steps=warmup + skip + updates,
                learning_starts=warmup, seed=0, population=population, out=tempfile.mkdtemp(prefix="bench_pop_"),
                progress=False, threads=1, eval_every=10**9, eval_episodes=1, checkpoint_every=10**9,
                causal_interval=10**9, causal_sample_size=1000, reset_interval=10**9, reset_start=0, log_every=1000)
train(cfg)
events = prof.key_averages()
total = sum(e.self_cpu_time_total for e in events)
top = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:15]
print("RESULT", json.dumps({{"total_us_per_update": total / updates, "top": [
    {{"name": e.key, "share": e.self_cpu_time_total / total, "calls_per_update": e.count / updates,
      "us_per_call": e.self_cpu_time_total / max(e.count, 1)}} for e in top]}}))
"""


def _run(code: str) -> dict[str, Any]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    result: dict[str, Any] = json.loads(line[7:])
    return result


def timed_run(tree: Path, kind: str, hidden: int, batch: int, steps: int, population: int,
              extra: dict[str, Any] | None = None) -> dict[str, float]:
    """One training run of ``tree``'s code in a fresh process (``extra``: more ``SACConfig``
    settings): ``{"whole": s, "steady": s}``."""
    return _run(CHILD.format(root=str(tree), args=(kind, hidden, batch, steps, population, WARMUP, extra or {})))


def _settings(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as ``SACConfig`` settings (ints and floats parsed, else strings)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--config / --baseline-config take KEY=VALUE, got {pair!r}")
        for kind in (int, float):
            try:
                out[key] = kind(value)
                break
            except ValueError:
                continue
        else:
            out[key] = value
    return out


def machine_limit(hidden: int, batch: int, pops: list[int]) -> dict[str, Any]:
    """The env step time, one update's FLOPs and the matmul rate per population size (GFLOP/s)."""
    return _run(LIMIT_CHILD.format(root=str(ROOT), args=(hidden, batch, pops, OBS_DIM, ACTION_DIM)))


def profile_population(hidden: int, batch: int, population: int, skip: int = 50, updates: int = 100) -> dict[str, Any]:
    """``torch.profiler`` of ``updates`` population updates of this tree (after ``skip``
    untimed ones; no causal fit or reset among them): the self-CPU time per update and the
    top operators by it."""
    return _run(PROFILE_CHILD.format(root=str(ROOT), args=(hidden, batch, population, WARMUP, skip, updates)))


def limit_rate(limit: dict[str, Any], population: int) -> float:
    """Seed-steps/s at the floor: one update's FLOPs at the measured rate plus one env step."""
    per_step = float(limit["flops"]) / (float(limit["rate"][str(population)]) * 1e9) + float(limit["env_step_s"])
    return 1.0 / per_step


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny budgets, P in {1, 2}, 64x2 only, to a temp folder")
    p.add_argument("--baseline-tree", type=Path, default=None, help="another checkout timed side by side")
    p.add_argument("--config", nargs="+", default=[], metavar="KEY=VALUE",
                   help="more SACConfig settings of this tree's runs (e.g. compile=on)")
    p.add_argument("--baseline-config", nargs="+", default=[], metavar="KEY=VALUE",
                   help="more SACConfig settings of the baseline's runs (with --baseline-tree .: this tree, "
                        "two settings side by side)")
    p.add_argument("--pops", type=int, nargs="+", default=[1, 4, 8, 16, 32], help="population sizes")
    p.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    p.add_argument("--rounds", type=int, default=1, help="repeats of every (size, P) pair (ratios: their median)")
    p.add_argument("--steps", type=int, nargs=2, default=[900, 600], metavar=("SMALL", "LARGE"),
                   help="steps per member at 64x2 and at 256x2 (the first 500 are the random warm-up)")
    p.add_argument("--no-sb3", action="store_true", help="skip the stable-baselines3 rows")
    p.add_argument("--profile", type=int, nargs="*", default=None, metavar="P",
                   help="also profile the population update of these P (default 16) at every size")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "population")
    p.add_argument("--note", default="", help="a sentence for the results page (what else ran, say)")
    args = p.parse_args(argv)
    if args.quick:
        args.pops, args.sizes, args.steps, args.rounds = [1, 2], ["64x2/128"], [WARMUP + 60, WARMUP + 60], 1
    budgets = dict(zip(SIZES, args.steps, strict=True))
    if min(budgets[s] for s in args.sizes) <= WARMUP:
        p.error(f"--steps must exceed the {WARMUP} warm-up steps")
    out = Path(tempfile.mkdtemp()) / "population" if args.quick else args.out
    trees = {"this tree": ROOT} | ({"baseline": args.baseline_tree.resolve()} if args.baseline_tree else {})
    extras = {"this tree": _settings(args.config), "baseline": _settings(args.baseline_config)}
    load_before = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows: list[dict[str, Any]] = []
    limits: dict[str, Any] = {}
    profiles: dict[str, dict[str, Any]] = {}
    for size in args.sizes:
        hidden, batch = SIZES[size]
        steps = budgets[size]
        limits[size] = limit = machine_limit(hidden, batch, args.pops)
        print(f"{size}: env step {limit['env_step_s'] * 1e6:.0f} us, update {limit['flops'] / 1e6:.1f} MFLOP, "
              f"matmul GFLOP/s by P {({k: round(v, 1) for k, v in limit['rate'].items()})}", flush=True)
        for pop in args.pops:
            per: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
            for r in range(args.rounds):
                order = list(trees) if r % 2 == 0 else list(reversed(trees))
                for name in order:
                    per[name].append(timed_run(trees[name], "ours", hidden, batch, steps, pop, extras[name]))
            row: dict[str, Any] = dict(size=size, P=pop, steps=steps, limit=limit_rate(limit, pop))
            for name, results in per.items():
                key = "base" if name == "baseline" else "new"
                row[f"{key}_steady"] = [pop * (steps - WARMUP - 1) / t["steady"] for t in results]
                row[f"{key}_whole"] = [pop * steps / t["whole"] for t in results]
            if "baseline" in trees:
                row["ratio"] = [n / b for n, b in zip(row["new_steady"], row["base_steady"], strict=True)]
            rows.append(row)
            print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items() if not isinstance(v, list)},
                  {k: [round(x, 2) for x in v] for k, v in row.items() if isinstance(v, list)}, flush=True)
        if args.profile is not None:
            for pop in args.profile or [16]:
                profiles.setdefault(size, {})[str(pop)] = profile_population(hidden, batch, pop)
        if not args.no_sb3:
            t = timed_run(ROOT, "sb3", hidden, batch, steps, 1)
            rows.append(dict(size=size, P=1, steps=steps, sb3_whole=[steps / t["whole"]]))
    load_after = os.getloadavg()
    import torch

    meta = dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), torch=torch.__version__,
                started=started, load_before=load_before, load_after=load_after, budgets=budgets, warmup=WARMUP,
                rounds=args.rounds, baseline_tree=str(args.baseline_tree) if args.baseline_tree else None,
                config=extras["this tree"], baseline_config=extras["baseline"],
                limits=limits, profiles=profiles, argv=list(sys.argv[1:] if argv is None else argv), note=args.note)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    out.with_suffix(".md").write_text(markdown(rows, meta, args))
    print(out.with_suffix(".md").read_text())
    print(f"wrote {out.with_suffix('.md')}")
    return 0


def _shown(argv: list[str]) -> list[str]:
    """The command line as the results page shows it (without ``--note``'s sentence)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--note":
            skip = True
        elif not a.startswith("--note="):
            out.append(a)
    return out


def _med(values: list[float]) -> float:
    return statistics.median(values)


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any], args: argparse.Namespace) -> str:
    """The results page: one row per (size, P), the SB3 rows, how it was measured."""
    base = meta["baseline_tree"] is not None
    lines = ["# Population training: seed-steps per second, against the baseline and the limit", "",
             f"`python benchmarks/bench_population.py {' '.join(_shown(meta['argv']))}`".replace(" `", "`")
             + f" ({meta['started']}): a whole ACE run "
             f"on HalfCheetah-v5 per (size, P), {meta['warmup']} random warm-up steps then one update per step, causal "
             "refits every 1,000 steps, a soft reset every 500 policy updates, one torch thread per process, every run "
             "in a fresh process. 'steady': seed-steps/s after the first update (a compiled run compiles in it); "
             "'whole': over the whole loop, the "
             "warm-up included. "
             + ("'x baseline': this tree's steady rate over the baseline tree's, measured side by side (alternating "
                "which runs first), the median over rounds with every round's ratio in brackets. " if base else "")
             + "'of limit': the steady rate over the floor 1 / (update FLOPs / matmul rate + env step), with the "
               "matmul rate measured on the population's own batched shapes and the env step through our wrappers, on "
               "the machine it ran on, in the same run.", "",
             f"CPU: {meta['cpu']}, {meta['cores']} cores, torch {meta['torch']}; load average before "
             f"{meta['load_before'][0]:.2f} / {meta['load_before'][1]:.2f} / {meta['load_before'][2]:.2f} (1 / 5 / 15 min), "
             f"after {meta['load_after'][0]:.2f}. Steps per member: {meta['budgets']}; rounds: {meta['rounds']}."
             + (f" This tree's runs with {meta['config']}." if meta.get("config") else "")
             + (f" The baseline's runs with {meta['baseline_config']}." if meta.get("baseline_config") else "")
             + (f" {meta['note']}" if meta.get("note") else ""), ""]
    for size, limit in meta["limits"].items():
        rates = ", ".join(f"P={k}: {v:.0f}" for k, v in limit["rate"].items())
        lines.append(f"- {size}: one update {limit['flops'] / 1e6:.1f} MFLOP per member; env step "
                     f"{limit['env_step_s'] * 1e6:.0f} us; matmul GFLOP/s {rates}.")
    lines += ["", "| size | P | steady seed-steps/s | whole seed-steps/s | "
              + ("baseline steady | x baseline | " if base else "") + "limit seed-steps/s | of limit |",
              "|---|---:|---:|---:|" + ("---:|---:|" if base else "") + "---:|---:|"]
    for r in rows:
        if "sb3_whole" in r:
            continue
        steady = _med(r["new_steady"])
        cells = [r["size"], str(r["P"]), f"{steady:.0f}", f"{_med(r['new_whole']):.0f}"]
        if base:
            ratios = ", ".join(f"{x:.2f}" for x in r["ratio"])
            cells += [f"{_med(r['base_steady']):.0f}", f"{_med(r['ratio']):.2f} [{ratios}]"]
        cells += [f"{r['limit']:.0f}", f"{steady / r['limit']:.0%}"]
        lines.append("| " + " | ".join(cells) + " |")
    for size, by_pop in meta.get("profiles", {}).items():
        for pop, prof in by_pop.items():
            lines += ["", f"Where a population update's time goes ({size}, P={pop}, this tree; `torch.profiler`, "
                      f"self CPU time, {prof['total_us_per_update'] / 1e3:.1f} ms per update under the profiler):", "",
                      "| operator | share | calls per update | us per call |", "|---|---:|---:|---:|"]
            lines += [f"| `{t['name']}` | {t['share']:.1%} | {t['calls_per_update']:.0f} | {t['us_per_call']:.0f} |"
                      for t in prof["top"]]
    sb3 = [r for r in rows if "sb3_whole" in r]
    if sb3:
        lines += ["", "stable-baselines3 SAC, one process, same network, batch and warm-up (whole `learn()`): "
                  + "; ".join(f"{r['size']}: {r['sb3_whole'][0]:.0f} steps/s" for r in sb3) + "."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
