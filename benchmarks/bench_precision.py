"""Update throughput of ``--precision fp32`` against ``--precision bf16``.

For each agent (SAC, REDQ, CQL), network size and thread count, one fp32 agent and one
bf16 agent (same seed, same initial weights) are built in ONE process and timed in
interleaved rounds (fp32, bf16, bf16, fp32, ...: the order alternates), so that the load of
other processes on a shared machine hits both alike; only the ratios are meaningful, never
absolute rates across runs. The number reported is the median over rounds of **critic
updates per second** (SAC and CQL: ``agent.update`` calls; REDQ: ``--utd-ratio`` critic
steps per call, counted each), with HalfCheetah-v5 sizes (17 observations, 6 actions) and a
replay buffer (a dataset for CQL) of 10,000 random transitions. Variants without the ACE
plug-ins (``sac``, ``redq``, ``cql``): the plug-ins do not touch the update's arithmetic.

Sizes: ``256x2/256`` (hidden x layers / batch; REDQ's and SB3's), ``512x2/512`` (the
paper's) and ``1024x3/512`` (the authors' code). The CPU model, AMX / AVX512-BF16 presence
(:func:`integrations.common.precision.cpu_bf16_support`), torch's version and the load
average before and after are recorded. On a CPU without AMX bf16 is expected to be slower.

Usage::

    python benchmarks/bench_precision.py                   # full: 3 agents x 3 sizes x {1, 2} threads
    python benchmarks/bench_precision.py --quick           # smoke test: tiny sizes, seconds; writes to a temp dir

Writes ``benchmarks/results/precision.md`` and ``precision.json`` (``--out`` changes the stem).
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
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.common.buffer import ReplayBuffer  # noqa: E402
from integrations.common.datasets import OfflineDataset  # noqa: E402
from integrations.common.precision import cpu_bf16_support, cpu_model  # noqa: E402
from integrations.cql_ace import CQLAgent, CQLConfig, dataset_buffer  # noqa: E402
from integrations.redq_ace import REDQAgent, REDQConfig  # noqa: E402
from integrations.sac_ace import SACAgent, SACConfig  # noqa: E402

OBS_DIM, ACTION_DIM, TRANSITIONS = 17, 6, 10_000
SPACE = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
AGENTS: tuple[str, ...] = ("sac", "redq", "cql")
SIZES: tuple[str, ...] = ("256x2/256", "512x2/512", "1024x3/512")


@dataclass(frozen=True)
class Size:
    """``hidden x layers / batch``."""

    hidden: int
    layers: int
    batch: int

    @classmethod
    def parse(cls, text: str) -> Size:
        """``"512x2/512"`` -> ``Size(512, 2, 512)``.

        Example:
            >>> Size.parse("1024x3/512")
            Size(hidden=1024, layers=3, batch=512)
        """
        try:
            net, batch = text.split("/")
            hidden, layers = net.split("x")
            size = cls(int(hidden), int(layers), int(batch))
        except ValueError:
            raise ValueError(f"a size is HIDDENxLAYERS/BATCH (e.g. 512x2/512), got {text!r}") from None
        if min(size.hidden, size.layers, size.batch) < 1:
            raise ValueError(f"hidden, layers and batch must be >= 1, got {text!r}")
        return size

    def __str__(self) -> str:
        return f"{self.hidden}x{self.layers}/{self.batch}"


def _transitions(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = TRANSITIONS
    return {
        "obs": rng.normal(size=(n, OBS_DIM)), "actions": rng.uniform(-1, 1, (n, ACTION_DIM)),
        "rewards": rng.normal(size=n), "next_obs": rng.normal(size=(n, OBS_DIM)),
        "terminated": np.zeros(n), "truncated": np.zeros(n),
    }


def build(agent: str, size: Size, precision: str, utd_ratio: int) -> tuple[Any, Any, int]:
    """``(agent, buffer, critic steps per update call)`` for one side of a comparison."""
    torch.manual_seed(0)
    common = dict(hidden=size.hidden, layers=size.layers, batch_size=size.batch, device="cpu", progress=False,
                  precision=precision, seed=0)
    data = _transitions()
    if agent == "cql":
        dataset = OfflineDataset(data["obs"], data["actions"], data["rewards"], data["next_obs"],
                                 data["terminated"], data["truncated"], name="random")
        cql = CQLAgent(dataset, SPACE, CQLConfig(algo="cql", **common), torch.device("cpu"))
        return cql, dataset_buffer(dataset, np.zeros(OBS_DIM), np.ones(OBS_DIM), seed=0), 1
    buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, TRANSITIONS, seed=0)
    buffer.add(data["obs"], data["actions"], data["rewards"], data["next_obs"], data["terminated"], data["truncated"])
    if agent == "sac":
        return SACAgent(OBS_DIM, SPACE, SACConfig(algo="sac", **common), torch.device("cpu")), buffer, 1
    if agent == "redq":
        cfg = REDQConfig(algo="redq", utd_ratio=utd_ratio, **common)
        return REDQAgent(OBS_DIM, SPACE, cfg, torch.device("cpu")), buffer, utd_ratio
    raise ValueError(f"unknown agent {agent!r}; choose from {AGENTS}")


def _rate(agent: Any, buffer: Any, calls: int, steps_per_call: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        agent.update(buffer)
    return calls * steps_per_call / (time.perf_counter() - start)


def compare(agent: str, size: Size, threads: int, rounds: int, calls: int, warmup: int, utd_ratio: int) -> dict[str, Any]:
    """fp32 and bf16 critic updates per second of one agent, size and thread count."""
    torch.set_num_threads(threads)
    sides = {p: build(agent, size, p, utd_ratio) for p in ("fp32", "bf16")}
    per_call = sides["fp32"][2]
    calls = max(1, calls // per_call)  # REDQ: about `calls` critic steps per round, as the others
    for a, buf, _ in sides.values():
        for _ in range(max(1, warmup // per_call) if warmup else 0):
            a.update(buf)
    rates: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for r in range(rounds):
        for p in (("fp32", "bf16") if r % 2 == 0 else ("bf16", "fp32")):
            a, buf, per_call = sides[p]
            rates[p].append(_rate(a, buf, calls, per_call))
    med = {p: statistics.median(v) for p, v in rates.items()}
    return {"agent": agent, "size": str(size), "threads": threads, "fp32": med["fp32"], "bf16": med["bf16"],
            "speedup": med["bf16"] / med["fp32"], "rounds": rates}


def machine() -> dict[str, Any]:
    """What the numbers depend on: CPU, its bf16 support, torch, cores."""
    return {"cpu_model": cpu_model(), **cpu_bf16_support(), "torch": torch.__version__,
            "python": platform.python_version(), "cores": os.cpu_count()}


def to_markdown(record: dict[str, Any]) -> str:
    m = record["machine"]
    lines = [
        "# Update throughput: fp32 against bf16 autocast",
        "",
        f"Written by `{record['command']}`.",
        "",
        f"CPU: {m['cpu_model']} ({m['cores']} cores), torch {m['torch']} (capability {m['capability']}); "
        f"AMX bf16: {'yes' if m['amx_bf16'] else 'no'}, AVX512-BF16: {'yes' if m['avx512_bf16'] else 'no'}. "
        f"Load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in record['load_before'])}; "
        f"after: {', '.join(f'{x:.2f}' for x in record['load_after'])}.",
        "",
        "Critic updates per second (median of interleaved rounds; REDQ counts each of its "
        f"{record['settings']['utd_ratio']} critic steps per update), HalfCheetah-v5 sizes, random transitions.",
        "",
        "| agent | hidden x layers / batch | threads | fp32 | bf16 | bf16 / fp32 |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for row in record["results"]:
        lines.append(f"| {row['agent']} | {row['size']} | {row['threads']} | {row['fp32']:.1f} | {row['bf16']:.1f} | "
                     f"{row['speedup']:.2f}x |")
    lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), help="HIDDENxLAYERS/BATCH")
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per side")
    parser.add_argument("--updates", type=int, default=40,
                        help="critic updates per round (REDQ: this many / --utd-ratio update calls)")
    parser.add_argument("--warmup", type=int, default=5, help="untimed update calls per side first")
    parser.add_argument("--utd-ratio", type=int, default=20, help="REDQ's critic steps per update (REDQ: 20)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: sizes 32x2/32, 1 thread, 2 rounds of 2 updates; writes to a temp dir")
    parser.add_argument("--out", default=None, help="file stem of the .md / .json (default "
                        "benchmarks/results/precision; with --quick, a temp dir)")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.threads, args.rounds, args.updates, args.warmup, args.utd_ratio = ["32x2/32"], [1], 2, 2, 1, 2
    for name, value in (("--rounds", args.rounds), ("--updates", args.updates), ("--utd-ratio", args.utd_ratio)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    if args.warmup < 0 or any(t < 1 for t in args.threads):
        parser.error(f"--warmup must be >= 0 and --threads >= 1, got {args.warmup}, {args.threads}")
    try:
        sizes = [Size.parse(s) for s in args.sizes]
    except ValueError as err:
        parser.error(str(err))
    if args.out is not None:
        stem = Path(args.out)
    elif args.quick:
        stem = Path(tempfile.mkdtemp(prefix="bench_precision_")) / "precision_quick"
    else:
        stem = Path(__file__).resolve().parent / "results" / "precision"
    command = "python benchmarks/bench_precision.py " + " ".join(argv if argv is not None else sys.argv[1:])
    load_before = list(os.getloadavg())
    results = []
    with warnings.catch_warnings():  # the "bf16 is slower here" warning: the table says it
        warnings.filterwarnings("ignore", message="--precision bf16", category=RuntimeWarning)
        for threads in args.threads:
            for agent in args.agents:
                for size in sizes:
                    row = compare(agent, size, threads, args.rounds, args.updates, args.warmup, args.utd_ratio)
                    print(f"{agent:5s} {size!s:11s} threads {threads}: fp32 {row['fp32']:8.1f}/s  bf16 "
                          f"{row['bf16']:8.1f}/s  {row['speedup']:.2f}x", flush=True)
                    results.append(row)
    record = {
        "command": command.strip(), "machine": machine(), "load_before": load_before,
        "load_after": list(os.getloadavg()), "quick": bool(args.quick),
        "settings": {"rounds": args.rounds, "updates": args.updates, "warmup": args.warmup,
                     "utd_ratio": args.utd_ratio, "obs_dim": OBS_DIM, "action_dim": ACTION_DIM},
        "results": results,
    }
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2))
    stem.with_suffix(".md").write_text(to_markdown(record))
    print(f"wrote {stem.with_suffix('.md')} and {stem.with_suffix('.json')}")
    return record


if __name__ == "__main__":
    main()
