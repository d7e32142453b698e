"""Benchmark of the causal-weight estimators and of the tracker's cost in a stepping loop.

1. Fit time and error against the known effects of :mod:`ace_plug.synthetic`, for
   n = 10,000 transitions and d = 24, 44, 68 variables (the sizes of HalfCheetah
   17 + 6 + 1, Meta-World 39 + 4 + 1 and Adroit door 39 + 28 + 1), for each estimator.
   Target: ``reward-row`` >= 100x faster than ``lingam.DirectLiNGAM`` at d = 44 with equal
   or better error.
2. The per-step overhead of ``CausalWeightTracker`` on HalfCheetah-v5 with the paper's
   N_c = I = 10,000, refits included (target < 5 %).
3. The longest pause a background DirectLiNGAM fit causes in the stepping loop (and,
   for contrast, the pause of the same fit run synchronously).
4. ``--parts import``: start-up cost of the default estimator. Fresh interpreters that
   import ace_plug and run one reward-row fit on 10,000 x (17 + 6 + 1), against the same
   with the old code path (``lingam.utils.predict_adaptive_lasso``, which pulls in
   scikit-learn, pandas, statsmodels, matplotlib, semopy, pygam and graphviz) and against
   ``import ace_plug`` alone: wall time, time of the fit including its lazy imports, and
   peak RSS. The background worker is such a fresh interpreter too.
   Results: ``results/bench_causal_import.{json,md}``.
5. ``--parts wrappers``: per-step cost of ``CausalWeightTracker`` on HalfCheetah-v5 against
   ``VectorCausalWeightTracker`` on a ``SyncVectorEnv`` of one HalfCheetah-v5, each over its
   own bare env, side by side in alternating blocks (N_c = I = 10,000, refits included).
   Results: ``results/bench_causal_wrappers[_quick].{json,md}``.

Run:  python benchmarks/bench_causal.py            (several minutes on 2 CPU cores)
      python benchmarks/bench_causal.py --quick    (about a minute)
      python benchmarks/bench_causal.py --parts import,wrappers [--quick]
Results: benchmarks/results/bench_causal[_quick].{json,md} (parts 1-3), and the files above.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ace_plug import CausalWeightTracker, VectorCausalWeightTracker, fit_action_effects
from ace_plug.synthetic import synthetic_transitions

SIZES = {24: (17, 6), 44: (39, 4), 68: (39, 28)}  # d -> (state dim, action dim)
RESULTS = Path(__file__).resolve().parent / "results"


def bench_estimators(n: int, dims: list[int], methods: list[str], skip: set[tuple[str, int]]) -> list[dict[str, Any]]:
    rows = []
    for d in dims:
        S, A = SIZES[d]
        s, a, r, true = synthetic_transitions(n, S, A, seed=d)
        for method in methods:
            if (method, d) in skip:
                continue
            repeats = 3 if method == "reward-row" else 1
            times, fit = [], None
            for _ in range(repeats):
                start = time.perf_counter()
                fit = fit_action_effects(s, a, r, method=method)
                times.append(time.perf_counter() - start)
            assert fit is not None
            err = fit.effects - true
            effective = true != 0
            rows.append(
                {
                    "d": d, "state_dim": S, "action_dim": A, "n": n, "method": method,
                    "seconds": min(times),
                    "max_abs_error": float(np.abs(err).max()),
                    "rmse": float(np.sqrt(np.mean(err**2))),
                    "support_recovered": bool(
                        (np.abs(fit.effects[effective]) > 0.1).all() and (np.abs(fit.effects[~effective]) < 0.1).all()
                    ),
                    "order_recovered": bool(
                        np.array_equal(np.argsort(-fit.effects[effective]), np.argsort(-true[effective]))
                    ),
                }
            )
            print(f"  d={d:3d} {method:13s} {rows[-1]['seconds']:8.3f} s  max|err|={rows[-1]['max_abs_error']:.4f}", flush=True)
    return rows


def _cheetah(wrap: dict[str, Any] | None) -> Any:
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5")
    if wrap is not None:
        env = CausalWeightTracker(env, **wrap)
    env.reset(seed=0)
    return env


def _steps(env: Any, actions: np.ndarray) -> float:
    clock = time.perf_counter
    start = clock()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return clock() - start


def bench_overhead(steps: int, block: int = 500, background: bool = False) -> dict[str, Any]:
    """Plain and wrapped HalfCheetah-v5 stepped in alternating blocks of ``block`` steps.

    Alternating short blocks in one process makes the drifts of a shared machine hit
    both alike; the overhead is the ratio of the summed times, refits included.
    """
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 6))
    plain = _cheetah(None)
    wrapped = _cheetah(
        {"sample_size": 10_000, "interval": 10_000, "method": "reward-row", "background": background}
    )
    tracker = wrapped.get_wrapper_attr("tracker")
    t_plain, t_wrapped = [], []
    for i in range(0, steps, block):
        chunk = actions[i : i + block]
        if (i // block) % 2:  # alternate which goes first
            t_wrapped.append(_steps(wrapped, chunk))
            t_plain.append(_steps(plain, chunk))
        else:
            t_plain.append(_steps(plain, chunk))
            t_wrapped.append(_steps(wrapped, chunk))
    tracker.wait(60)
    fits = [h.seconds for h in tracker.history]
    plain.close()
    wrapped.close()
    p, w = float(np.sum(t_plain)), float(np.sum(t_wrapped))
    diff = np.asarray(t_wrapped) - np.asarray(t_plain)
    result = {
        "background": background, "steps": steps, "block": block, "refits": len(fits), "refit_seconds": fits,
        "plain_seconds": p, "wrapped_seconds": w,
        "plain_steps_per_second": steps / p,
        "overhead_percent": 100.0 * (w / p - 1.0),
        "overhead_us_per_step": 1e6 * (w - p) / steps,
        "median_block_overhead_us_per_step": 1e6 * float(np.median(diff)) / block,
        "refits_us_per_step": 0.0 if background else 1e6 * float(np.sum(fits)) / steps,
    }
    print(
        f"  plain {p:.2f} s, wrapped {w:.2f} s ({len(fits)} refits, {np.sum(fits):.2f} s): overhead "
        f"{result['overhead_percent']:.2f} % ({result['overhead_us_per_step']:.1f} us/step; median block "
        f"{result['median_block_overhead_us_per_step']:.1f} us/step without refits)", flush=True,
    )
    return result


def bench_pause(sample_size: int, max_seconds: float = 900.0) -> dict[str, Any]:
    """Step HalfCheetah while a background DirectLiNGAM fit runs; time every step.

    Steps go on until the fit has landed and 1,000 more steps ran (or ``max_seconds``).
    """
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (100_000, 6))
    import gymnasium as gym

    env = CausalWeightTracker(
        gym.make("HalfCheetah-v5"), sample_size=sample_size, interval=10**9, method="directlingam",
        background=True,
    )
    env.reset(seed=0)
    tracker = env.get_wrapper_attr("tracker")
    durations, landed_at = [], None
    clock = time.perf_counter
    deadline = clock() + max_seconds
    t = 0
    while clock() < deadline:
        t0 = clock()
        _, _, terminated, truncated, _ = env.step(actions[t % len(actions)])
        if terminated or truncated:
            env.reset()
        durations.append(clock() - t0)
        t += 1
        if landed_at is None and tracker.history:
            landed_at = t
        if landed_at is not None and t >= landed_at + 1000:
            break
    env.close()
    dur = np.asarray(durations)
    before, during = dur[: sample_size - 1], dur[sample_size - 1 : (landed_at or len(dur))]
    rec = tracker.history[-1] if tracker.history else None
    obs, act, rew = tracker.buffer()
    start = time.perf_counter()
    fit_action_effects(obs, act, rew, method="directlingam")
    sync_seconds = time.perf_counter() - start
    result = {
        "sample_size": sample_size,
        "trigger_step_ms": 1e3 * float(dur[sample_size - 1]),
        "max_step_ms_during_fit": 1e3 * float(during.max()),
        "p99_step_ms_during_fit": 1e3 * float(np.percentile(during, 99)),
        "median_step_ms_during_fit": 1e3 * float(np.median(during)),
        "max_step_ms_before_fit": 1e3 * float(before.max()),
        "median_step_ms_before_fit": 1e3 * float(np.median(before)),
        "steps_while_fitting": int(len(during)),
        "fit_landed": rec is not None,
        "data_step": rec.step if rec else None,
        "applied_step": rec.applied_step if rec else None,
        "background_fit_seconds": rec.seconds if rec else None,
        "synchronous_fit_pause_seconds": sync_seconds,
    }
    print(
        f"  trigger step {result['trigger_step_ms']:.2f} ms, longest step while fitting "
        f"{result['max_step_ms_during_fit']:.2f} ms (before: {result['max_step_ms_before_fit']:.2f} ms); "
        f"a synchronous fit would pause {sync_seconds:.1f} s",
        flush=True,
    )
    return result


_IMPORT_SCRIPT = """
import resource, sys, time
t0 = time.perf_counter()
import numpy as np
import ace_plug
from ace_plug.synthetic import synthetic_transitions
t1 = time.perf_counter()
variant = sys.argv[1]
if variant != "import-only":
    s, a, r, _ = synthetic_transitions(10_000, 17, 6, seed=0)
    t2 = time.perf_counter()
    if variant == "before":  # the old reward-row path: lingam's adaptive lasso
        import warnings
        from lingam.utils import predict_adaptive_lasso
        X = np.column_stack([s, a, r])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            effects = predict_adaptive_lasso(X, list(range(23)), 23)[17:23]
    else:
        effects = ace_plug.fit_action_effects(s, a, r).effects
    t3 = time.perf_counter()
else:
    t2 = t3 = t1
heavy = [m for m in ("lingam", "sklearn", "pandas", "statsmodels", "matplotlib", "semopy", "pygam", "graphviz")
         if m in sys.modules]
status = dict(line.split(":", 1) for line in open("/proc/self/status") if ":" in line)
kb = lambda key: float(status[key].split()[0]) / 1024 if key in status else float("nan")
print(repr({"import_seconds": t1 - t0, "fit_seconds": t3 - t2,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_mb": kb("VmRSS"), "modules": heavy}))
"""

IMPORT_VARIANTS = {
    "import-only": "`import ace_plug` alone (numpy, torch, gymnasium)",
    "before": "before: `lingam.utils.predict_adaptive_lasso` (the old reward-row path)",
    "after": "after: `ace_plug.fit_action_effects(method='reward-row')`",
}


def bench_import(rounds: int = 5) -> dict[str, Any]:
    """Fresh interpreters, variants interleaved ``rounds`` times; medians per variant."""
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in IMPORT_VARIANTS}
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    for i in range(rounds):
        order = list(IMPORT_VARIANTS) if i % 2 == 0 else list(reversed(IMPORT_VARIANTS))
        for variant in order:
            start = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _IMPORT_SCRIPT, variant], capture_output=True,
                                 text=True, env=env, timeout=600, check=True)
            row = eval(out.stdout.strip().splitlines()[-1])  # our own printed dict
            row["wall_seconds"] = time.perf_counter() - start
            runs[variant].append(row)
    result: dict[str, Any] = {"rounds": rounds, "variants": {}}
    for variant, rows in runs.items():
        med = {k: float(np.median([r[k] for r in rows]))
               for k in ("wall_seconds", "import_seconds", "fit_seconds", "peak_rss_mb", "rss_mb")}
        result["variants"][variant] = {**med, "modules": rows[-1]["modules"], "runs": rows}
        print(f"  {variant:12s} wall {med['wall_seconds']:.2f} s, fit incl. imports {med['fit_seconds']:.2f} s, "
              f"peak RSS {med['peak_rss_mb']:.0f} MB, RSS at the end {med['rss_mb']:.0f} MB, {rows[-1]['modules']}", flush=True)
    return result


def _import_markdown(res: dict[str, Any]) -> str:
    v = res["import"]["variants"]
    lines = [
        "# bench_causal: start-up cost of the default reward-row fit",
        "",
        f"Machine: {res['machine']}; load average (1, 5, 15 min) at start "
        f"{', '.join(f'{x:.1f}' for x in res['load_average_at_start'])}, at end "
        f"{', '.join(f'{x:.1f}' for x in res['load_average_at_end'])} (a shared machine).",
        "",
        f"A fresh interpreter per run (as the background worker is), {res['import']['rounds']} interleaved "
        "rounds, medians. Each imports ace_plug, makes 10,000 synthetic transitions of HalfCheetah size "
        "(17 + 6 + 1 variables) and runs one reward-row fit. `python benchmarks/bench_causal.py --parts import`.",
        "",
        "| variant | process wall s | `import ace_plug` s | fit incl. its imports s | peak RSS MB | RSS at the end MB | heavy modules loaded |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for key, label in IMPORT_VARIANTS.items():
        row = v[key]
        lines.append(
            f"| {label} | {row['wall_seconds']:.2f} | {row['import_seconds']:.2f} | {row['fit_seconds']:.2f} | "
            f"{row['peak_rss_mb']:.0f} | {row['rss_mb']:.0f} | {', '.join(row['modules']) or '-'} |"
        )
    b, a, base = v["before"], v["after"], v["import-only"]
    lines += [
        "",
        f"The fit's own cost over `import ace_plug` alone: before {b['fit_seconds']:.2f} s and "
        f"{b['rss_mb'] - base['rss_mb']:.0f} MB more resident memory, after {a['fit_seconds']:.2f} s and "
        f"{a['rss_mb'] - base['rss_mb']:.0f} MB. Peak RSS (`ru_maxrss`) is set by the import of torch "
        "(a transient spike), so it hides the fit's share; the resident memory at the end shows it. "
        "scikit-learn still imports pandas by itself (sklearn/utils/fixes.py) when pandas is installed.",
        "",
    ]
    return "\n".join(lines)


class NullCheetah:
    """HalfCheetah-v5's spaces (17 / 6) and a step that costs next to nothing.

    Over it, a wrapper's time is nearly all its own: the cost that a loaded machine's
    noise on a 30-300 us MuJoCo step hides.
    """

    @staticmethod
    def make() -> Any:
        import gymnasium as gym

        class _Null(gym.Env[np.ndarray, np.ndarray]):
            observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float64)
            action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)

            def __init__(self) -> None:
                self._obs = np.zeros(17)
                self._t = 0

            def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
                super().reset(seed=seed)
                self._t = 0
                return self._obs.copy(), {}

            def step(self, action: np.ndarray) -> Any:
                self._t += 1
                self._obs[0] = self._t  # the reward varies, so refits are real fits
                return self._obs.copy(), float(action[0] + 0.01 * (self._t % 7)), False, self._t >= 1000, {}

        return gym.wrappers.PassiveEnvChecker(_Null()).env  # a bare env, no checker overhead


def _make(env_name: str) -> Any:
    import gymnasium as gym

    return NullCheetah.make() if env_name == "null" else gym.make(env_name)


def _single(env_name: str, wrap: dict[str, Any] | None) -> Any:
    env = _make(env_name)
    if wrap is not None:
        env = CausalWeightTracker(env, **wrap)
    env.reset(seed=0)
    return env


def _vector_cheetah(env_name: str, wrap: dict[str, Any] | None) -> Any:
    import gymnasium as gym

    envs: Any = gym.vector.SyncVectorEnv([lambda: _make(env_name)])
    if wrap is not None:
        envs = VectorCausalWeightTracker(envs, **wrap)
    envs.reset(seed=0)
    return envs


def _vector_steps(envs: Any, actions: np.ndarray) -> float:
    clock = time.perf_counter
    start = clock()
    for action in actions:
        envs.step(action[None])  # autoreset (NEXT_STEP) happens inside
    return clock() - start


def bench_wrappers(steps: int, env_name: str = "HalfCheetah-v5", block: int = 500) -> dict[str, Any]:
    """Single-env and one-env vector trackers, each over its bare env, in alternating blocks."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 6)).astype(np.float32)
    opts = {"sample_size": 10_000, "interval": 10_000, "method": "reward-row"}
    arms = {
        "plain": (_single(env_name, None), _steps),
        "single": (_single(env_name, dict(opts)), _steps),
        "vector-plain": (_vector_cheetah(env_name, None), _vector_steps),
        "vector": (_vector_cheetah(env_name, dict(opts)), _vector_steps),
    }
    times: dict[str, list[float]] = {k: [] for k in arms}
    for i in range(0, steps, block):
        chunk = actions[i : i + block]
        order = list(arms) if (i // block) % 2 == 0 else list(reversed(arms))
        for key in order:
            env, run = arms[key]
            times[key].append(run(env, chunk))
    trackers = {"single": arms["single"][0].get_wrapper_attr("tracker"), "vector": arms["vector"][0].tracker}
    refits = {k: [h.seconds for h in t.history] for k, t in trackers.items()}
    for env, _ in arms.values():
        env.close()
    tot = {k: float(np.sum(v)) for k, v in times.items()}
    result = {
        "env": env_name, "steps": steps, "block": block, "seconds": tot,
        "us_per_step": {k: 1e6 * v / steps for k, v in tot.items()},
        "single_overhead_us_per_step": 1e6 * (tot["single"] - tot["plain"]) / steps,
        "vector_overhead_us_per_step": 1e6 * (tot["vector"] - tot["vector-plain"]) / steps,
        "single_median_block_overhead_us_per_step":
            1e6 * float(np.median(np.subtract(times["single"], times["plain"]))) / block,
        "vector_median_block_overhead_us_per_step":
            1e6 * float(np.median(np.subtract(times["vector"], times["vector-plain"]))) / block,
        "refit_seconds": refits,
    }
    print(
        f"  {env_name}: per step: plain {result['us_per_step']['plain']:.1f} us, single tracker +"
        f"{result['single_overhead_us_per_step']:.1f} us; SyncVectorEnv(1) {result['us_per_step']['vector-plain']:.1f} us, "
        f"vector tracker +{result['vector_overhead_us_per_step']:.1f} us", flush=True,
    )
    return result


def _wrappers_markdown(res: dict[str, Any]) -> str:
    lines = [
        f"# bench_causal: single-env vs vector tracker cost per step{' (quick)' if res['quick'] else ''}",
        "",
        f"Machine: {res['machine']}; load average (1, 5, 15 min) at start "
        f"{', '.join(f'{x:.1f}' for x in res['load_average_at_start'])}, at end "
        f"{', '.join(f'{x:.1f}' for x in res['load_average_at_end'])} (a shared machine: absolute times "
        "scale with the load, compare the rows of one table).",
        "",
        "Random actions; each arm steps the same actions in alternating blocks (order reversed every "
        "block); N_c = I = 10,000, reward-row refits included. `null` is an env with HalfCheetah's "
        "spaces whose step costs next to nothing, so the wrapper's own cost is not lost in the noise of "
        "a MuJoCo step. `python benchmarks/bench_causal.py --parts wrappers"
        + (" --quick" if res["quick"] else "") + "`.",
        "",
        "| env | wrapper | bare env us/step | wrapped us/step | overhead us/step | median block overhead us/step | refits (s) |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for w in res["wrappers"]:
        us = w["us_per_step"]
        lines += [
            f"| {w['env']} | `CausalWeightTracker(env)` | {us['plain']:.1f} | {us['single']:.1f} | "
            f"{w['single_overhead_us_per_step']:.1f} | {w['single_median_block_overhead_us_per_step']:.1f} | "
            f"{', '.join(f'{x:.3f}' for x in w['refit_seconds']['single'])} |",
            f"| {w['env']} | `VectorCausalWeightTracker(SyncVectorEnv([env]))` | {us['vector-plain']:.1f} | "
            f"{us['vector']:.1f} | {w['vector_overhead_us_per_step']:.1f} | "
            f"{w['vector_median_block_overhead_us_per_step']:.1f} | "
            f"{', '.join(f'{x:.3f}' for x in w['refit_seconds']['vector'])} |",
        ]
    for w in res["wrappers"]:
        ratio = w["vector_overhead_us_per_step"] / w["single_overhead_us_per_step"] if w["single_overhead_us_per_step"] > 0 else float("nan")
        lines.append("")
        lines.append(f"{w['env']}: the vector tracker's overhead is {ratio:.1f}x the single-env tracker's.")
    lines.append("")
    return "\n".join(lines)


def _markdown(res: dict[str, Any]) -> str:
    lines = [
        f"# bench_causal results{' (quick)' if res['quick'] else ''}",
        "",
        f"Machine: {res['machine']}; load average (1, 5, 15 min) at start "
        f"{', '.join(f'{x:.1f}' for x in res.get('load_average_at_start', []))}, at end "
        f"{', '.join(f'{x:.1f}' for x in res.get('load_average_at_end', []))} "
        "(a shared machine: the other sessions' work slows and scatters every timing). Synthetic data: `ace_plug.synthetic` (known effects, "
        "uniform noise, actions depending on the state), n = "
        f"{res['estimators'][0]['n'] if res['estimators'] else '-'}.",
        "",
        "## Estimators: fit time and error against the true B_{a->r|s}",
        "",
        "| d (S+A+1) | method | seconds | max abs error | RMSE | support | order |",
        "|---|---|---:|---:|---:|:-:|:-:|",
    ]
    for row in res["estimators"]:
        lines.append(
            f"| {row['d']} ({row['state_dim']}+{row['action_dim']}+1) | {row['method']} | {row['seconds']:.3f} | "
            f"{row['max_abs_error']:.4f} | {row['rmse']:.4f} | {'yes' if row['support_recovered'] else 'no'} | "
            f"{'yes' if row['order_recovered'] else 'no'} |"
        )
    for d, sp in res["speedups"].items():
        lines.append("")
        lines.append(f"Speed-up of reward-row over DirectLiNGAM at d = {d}: **{sp:.0f}x**.")
    lines += [
        "",
        "## CausalWeightTracker overhead on HalfCheetah-v5 (N_c = I = 10,000, reward-row, refits included)",
        "",
        "| refits | steps | refits done | plain s | wrapped s | plain steps/s | overhead % | us/step "
        "| of which refits, us/step | median block, no refit, us/step |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for ov in res["overhead"]:
        lines.append(
            f"| {'background worker' if ov['background'] else 'synchronous (default)'} | {ov['steps']} | "
            f"{ov['refits']} | {ov['plain_seconds']:.2f} | {ov['wrapped_seconds']:.2f} | "
            f"{ov['plain_steps_per_second']:.0f} | {ov['overhead_percent']:.2f} | {ov['overhead_us_per_step']:.1f} | "
            f"{ov['refits_us_per_step']:.1f} | {ov['median_block_overhead_us_per_step']:.1f} |"
        )
    lines += [
        "",
        f"Plain and wrapped envs stepped in alternating blocks of {res['overhead'][0]['block']} steps in one "
        "process, so that the drifts of a shared machine hit both alike. Refit times (s): "
        + "; ".join(", ".join(f"{x:.3f}" for x in ov["refit_seconds"]) for ov in res["overhead"]) + ".",
    ]
    pa = res["pause"]
    lines += [
        "",
        f"## Background DirectLiNGAM fit (N_c = {pa['sample_size']}) while stepping HalfCheetah-v5",
        "",
        "| step that starts the fit (ms) | longest step during fit (ms) | p99 during (ms) | median during (ms) "
        "| longest step before (ms) | median before (ms) | steps while fitting | background fit s | synchronous pause s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| {pa['trigger_step_ms']:.2f} | {pa['max_step_ms_during_fit']:.2f} | {pa['p99_step_ms_during_fit']:.3f} | "
        f"{pa['median_step_ms_during_fit']:.3f} | {pa['max_step_ms_before_fit']:.2f} | {pa['median_step_ms_before_fit']:.3f} | "
        f"{pa['steps_while_fitting']} | {pa['background_fit_seconds'] or float('nan'):.2f} | {pa['synchronous_fit_pause_seconds']:.2f} |",
        "",
        f"Weights from the data at step {pa['data_step']} were swapped in at step {pa['applied_step']}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n = 2,000, d = 24 and 44, shorter runs")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--parts", default="estimators,overhead,pause",
        help="comma-separated parts to run (estimators, overhead, pause; or import, wrappers on their own); "
        "the others are kept from an existing results file",
    )
    args = parser.parse_args(argv)
    quick = args.quick
    n = 2_000 if quick else 10_000
    dims = [24, 44] if quick else [24, 44, 68]
    import dagma
    import gymnasium
    import lingam

    res: dict[str, Any] = {
        "quick": quick,
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} CPUs, Python {platform.python_version()}, "
        f"numpy {np.__version__}, lingam {lingam.__version__}, dagma {getattr(dagma, '__version__', '1.1.1')}, "
        f"gymnasium {gymnasium.__version__}",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average_at_start": list(__import__("os").getloadavg()),
    }
    parts = set(args.parts.split(","))
    extra = parts & {"import", "wrappers"}
    if extra:
        if parts - extra:
            parser.error("--parts import / wrappers are run on their own (they write their own files)")
        args.out.mkdir(parents=True, exist_ok=True)
        if "import" in parts:
            print("start-up cost of a reward-row fit:", flush=True)
            one = {**res, "import": bench_import(rounds=3 if quick else 5)}
            one["load_average_at_end"] = list(os.getloadavg())
            (args.out / "bench_causal_import.json").write_text(json.dumps(one, indent=2, default=float) + "\n")
            (args.out / "bench_causal_import.md").write_text(_import_markdown(one))
            print(f"wrote {args.out / 'bench_causal_import'}.json and .md")
        if "wrappers" in parts:
            print("single-env vs vector tracker per step:", flush=True)
            n_steps = 20_000 if quick else 60_000
            one = {**res, "load_average_at_start": list(os.getloadavg()),
                   "wrappers": [bench_wrappers(n_steps, env_name) for env_name in ("null", "HalfCheetah-v5")]}
            one["load_average_at_end"] = list(os.getloadavg())
            stem = "bench_causal_wrappers_quick" if quick else "bench_causal_wrappers"
            (args.out / f"{stem}.json").write_text(json.dumps(one, indent=2, default=float) + "\n")
            (args.out / f"{stem}.md").write_text(_wrappers_markdown(one))
            print(f"wrote {args.out / stem}.json and .md")
        return res
    stem = "bench_causal_quick" if quick else "bench_causal"
    previous = args.out / f"{stem}.json"
    if parts != {"estimators", "overhead", "pause"} and previous.exists():
        res = {**json.loads(previous.read_text()), **res}
    if "estimators" in parts:
        print("estimators:", flush=True)
        res["estimators"] = bench_estimators(n, dims, ["reward-row", "directlingam", "dagma"], set())
        by = {(r["method"], r["d"]): r for r in res["estimators"]}
        res["speedups"] = {
            d: by[("directlingam", d)]["seconds"] / by[("reward-row", d)]["seconds"]
            for d in dims if ("directlingam", d) in by
        }
        print("speed-ups of reward-row over DirectLiNGAM:", {d: round(v) for d, v in res["speedups"].items()})
    if "overhead" in parts:
        print("tracker overhead on HalfCheetah-v5:", flush=True)
        res["overhead"] = [bench_overhead(steps=20_000 if quick else 60_000, background=bg) for bg in (False, True)]
    if "pause" in parts:
        print("background fit pause:", flush=True)
        res["pause"] = bench_pause(sample_size=10_000)
    res["load_average_at_end"] = list(__import__("os").getloadavg())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    (args.out / f"{stem}.md").write_text(_markdown(res))
    print(f"wrote {args.out / stem}.json and .md")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
