"""Throughput benchmark of the SAC / ACE reference agent (issue 4, "Proof").

Two measurements, each taken side by side in ONE process with interleaved repetitions
(A, B, A, B, ...), so that the load of other processes on a shared machine hits both sides
alike; only ratios measured this way are meaningful, never absolute times across runs.

1. **Update throughput, ours vs stable-baselines3.** Gradient updates per second of
   ``integrations.sac_ace.SACAgent.update`` (``--algo sac``) against
   ``stable_baselines3.SAC.train(gradient_steps, batch_size)`` at identical settings:
   256x2 actor and twin critics, batch 256, HalfCheetah-v5 sizes (17 observations, 6
   actions), lr 3e-4, gamma 0.99, polyak 0.005, target update every update, automatic
   temperature, both replay buffers pre-filled with the same 10,000 random-policy
   HalfCheetah-v5 transitions. Target: ours >= 1.5x.
2. **ACE overhead, ACE vs our SAC.** Wall time of a short full ``train(...)`` run (same
   networks and batch) with ``--algo ace`` against ``--algo sac``, with the causal interval
   / sample size and the reset interval scaled down so refits and soft resets really happen
   during the run. Reported two ways: the wall-time difference of the side-by-side runs
   (noisy), and the time spent inside the ACE-only calls (``CausalWeights.add`` /
   ``maybe_refit`` and ``DormancyGuidedReset.step``, timed by wrapping them) as a share of
   the ACE run's wall time. Target: ACE overhead <= 5%.

Usage::

    python benchmarks/bench_throughput.py                      # defaults below, ~6 minutes on 2 cores
    python benchmarks/bench_throughput.py --threads 1 2 --rounds 3 --updates 300

Writes ``benchmarks/results/throughput.md`` and ``throughput.json`` (``--name`` changes the
file stem, ``--train-rounds 0`` skips the ACE part).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ace_plug import CausalWeights, DormancyGuidedReset  # noqa: E402
from integrations.common.buffer import ReplayBuffer  # noqa: E402
from integrations.common.envs import make_env  # noqa: E402
from integrations.sac_ace import SACAgent, SACConfig, train  # noqa: E402

ENV = "HalfCheetah-v5"
RESULTS = ROOT / "benchmarks" / "results"


# ----------------------------------------------------------------------------- data


@dataclass
class Transitions:
    """Random-policy transitions of one environment (numpy, float32)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    def __len__(self) -> int:
        return len(self.rewards)


def collect_transitions(n: int, seed: int = 0) -> Transitions:
    """``n`` HalfCheetah-v5 transitions under uniformly random actions."""
    env = make_env(ENV, seed)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    rows: dict[str, list[Any]] = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")}
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        action = rng.uniform(low, high).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (obs, action, reward, next_obs, terminated, truncated), strict=True):
            rows[key].append(value)
        obs = env.reset()[0] if (terminated or truncated) else next_obs
    env.close()
    return Transitions(*(np.asarray(rows[k], dtype=np.float32) for k in rows))


# ----------------------------------------------------------------------------- update throughput


#: Our SAC's settings that match stable-baselines3's SAC (target update every step, learned temperature).
SAC_SETTINGS: dict[str, Any] = dict(algo="sac", layers=2, lr=3e-4, gamma=0.99, polyak=0.005, target_update_interval=1,
                                    init_alpha=1.0, autotune_alpha=True)


def our_config(**overrides: Any) -> SACConfig:
    """Our SAC at stable-baselines3's settings (256x2, batch 256, target update every step)."""
    settings: dict[str, Any] = dict(env=ENV, hidden=256, batch_size=256, device="cpu", progress=False, **SAC_SETTINGS)
    settings.update(overrides)
    return SACConfig(**settings)


def build_ours(data: Transitions, seed: int = 0, hidden: int = 256, batch: int = 256,
               gradients: str = "auto") -> Callable[[int], float]:
    """Our agent and buffer (``gradients``: its ``--gradients``); returns ``run(n) -> seconds`` for ``n`` updates."""
    import gymnasium as gym

    torch.manual_seed(seed)
    space = gym.spaces.Box(-1.0, 1.0, (data.actions.shape[1],), np.float32)
    agent = SACAgent(data.obs.shape[1], space, our_config(seed=seed, hidden=hidden, batch_size=batch,
                                                          gradients=gradients), torch.device("cpu"))
    return update_runner(agent, data, seed)


def update_runner(agent: Any, data: Transitions, seed: int = 0) -> Callable[[int], float]:
    """``run(n) -> seconds`` of ``n`` ``agent.update`` calls on a replay buffer (seeded ``seed``)
    holding ``data``."""
    buffer = ReplayBuffer(data.obs.shape[1], data.actions.shape[1], len(data), seed=seed)
    buffer.add(data.obs, data.actions, data.rewards, data.next_obs, data.terminated, data.truncated)

    def run(n: int) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            agent.update(buffer)
        return time.perf_counter() - t0

    return run


def build_sb3(data: Transitions, seed: int = 0, hidden: int = 256, batch: int = 256) -> Callable[[int], float]:
    """stable-baselines3 SAC with the same transitions; returns ``run(n) -> seconds``."""
    from stable_baselines3 import SAC

    env = make_env(ENV, seed)
    model = SAC(
        "MlpPolicy", env, learning_rate=3e-4, buffer_size=len(data), learning_starts=0, batch_size=batch,
        tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, ent_coef="auto", target_update_interval=1,
        policy_kwargs={"net_arch": [hidden, hidden]}, device="cpu", seed=seed, verbose=0,
    )
    return sb3_runner(model, data, batch)


def sb3_runner(model: Any, data: Transitions, batch: int) -> Callable[[int], float]:
    """A stable-baselines3 off-policy ``model`` with ``data`` in its replay buffer; returns
    ``run(n) -> seconds`` of ``model.train(gradient_steps=n)``."""
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, []))  # train() records metrics; discard them
    rb = model.replay_buffer
    for i in range(len(data)):
        rb.add(data.obs[i : i + 1], data.next_obs[i : i + 1], data.actions[i : i + 1], data.rewards[i : i + 1],
               data.terminated[i : i + 1].astype(bool), [{"TimeLimit.truncated": bool(data.truncated[i])}])

    def run(n: int) -> float:
        t0 = time.perf_counter()
        model.train(gradient_steps=n, batch_size=batch)
        return time.perf_counter() - t0

    return run


def bench_updates(data: Transitions, threads: int, rounds: int, updates: int, warmup: int,
                  hidden: int = 256, batch: int = 256) -> dict[str, Any]:
    """Interleaved rounds ours / SB3 at ``threads`` torch threads; updates per second."""
    torch.set_num_threads(threads)
    runners = {"ours": build_ours(data, hidden=hidden, batch=batch), "sb3": build_sb3(data, hidden=hidden, batch=batch)}
    for run in runners.values():
        run(warmup)
    ups: dict[str, list[float]] = {k: [] for k in runners}
    ratios: list[float] = []
    for r in range(rounds):
        order = list(runners) if r % 2 == 0 else list(reversed(runners))  # alternate who goes first
        this: dict[str, float] = {}
        for name in order:
            this[name] = updates / runners[name](updates)
            ups[name].append(this[name])
        ratios.append(this["ours"] / this["sb3"])
        print(f"  threads={threads} round {r + 1}/{rounds}: ours {this['ours']:.1f} ups, sb3 {this['sb3']:.1f} ups, "
              f"ratio {ratios[-1]:.2f}", flush=True)
    return {
        "threads": threads, "hidden": hidden, "batch": batch, "rounds": rounds, "updates_per_round": updates,
        "ours_ups": ups["ours"], "sb3_ups": ups["sb3"], "ratio_per_round": ratios,
        "ours_ups_median": statistics.median(ups["ours"]), "sb3_ups_median": statistics.median(ups["sb3"]),
        "ratio_median": statistics.median(ratios),
    }


# ----------------------------------------------------------------------------- ACE overhead


class CallTimer:
    """Accumulates wall time spent inside wrapped methods (class-level monkeypatch)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo: list[Callable[[], None]] = []

    def wrap(self, owner: type, name: str) -> None:
        original = getattr(owner, name)
        key = f"{owner.__name__}.{name}"

        @functools.wraps(original)
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[key] = self.seconds.get(key, 0.0) + time.perf_counter() - t0
                self.calls[key] = self.calls.get(key, 0) + 1

        setattr(owner, name, timed)
        self._undo.append(lambda: setattr(owner, name, original))

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()

    def restore(self) -> None:
        for undo in reversed(self._undo):
            undo()
        self._undo.clear()


def train_config(algo: str, args: argparse.Namespace, out: Path) -> SACConfig:
    """A short full training run; ACE's refit and reset schedules scaled to fit in it."""
    return our_config(
        algo=algo, seed=0, total_steps=args.train_steps, learning_starts=args.learning_starts,
        buffer_size=args.train_steps, eval_every=args.train_steps, eval_episodes=1,
        checkpoint_every=args.train_steps, log_every=1_000, out=str(out),
        causal_method="reward-row", causal_interval=args.causal_interval, causal_sample_size=args.causal_sample_size,
        reset_interval=args.reset_interval, reset_start=0, target_update_interval=2,
    )


def bench_ace_overhead(args: argparse.Namespace, threads: int, workdir: Path) -> dict[str, Any]:
    """Interleaved full training runs ACE / SAC; wall-time overhead and ACE-call share."""
    torch.set_num_threads(threads)
    # The estimator stack (lingam, scikit-learn) is imported lazily at the first fit: a
    # one-time cost per process, paid once per training run however long. Pay it here,
    # outside the timed runs, and report it on its own.
    t0 = time.perf_counter()
    warm = CausalWeights(2, sample_size=200, interval=200)
    rng = np.random.default_rng(0)
    warm.add(rng.normal(size=(200, 3)), rng.uniform(-1, 1, (200, 2)), rng.normal(size=200))
    warm.refit()
    warm.close()
    first_fit_s = time.perf_counter() - t0
    timer = CallTimer()
    for owner, name in ((CausalWeights, "add"), (CausalWeights, "maybe_refit"), (DormancyGuidedReset, "step")):
        timer.wrap(owner, name)
    wall: dict[str, list[float]] = {"ace": [], "sac": []}
    ratios: list[float] = []
    inside: list[dict[str, float]] = []
    events: list[dict[str, int]] = []
    try:
        for r in range(args.train_rounds):
            order = ["ace", "sac"] if r % 2 == 0 else ["sac", "ace"]
            this: dict[str, float] = {}
            for algo in order:
                timer.reset()
                t0 = time.perf_counter()
                summary = train(train_config(algo, args, workdir / f"{algo}_{r}"))
                this[algo] = time.perf_counter() - t0
                wall[algo].append(this[algo])
                if algo == "ace":
                    agent = summary["agent"]
                    inside.append(dict(timer.seconds))
                    events.append({
                        "causal_fits": len(agent.ace.history["fits"]),
                        "resets": len(agent.ace.history["resets"]),
                        "updates": agent.updates,
                    })
            ratios.append(this["ace"] / this["sac"] - 1.0)
            share = sum(inside[-1].values()) / this["ace"]
            print(f"  round {r + 1}/{args.train_rounds}: ace {this['ace']:.1f} s, sac {this['sac']:.1f} s, "
                  f"wall overhead {100 * ratios[-1]:+.1f}%, time inside ACE calls {100 * share:.2f}% "
                  f"({events[-1]['causal_fits']} fits, {events[-1]['resets']} resets)", flush=True)
    finally:
        timer.restore()
    shares = [sum(s.values()) / w for s, w in zip(inside, wall["ace"], strict=True)]
    return {
        "threads": threads, "rounds": args.train_rounds, "first_fit_import_s": first_fit_s, "ace_wall_s": wall["ace"], "sac_wall_s": wall["sac"],
        "wall_overhead_per_round": ratios, "wall_overhead_median": statistics.median(ratios),
        "ace_call_seconds_per_round": inside, "ace_call_share_per_round": shares,
        "ace_call_share_median": statistics.median(shares), "events_per_round": events,
    }


# ----------------------------------------------------------------------------- report


def machine_info() -> dict[str, Any]:
    import stable_baselines3

    from integrations.common.precision import cpu_model

    cpu = cpu_model()
    return {
        "cpu": cpu, "cpu_count": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__, "numpy": np.__version__,
        "load_average_at_start": list(os.getloadavg()), "date": time.strftime("%Y-%m-%d %H:%M"),
    }


def write_report(result: dict[str, Any], args: argparse.Namespace) -> str:
    """Markdown report (returned and written next to the JSON)."""
    m = result["machine"]
    lines = [
        "# Throughput: our SAC vs stable-baselines3, ACE vs our SAC",
        "",
        "Generated by `benchmarks/bench_throughput.py` (do not edit by hand).",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {m['cpu']}, {m['cpu_count']} CPUs (shared with other jobs; load average at start "
        f"{', '.join(f'{x:.2f}' for x in m['load_average_at_start'])}), Python {m['python']}, torch {m['torch']}, "
        f"stable-baselines3 {m['stable_baselines3']}, device cpu, {m['date']}.",
        "",
        "Both sides of each comparison run in one process, interleaved (A B, then B A, ...); "
        "medians over rounds. Absolute numbers move with the machine's load; the ratios are the result.",
        "",
        f"## 1. Gradient updates per second ({args.hidden}x2 networks, batch {args.batch}, HalfCheetah-v5 sizes, "
        f"{args.prefill:,} transitions in both buffers, {args.updates} updates per round)",
        "",
        "| torch threads | ours (updates/s) | SB3 (updates/s) | ours / SB3 (median of rounds) | per round | target >= 1.5x |",
        "|---:|---:|---:|---:|---|---|",
    ]
    for u in result["updates"]:
        per_round = ", ".join(f"{x:.2f}" for x in u["ratio_per_round"])
        ok = "met" if u["ratio_median"] >= 1.5 else "NOT met"
        lines.append(f"| {u['threads']} | {u['ours_ups_median']:.1f} | {u['sb3_ups_median']:.1f} | "
                     f"{u['ratio_median']:.2f}x | {per_round} | {ok} |")
    a = result.get("ace")
    if a is not None:
        ev = a["events_per_round"][0]
        lines += [
            "",
            f"## 2. ACE overhead in a full training run ({args.train_steps:,} steps, learning_starts "
            f"{args.learning_starts:,}, reward-row refit every {args.causal_interval:,} steps on "
            f"{args.causal_sample_size:,} transitions, soft reset every {args.reset_interval:,} updates, "
            f"torch threads {a['threads']})",
            "",
            f"Per ACE run: {ev['causal_fits']} causal fits, {ev['resets']} soft resets, {ev['updates']:,} updates. "
            f"Not in the timed runs: the first causal fit of a process imports lingam and scikit-learn, a one-time "
            f"{a['first_fit_import_s']:.1f} s here (paid once per training run, however long; it is paid before "
            "the timed runs so that every round measures the recurring cost).",
            "",
            "| round | ACE wall (s) | SAC wall (s) | wall overhead ACE/SAC - 1 | time inside ACE-only calls / ACE wall |",
            "|---:|---:|---:|---:|---:|",
        ]
        for i, (wa, ws, ov, sh) in enumerate(zip(a["ace_wall_s"], a["sac_wall_s"], a["wall_overhead_per_round"],
                                                  a["ace_call_share_per_round"], strict=True)):
            lines.append(f"| {i + 1} | {wa:.1f} | {ws:.1f} | {100 * ov:+.1f}% | {100 * sh:.2f}% |")
        calls = a["ace_call_seconds_per_round"][0]
        ok = "met" if a["ace_call_share_median"] <= 0.05 else "NOT met"
        lines += [
            f"| median | {statistics.median(a['ace_wall_s']):.1f} | {statistics.median(a['sac_wall_s']):.1f} | "
            f"{100 * a['wall_overhead_median']:+.1f}% | {100 * a['ace_call_share_median']:.2f}% |",
            "",
            "Time inside the ACE-only calls, first round: "
            + ", ".join(f"`{k}` {v:.3f} s" for k, v in sorted(calls.items())) + ".",
            "",
            f"Target ACE overhead <= 5%: **{ok}** by the direct measure (time inside the ACE-only calls). "
            "The wall-time difference of the two runs mixes that cost with machine noise (other jobs share the "
            "2 cores) and with the runs' different trajectories (ACE's weights change the actions), so it is "
            "reported but not used as the verdict.",
        ]
    if result.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result["notes"]]
    text = "\n".join(lines) + "\n"
    return text


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts for the update benchmark")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the update benchmark")
    p.add_argument("--updates", type=int, default=300, help="updates per round and side")
    p.add_argument("--warmup", type=int, default=30, help="untimed updates per side first")
    p.add_argument("--hidden", type=int, default=256, help="hidden units (x2 layers) of both sides' networks")
    p.add_argument("--batch", type=int, default=256, help="minibatch size of both sides")
    p.add_argument("--prefill", type=int, default=10_000, help="transitions in both replay buffers")
    p.add_argument("--train-threads", type=int, default=1, help="torch threads of the ACE-overhead runs")
    p.add_argument("--train-rounds", type=int, default=3, help="interleaved ACE / SAC training rounds (0: skip)")
    p.add_argument("--train-steps", type=int, default=4_000, help="environment steps per training run")
    p.add_argument("--learning-starts", type=int, default=1_000)
    p.add_argument("--causal-interval", type=int, default=1_000)
    p.add_argument("--causal-sample-size", type=int, default=1_000)
    p.add_argument("--reset-interval", type=int, default=1_000)
    p.add_argument("--out", type=Path, default=RESULTS, help="folder of throughput.md / throughput.json")
    p.add_argument("--name", default="throughput", help="file stem of the report: <out>/<name>.md and .json")
    p.add_argument("--note", action="append", default=[], help="free-text note added to the report")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    command = "python benchmarks/bench_throughput.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    result: dict[str, Any] = {"command": command.strip(), "machine": machine_info(), "args": {k: str(v) for k, v in vars(args).items()}}
    print(f"collecting {args.prefill:,} {ENV} transitions", flush=True)
    data = collect_transitions(args.prefill)
    result["updates"] = []
    for threads in args.threads:
        print(f"update throughput, torch threads {threads}", flush=True)
        result["updates"].append(bench_updates(data, threads, args.rounds, args.updates, args.warmup, args.hidden, args.batch))
    if args.train_rounds > 0:
        print(f"ACE overhead: {args.train_rounds} rounds of ace / sac training runs", flush=True)
        with tempfile.TemporaryDirectory(prefix="bench_throughput_") as tmp:
            result["ace"] = bench_ace_overhead(args, args.train_threads, Path(tmp))
    result["notes"] = args.note
    text = write_report(result, args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.md").write_text(text)
    (args.out / f"{args.name}.json").write_text(json.dumps(result, indent=2))
    print("\n" + text)
    return result


if __name__ == "__main__":
    main()
