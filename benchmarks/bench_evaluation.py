"""What evaluating a population's members together saves, and what a whole long run costs
with its evaluations.

A run evaluates every ``eval_every`` steps (default 10,000) with ``eval_episodes``
deterministic episodes (default 10): on HalfCheetah-v5 that is 10,000 evaluation steps per
10,000 training steps, as many environment steps as training takes. A population used to
evaluate its members one after the other, one forward pass of one observation per member
and step; :func:`integrations.common.runtime.evaluation.evaluate_together` steps all members' evaluation
environments in lockstep and acts for all of them in one batched pass
(:meth:`integrations.common.population.Population.act_deterministic`).

For each population size ``P`` this times, on HalfCheetah-v5 with one torch thread, the
members' evaluations both ways, alternating which goes first, checks they return the same
evaluations (up to the batched kernels' rounding), and reports evaluation seed-steps per
second, their ratio and the floor: ``P`` bare environment steps through our wrappers plus
nothing else. The networks are the members' initial ones (an evaluation's cost does not
depend on the weights; HalfCheetah's episodes always last 1,000 steps).

Then the cost of a whole run: ``--train-rate`` (a steady training rate in seed-steps per
second from ``benchmarks/results/population_64x2.md``, P = 8) plus the evaluations at the
default cadence gives the hours of a 1M-step run of 8 seeds.

Usage::

    python benchmarks/bench_evaluation.py                 # about 3 minutes
    python benchmarks/bench_evaluation.py --quick         # seconds, to a temp folder

Writes ``benchmarks/results/evaluation.md`` and ``evaluation.json`` (``--out`` stem).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from integrations.common import loop  # noqa: E402
from integrations.common.population import Population, member_configs  # noqa: E402
from integrations.common.precision import cpu_model  # noqa: E402
from integrations.sac_ace import SACAgent, SACConfig, build_run  # noqa: E402


def _population(p: int, hidden: int, out: str) -> tuple[Population | None, list[Any], list[Any]]:
    cfg = SACConfig(env="HalfCheetah-v5", algo="ace", hidden=hidden, population=p, seed=0, out=out,
                    progress=False, threads=1)
    built = []
    for mc in member_configs(cfg) if p > 1 else [cfg]:
        loop.seed_everything(mc.seed)
        built.append(build_run(SACAgent, mc))
    agents = [b[0] for b in built]
    pop = None
    if p > 1:
        pop = Population(agents, [b[3] for b in built], networks=SACAgent.NETWORKS, scalars=SACAgent.SCALARS,
                         counters=SACAgent.COUNTERS, seeds=[c.seed for c in member_configs(cfg)])
    return pop, agents, [b[2] for b in built]


def _time(fn: Any) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def env_step_seconds(steps: int = 2000) -> float:
    """One HalfCheetah-v5 step through our wrappers (random actions), seconds."""
    from integrations.common.envs import make_env

    env = make_env("HalfCheetah-v5", seed=0)
    env.reset(seed=0)
    actions = [env.action_space.sample() for _ in range(steps)]
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    dt = (time.perf_counter() - t0) / steps
    env.close()
    return dt


def time_population(p: int, hidden: int, episodes: int, rounds: int, env_step: float, tmp: str) -> dict[str, Any]:
    """One table row: ``P`` members' evaluations one by one and together, alternating."""
    pop, agents, eval_envs = _population(p, hidden, tmp)
    seeds = [10_000 + k for k in range(p)]

    def one_by_one() -> list[dict[str, float]]:
        return [loop.evaluate(a, e, episodes, s) for a, e, s in zip(agents, eval_envs, seeds, strict=True)]

    def together() -> list[dict[str, float]]:
        assert pop is not None
        return loop.evaluate_together(pop.act_deterministic, eval_envs, episodes, seeds)

    times: dict[str, list[float]] = {"alone": [], "together": []}
    diffs = []
    for r in range(rounds):
        order = [("alone", one_by_one)] + ([("together", together)] if pop is not None else [])
        results: dict[str, Any] = {}
        for name, fn in order[::-1] if r % 2 else order:
            dt, results[name] = _time(fn)
            times[name].append(dt)
        if "together" in results:
            diffs.append(max(abs(a["return_mean"] - b["return_mean"]) / max(abs(a["return_mean"]), 1.0)
                             for a, b in zip(results["alone"], results["together"], strict=True)))
    for env in eval_envs:
        env.close()
    steps = sum(e["length_mean"] * episodes for e in results["alone"])
    alone = steps / statistics.median(times["alone"])
    tog = steps / statistics.median(times["together"]) if times["together"] else alone
    print(f"P={p}: alone {alone:.0f}, together {tog:.0f} seed-steps/s ({tog / alone:.2f}x), "
          f"{100 * tog * env_step:.0f}% of the env floor", flush=True)
    return {"P": p, "alone_seed_steps_per_s": alone, "together_seed_steps_per_s": tog, "ratio": tog / alone,
            "env_floor_seed_steps_per_s": 1.0 / env_step, "of_floor": tog * env_step,
            "max_rel_return_diff": max(diffs) if diffs else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pops", type=int, nargs="+", default=[1, 4, 8, 16])
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=2, help="evaluation episodes timed per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--train-rate", type=float, default=None,
                    help="steady training seed-steps/s of P = 8 for the whole-run estimate "
                         "(default: read from benchmarks/results/population_64x2.json)")
    ap.add_argument("--quick", action="store_true", help="P = 2, 1 episode, 1 round, to a temp folder")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "evaluation")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.pops, args.episodes, args.rounds = [2], 1, 1
        args.out = Path(tempfile.mkdtemp()) / "evaluation"
    load_before = os.getloadavg()
    env_step = env_step_seconds(200 if args.quick else 3000)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [time_population(p, args.hidden, args.episodes, args.rounds, env_step, tmp) for p in args.pops]
    train_rate = args.train_rate
    if train_rate is None:
        path = ROOT / "benchmarks" / "results" / "population_64x2.json"
        data = json.loads(path.read_text()) if path.is_file() else {}
        train_rate = _p8_rate(data)
    estimate = None
    by_p = {r["P"]: r for r in rows}
    if train_rate and 8 in by_p:
        steps, seeds, evals_per_step = 1_000_000, 8, 1.0  # eval_every 10,000, 10 episodes of 1,000 steps
        train_h = steps * seeds / train_rate / 3600
        alone_h = steps * seeds * evals_per_step / by_p[8]["alone_seed_steps_per_s"] / 3600
        tog_h = steps * seeds * evals_per_step / by_p[8]["together_seed_steps_per_s"] / 3600
        estimate = {"train_rate": train_rate, "train_h": train_h, "eval_alone_h": alone_h, "eval_together_h": tog_h,
                    "total_alone_h": train_h + alone_h, "total_together_h": train_h + tog_h}
    load_after = os.getloadavg()
    result = {"rows": rows, "estimate": estimate, "env_step_us": env_step * 1e6, "episodes": args.episodes,
              "rounds": args.rounds, "hidden": args.hidden, "load_before": load_before, "load_after": load_after,
              "machine": platform.processor() or platform.machine(), "cpu": cpu_model(), "torch": torch.__version__,
              "date": time.strftime("%Y-%m-%d %H:%M")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    args.out.with_suffix(".md").write_text(_markdown(result))
    print(_markdown(result))


def _p8_rate(data: dict[str, Any]) -> float | None:
    """P = 8's median steady seed-steps/s of this tree in a population benchmark's JSON."""
    rates = [x for r in data.get("rows", []) if r.get("P") == 8 and r.get("size") == "64x2/128"
             for x in r.get("new_steady", [])]
    return statistics.median(rates) if rates else None


def _markdown(r: dict[str, Any]) -> str:
    lines = [
        "# Evaluating a population's members together",
        "",
        f"`benchmarks/bench_evaluation.py`, {r['date']}, {r['cpu']}, torch {r['torch']}, one thread; "
        f"HalfCheetah-v5, {r['hidden']}x2 networks, {r['episodes']} episodes per member and round, "
        f"median of {r['rounds']} alternating rounds. Load average before {r['load_before'][0]:.2f}, "
        f"after {r['load_after'][0]:.2f}. One environment step through our wrappers: {r['env_step_us']:.0f} us.",
        "",
        "| P | one by one (seed-steps/s) | together (seed-steps/s) | ratio | of the env-step floor | "
        "largest relative return difference |",
        "|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        lines.append(f"| {row['P']} | {row['alone_seed_steps_per_s']:.0f} | {row['together_seed_steps_per_s']:.0f} | "
                     f"{row['ratio']:.2f}x | {100 * row['of_floor']:.0f}% | {row['max_rel_return_diff']:.1e} |")
    e = r.get("estimate")
    if e:
        lines += [
            "",
            f"**A 1M-step HalfCheetah-v5 run of 8 seeds (P = 8, 64x2)** with the default evaluations (10 episodes "
            f"every 10,000 steps, as many evaluation steps as training steps): training at "
            f"{e['train_rate']:.0f} seed-steps/s (P = 8's median in `population_64x2.md`, measured at another time) takes "
            f"{e['train_h']:.2f} h; the evaluations add {e['eval_alone_h']:.2f} h one by one, "
            f"{e['eval_together_h']:.2f} h together: **{e['total_together_h']:.2f} h** in all "
            f"(was {e['total_alone_h']:.2f} h).",
        ]
    lines += ["", "The last column compares each member's mean return between the two ways (the fused networks' "
              "batched kernels may sum in another order; 0 means equal to the last bit).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
