"""Benchmark of ``ace_plug.sb3.ACESAC`` against stable-baselines3's ``SAC`` (issue 8).

Two measurements, both side by side in ONE process (the machine is shared and noisy:
only ratios measured this way mean anything):

1. **Steps per second.** One ``SAC`` and one ``ACESAC`` (both plug-ins on) at SB3's
   defaults (256x2 networks, batch 256, one update per step) on HalfCheetah-v5, after the
   same random warm-up; then ``--rounds`` windows of ``--window`` training steps each, the
   two models alternating window by window (SAC, ACE, SAC, ACE, ...). ACE's refit and reset
   schedules are scaled so that **every window contains one causal refit on a full
   D_c of 10,000 transitions and one soft reset** (the paper refits every 10,000 steps and
   resets every 200,000 updates, so this overstates ACE's cost). Target: ACE < 5% slower.
2. **Returns on HalfCheetah-v5** at a CPU-sized budget, ``--seeds`` seeds, ``SAC`` and
   ``ACESAC`` at the same settings and seeds; evaluation: mean return of
   ``--eval-episodes`` deterministic episodes at the end (SB3's ``evaluate_policy``). The
   ACE schedules are scaled to the budget (N_c = I = budget / 5, reset every budget / 2.5
   updates) so that refits and resets do happen; a few thousand steps are far from the
   paper's 1-3 million, so this checks that ACE trains like SAC, not the paper's gains.

Usage::

    python benchmarks/bench_sb3.py                        # defaults, about 15 minutes on 2 cores
    python benchmarks/bench_sb3.py --rounds 3 --window 500 --steps 3000 --seeds 0   # a quick look

Writes ``benchmarks/results/sb3.md`` and ``sb3.json``.

3. **The SB3 family** (``--family``, issue 15): env steps per second of every wrapped
   algorithm against the unwrapped one, side by side in one process, interleaved windows
   (A B A B ...), small networks: ``ACESAC`` / SAC, ``ACETQC`` / TQC, ``ACECrossQ`` /
   CrossQ, ``ACETD3`` / TD3 and ``ACEDDPG`` / DDPG (both with Gaussian noise of std 0.1:
   ``CausalActionNoise`` against SB3's ``NormalActionNoise``), and TD3 + ``ACECallback`` /
   TD3. Two rows per pair: ``no refit`` (causal interval 10^9: the refit cost is excluded;
   D_c is still fed and one soft reset falls in every window) and ``refit`` (one causal
   refit on a D_c of ``--family-sample`` transitions and one soft reset in every window).
   Writes ``benchmarks/results/sb3_family.md`` and ``sb3_family.json`` (``sb3.md`` keeps
   the SAC measurements above)::

       python benchmarks/bench_sb3.py --family --env Pendulum-v1 --rounds 3 --window 200
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sb3_contrib import TQC, CrossQ  # noqa: E402
from stable_baselines3 import DDPG, SAC, TD3  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.noise import NormalActionNoise  # noqa: E402

from ace_plug.sb3 import ACESAC, ACECallback, CausalActionNoise, ace  # noqa: E402
from integrations.common.envs import make_env  # noqa: E402

ENV = "HalfCheetah-v5"
RESULTS = ROOT / "benchmarks" / "results"


def _models(seed: int, causal_every: int, sample_size: int, reset_every: int, net: list[int], batch: int,
            learning_starts: int) -> dict[str, SAC]:
    """A SAC and an ACESAC with identical SB3 settings and scaled ACE schedules."""
    kw: dict[str, Any] = dict(
        learning_starts=learning_starts, batch_size=batch, policy_kwargs={"net_arch": net}, seed=seed, device="cpu",
    )
    return {
        "SAC": SAC("MlpPolicy", make_env(ENV, seed), **kw),
        "ACESAC": ACESAC(
            "MlpPolicy", make_env(ENV, seed), causal_sample_size=sample_size,
            causal_interval=causal_every, causal_options={"warmup": min(causal_every, sample_size)}, reset_interval=reset_every, reset_start=reset_every, **kw,
        ),
    }


def throughput(rounds: int, window: int, warmup: int) -> dict[str, Any]:
    """Interleaved training windows; steps per second of each model per window."""
    models = _models(0, window, 10_000, window, [256, 256], 256, learning_starts=1_000)
    for model in models.values():  # random warm-up plus a little training, not timed
        model.learn(warmup, reset_num_timesteps=True)
    per_window: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(window, reset_num_timesteps=False)
            per_window[name].append(window / (time.perf_counter() - start))
    ace = models["ACESAC"]
    assert isinstance(ace, ACESAC) and ace.causal_tracker is not None and ace.ace_reset is not None
    out = {
        "window_steps": window, "rounds": rounds, "warmup_steps": warmup,
        "steps_per_s": per_window,
        "median_steps_per_s": {k: statistics.median(v) for k, v in per_window.items()},
        "causal_fits": len(ace.causal_tracker.history), "soft_resets": len(ace.ace_reset.history),
        "fit_seconds": [round(h.seconds, 4) for h in ace.causal_tracker.history],
    }
    # ratio per round (the two windows of a round are next to each other in time)
    ratios = [a / s for a, s in zip(per_window["ACESAC"], per_window["SAC"], strict=True)]
    out["ratio_per_round"] = ratios
    out["median_ratio"] = statistics.median(ratios)
    for m in models.values():
        m.env.close()
    ace.close()
    return out


def returns(seeds: Sequence[int], steps: int, eval_episodes: int, net: list[int], batch: int) -> dict[str, Any]:
    scale = max(steps // 5, 1)
    table: dict[str, dict[int, float]] = {"SAC": {}, "ACESAC": {}}
    seconds: dict[str, dict[int, float]] = {"SAC": {}, "ACESAC": {}}
    weights: dict[int, list[float]] = {}
    resets: dict[int, list[float]] = {}
    for seed in seeds:
        models = _models(seed, scale, scale, 2 * scale, net, batch, learning_starts=min(1_000, steps // 5))
        ace = models["ACESAC"]
        assert isinstance(ace, ACESAC)
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(steps)
            seconds[name][seed] = time.perf_counter() - start
            mean, _ = evaluate_policy(model, Monitor(make_env(ENV, seed + 10_000)), n_eval_episodes=eval_episodes, deterministic=True)
            table[name][seed] = float(mean)
            print(f"  seed {seed} {name}: return {mean:.1f} ({seconds[name][seed]:.0f} s)", flush=True)
            model.env.close()
        weights[seed] = ace.actor.causal_weights.tolist()
        resets[seed] = [round(e.eta, 4) for e in ace.ace_reset.history]  # type: ignore[union-attr]
        ace.close()
    summary = {k: {"mean": float(np.mean(list(v.values()))), "std": float(np.std(list(v.values())))} for k, v in table.items()}
    return {
        "steps": steps, "seeds": list(seeds), "eval_episodes": eval_episodes, "net_arch": net, "batch_size": batch,
        "causal_sample_size_and_interval": scale, "reset_interval": scale * 2,
        "returns": table, "summary": summary, "train_seconds": seconds,
        "final_causal_weights": weights, "reset_etas": resets,
    }


def write(results: dict[str, Any]) -> str:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sb3.json").write_text(json.dumps(results, indent=2, default=float))
    tp, rt = results.get("throughput"), results.get("returns")
    lines = [
        "# ACESAC vs stable-baselines3 SAC (benchmarks/bench_sb3.py)", "",
        f"Machine: {results['machine']}; torch threads {results['threads']}; "
        f"load average at start {results['load_average']}. Command: `{results['command']}`.", "",
    ]
    if tp:
        med = tp["median_steps_per_s"]
        lines += [
            f"## Steps per second, HalfCheetah-v5, SB3 defaults (256x2, batch 256), {tp['rounds']} interleaved windows "
            f"of {tp['window_steps']} steps", "",
            "Each ACESAC window holds one causal refit (reward-row, D_c of up to 10,000) and one soft reset "
            f"({tp['causal_fits']} fits, {tp['soft_resets']} resets in all): a far denser schedule than the paper's.", "",
            "| | SAC | ACESAC | ACESAC / SAC |", "|---|---:|---:|---:|",
            f"| median steps/s | {med['SAC']:.1f} | {med['ACESAC']:.1f} | {tp['median_ratio']:.3f} |",
        ]
        for i, (s, a, r) in enumerate(zip(tp["steps_per_s"]["SAC"], tp["steps_per_s"]["ACESAC"], tp["ratio_per_round"], strict=True)):
            lines.append(f"| round {i + 1} | {s:.1f} | {a:.1f} | {r:.3f} |")
        slower = (1 - tp["median_ratio"]) * 100
        verdict = "meets" if slower < 5 else "misses"
        lines += ["", f"Slowdown of ACESAC: {slower:+.1f}% (median of the per-round ratios; negative = faster, "
                  f"i.e. within the machine's noise); it {verdict} the target of < 5%.", ""]
    if rt:
        lines += [
            f"## Returns, HalfCheetah-v5, {rt['steps']} steps, seeds {rt['seeds']}, net {rt['net_arch']}, "
            f"batch {rt['batch_size']}", "",
            f"ACE schedules scaled to the budget: N_c = I = {rt['causal_sample_size_and_interval']}, soft reset every "
            f"{rt['reset_interval']} updates. Mean of {rt['eval_episodes']} deterministic evaluation episodes.", "",
            "| seed | SAC | ACESAC | ACESAC final weights | reset etas |", "|---:|---:|---:|---|---|",
        ]
        for seed in rt["seeds"]:
            w = ", ".join(f"{x:.2f}" for x in rt["final_causal_weights"][seed])
            lines.append(
                f"| {seed} | {rt['returns']['SAC'][seed]:.1f} | {rt['returns']['ACESAC'][seed]:.1f} | {w} | "
                f"{rt['reset_etas'][seed]} |"
            )
        s, a = rt["summary"]["SAC"], rt["summary"]["ACESAC"]
        lines += [f"| mean +- std | {s['mean']:.1f} +- {s['std']:.1f} | {a['mean']:.1f} +- {a['std']:.1f} | | |", ""]
    text = "\n".join(lines)
    (RESULTS / "sb3.md").write_text(text)
    return text


def _family_pair(algo: type, env_id: str, net: list[int], batch: int, refit: bool, window: int,
                 sample: int, callback: bool) -> tuple[Any, Any, ACECallback | None]:
    """(unwrapped, wrapped, callback or None) with the same SB3 settings and seed."""
    dim = int(np.prod(make_env(env_id, 0).action_space.shape))
    arch: Any = {"pi": net, "qf": net} if algo is CrossQ else net
    kw: dict[str, Any] = dict(learning_starts=100, batch_size=batch, policy_kwargs={"net_arch": arch}, seed=0,
                              device="cpu")
    ace_kw: dict[str, Any] = dict(causal_sample_size=sample, causal_interval=window if refit else 10**9,
                                  causal_options={"warmup": min(window, sample), "background": False},
                                  reset_interval=window, reset_start=window)
    noisy = algo in (TD3, DDPG)
    base_noise = {"action_noise": NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))} if noisy else {}
    base = algo("MlpPolicy", make_env(env_id, 0), **base_noise, **kw)
    if callback:
        return base, algo("MlpPolicy", make_env(env_id, 0), **base_noise, **kw), ACECallback(**ace_kw)
    ace_noise = {"action_noise": CausalActionNoise(np.zeros(dim), 0.1)} if noisy else {}
    return base, ace(algo)("MlpPolicy", make_env(env_id, 0), **ace_noise, **ace_kw, **kw), None


def family_throughput(env_id: str, rounds: int, window: int, warmup: int, net: list[int], batch: int,
                      sample: int) -> dict[str, Any]:
    """Interleaved windows (unwrapped, wrapped, unwrapped, ...) of every family pair."""
    rows: list[dict[str, Any]] = []
    pairs = [(SAC, False), (TQC, False), (CrossQ, False), (TD3, False), (DDPG, False), (TD3, True)]
    for algo, use_callback in pairs:
        for refit in (False, True):
            base, wrapped, cb = _family_pair(algo, env_id, net, batch, refit, window, sample, use_callback)
            name = f"{algo.__name__} + ACECallback" if use_callback else f"ACE{algo.__name__}"
            for model, c in ((base, None), (wrapped, cb)):
                model.learn(warmup, callback=c)  # random steps and a little training, not timed
            sps: dict[str, list[float]] = {"base": [], "ace": []}
            for _ in range(rounds):
                for key, model, c in (("base", base, None), ("ace", wrapped, cb)):
                    start = time.perf_counter()
                    model.learn(window, callback=c, reset_num_timesteps=False)
                    sps[key].append(window / (time.perf_counter() - start))
            ace_obj = cb.ace if cb is not None else wrapped.ace
            ratios = [a / b for a, b in zip(sps["ace"], sps["base"], strict=True)]
            rows.append({
                "wrapped": name, "unwrapped": algo.__name__, "refit": refit, "steps_per_s": sps,
                "median_base": statistics.median(sps["base"]), "median_ace": statistics.median(sps["ace"]),
                "ratio_per_round": ratios, "median_ratio": statistics.median(ratios),
                "causal_fits": len(ace_obj.causal_tracker.history), "resets": len(ace_obj.ace_reset.history),
            })
            print(f"  {name:22s} refit={refit!s:5s} {rows[-1]['median_base']:7.1f} vs {rows[-1]['median_ace']:7.1f}"
                  f" steps/s, ratio {rows[-1]['median_ratio']:.3f}", flush=True)
            for model in (base, wrapped):
                model.env.close()
            ace_obj.close()
    return {"env": env_id, "rounds": rounds, "window_steps": window, "warmup_steps": warmup, "net_arch": net,
            "batch_size": batch, "causal_sample_size": sample, "rows": rows}


def write_family(results: dict[str, Any]) -> str:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sb3_family.json").write_text(json.dumps(results, indent=2, default=float))
    fam = results["family"]
    lines = [
        "# ACE on the stable-baselines3 family: env steps per second (benchmarks/bench_sb3.py --family)", "",
        f"Machine: {results['machine']}; torch threads {results['threads']}; load average at start "
        f"{results['load_average']}, at the end {results['load_average_end']}. Command: `{results['command']}`.", "",
        f"{fam['env']}, networks {fam['net_arch']}, batch {fam['batch_size']}, one update per step; "
        f"{fam['rounds']} interleaved windows of {fam['window_steps']} steps per model (unwrapped, wrapped, "
        f"unwrapped, ...) after {fam['warmup_steps']} untimed steps. The soft reset is due every "
        f"{fam['window_steps']} actor updates (one per window for SAC, TQC, DDPG; TD3 and CrossQ update the "
        "actor every 2nd and 3rd step, so fewer: see the resets column). `refit` rows also refit the causal "
        f"weights once per window (reward-row, D_c of up to {fam['causal_sample_size']}); `no refit` rows "
        "exclude the refit cost (causal interval 10^9; D_c is still fed; their one fit is the first, in the "
        "untimed warm-up). TD3/DDPG: Gaussian noise 0.1, `CausalActionNoise` in the wrapped one. Ratio: "
        "median of the per-round ratios wrapped / unwrapped (above 1: the wrapped one was faster).", "",
        "| wrapped | unwrapped | refit | unwrapped steps/s | wrapped steps/s | ratio | slowdown | fits | resets |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in fam["rows"]:
        lines.append(
            f"| {r['wrapped']} | {r['unwrapped']} | {'refit' if r['refit'] else 'no refit'} | {r['median_base']:.1f} | "
            f"{r['median_ace']:.1f} | {r['median_ratio']:.3f} | {(1 - r['median_ratio']) * 100:+.1f}% | "
            f"{r['causal_fits']} | {r['resets']} |"
        )
    lines += ["", "Target: wrapped no more than 5% slower. On a loaded machine single windows are noisy (per-round "
              "ratios in sb3_family.json; a ratio far from 1 either way is the load changing, not ACE): rerun on "
              "a quiet machine for a figure to cite.", ""]
    text = "\n".join(lines)
    (RESULTS / "sb3_family.md").write_text(text)
    return text


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=6, help="interleaved throughput windows per model")
    p.add_argument("--window", type=int, default=500, help="training steps per throughput window")
    p.add_argument("--warmup", type=int, default=1_500, help="untimed steps before the windows (1,000 random)")
    p.add_argument("--steps", type=int, default=12_000, help="training steps per returns run")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--net", type=int, nargs="+", default=[128, 128], help="hidden sizes for the returns runs")
    p.add_argument("--batch", type=int, default=128, help="batch size for the returns runs")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--skip", choices=["throughput", "returns"], default=None)
    p.add_argument("--family", action="store_true", help="only the SB3-family throughput table (sb3_family.md)")
    p.add_argument("--env", default="Pendulum-v1", help="--family: environment")
    p.add_argument("--family-net", type=int, nargs="+", default=[64, 64], help="--family: hidden sizes")
    p.add_argument("--family-batch", type=int, default=64, help="--family: batch size")
    p.add_argument("--family-sample", type=int, default=1_000, help="--family: N_c of the refit rows")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    results: dict[str, Any] = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": args.threads, "load_average": [round(x, 1) for x in os.getloadavg()],
        "command": "python benchmarks/bench_sb3.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "torch": torch.__version__,
    }
    start = time.perf_counter()
    if args.family:
        results["family"] = family_throughput(args.env, args.rounds, args.window, args.warmup, args.family_net,
                                              args.family_batch, args.family_sample)
        results["wall_seconds"] = time.perf_counter() - start
        results["load_average_end"] = [round(x, 1) for x in os.getloadavg()]
        print(write_family(results))
        return results
    if args.skip != "throughput":
        print("throughput ...", flush=True)
        results["throughput"] = throughput(args.rounds, args.window, args.warmup)
    if args.skip != "returns":
        print("returns ...", flush=True)
        results["returns"] = returns(args.seeds, args.steps, args.eval_episodes, args.net, args.batch)
    results["wall_seconds"] = time.perf_counter() - start
    print(write(results))
    return results


if __name__ == "__main__":
    main()
