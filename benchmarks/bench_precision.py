"""Update throughput in fp32 and bf16, side by side, against the machine's matmul rate (issue 41).

Variants, all built in ONE process for each agent, size, population size P and thread
count (same seed, same initial weights), timed in interleaved rounds (the order reverses
every round, so the load of other processes hits all alike; only ratios measured in one
run are meaningful, never absolute rates across runs):

* ``fp32``: ``--precision fp32`` on the default gradients (``--gradients auto``: the
  closed forms of :mod:`integrations.common.analytic`);
* ``bf16``: ``--precision bf16`` on the closed forms: bfloat16 matmuls, float32 master
  weights, Adam and targets (``Spec.low = torch.bfloat16``);
* ``bf16-autocast``: ``--precision bf16 --gradients autograd``: the old path, the update
  under ``torch.autocast`` and ``loss.backward()``.

Agents: SAC, TD3, REDQ and CQL, without the ACE plug-ins (``--algo sac`` etc.: the plug-ins
do not touch the update's arithmetic). CQL's critic step (its conservative penalty), target
and acting are autograd in every variant, only its actor and temperature steps have closed
forms; CQL is offline and has no populations (P = 1 only). Each agent's gradient plan
(``agent.plan.record()``: which back-end each step took) is recorded per variant in the json.

**Updates/s are member updates per second**: a population of P (built as
:func:`integrations.common.population.train_population` builds it: member ``k`` the agent of
seed ``k`` with its own replay buffer, fused by :class:`~integrations.common.population.Population`)
does P member updates per fused ``update``, so its rate is P x fused updates/s. One update is
one ``agent.update`` call: SAC, CQL and TD3 one critic step (TD3 an actor step every 2nd),
REDQ ``--utd-ratio`` critic steps (default **1** here, not REDQ's 20: a G = 20 update at
1024x3/512 with P = 8 takes minutes; its critic step is the same step either way) and one
actor step. HalfCheetah-v5 sizes (17 observations, 6 actions); every member's replay buffer
(CQL: dataset) holds 10,000 random transitions. Sizes are ``hidden x layers / batch``:
``64x2/128``, ``256x2/256`` (REDQ's, SB3's), ``512x2/512`` (the paper's), ``1024x3/512``
(the authors' code); P in ``--population`` (default 1 and 8) and 16 at ``64x2/128``.

Timing: ``--warmup`` untimed updates per variant, then ``--rounds`` rounds; in each every
variant runs as many updates as take about ``--seconds`` (at least one; the count is fixed
per variant from its last warm-up update). Rates are medians over rounds; ``bf16 / fp32`` is
the ratio of the medians, and the json keeps every round's ratio (``paired``).

**The limit.** The update's matmul FLOPs (:func:`integrations.common.fast.update_flops` /
``mlp_flops``, counted as ``benchmarks/bench_update.py``'s :func:`agent_flops` counts them, for any
depth and G; CQL: SAC's count, its penalty's extra critic passes left out, so CQL's share is
a lower bound) over the matmul rate measured in every round, in the middle of it, for both
dtypes (:func:`~integrations.common.fast.matmul_rate` on the update's own shapes:
``bench_update.matmul_shapes``, members x P). ``of limit`` = (FLOPs per update / rate) /
measured time per update: the median over rounds of each round's share, against the fp32 rate
for ``fp32`` and the bf16 rate for both bf16 variants.

**Targets** (issue 41, SAC, ratios in one run): 512x2/512 bf16 >= 4x fp32; 256x2/256 >= 2.5x;
256x2/256 with P = 8 >= 2.5x its fp32 run; 64x2/128 with P = 16 >= 1.5x. The table says
which were met, and by how much the others were missed. ``--profile`` adds torch.profiler's
top operators of the SAC update (bf16, and fp32 beside it) at the largest size measured.

The CPU model, AMX / AVX512-BF16 (:func:`integrations.common.precision.cpu_bf16_support`),
torch's version, the thread count (``--threads``, default 1) and the load average before and
after are recorded, and so is the run's duration. REDQ at 1024x3/512 with P = 8 keeps three
variants of ~0.5 GB per member alive at once: about 15 GB of memory (the other rows far less).

``--device cuda``: the agents, populations, replay-buffer samples and the matmul-rate
products run on the GPU (``cuda``, torch's current device); every timing is taken between
``torch.cuda.synchronize()`` calls (an update's kernels are asynchronous), and the GPU's
name, compute capability, memory and torch's CUDA version are recorded beside the CPU's.
``benchmarks/gpu_check.py`` runs it so (``--out benchmarks/results/precision_cuda``).
Without CUDA, ``--device cuda`` is refused. ``--device cpu`` (the default) is the CPU
benchmark above, unchanged.

Usage::

    python benchmarks/bench_precision.py --profile         # everything: ~20 minutes on one free core, ~15 GB at its peak
    python benchmarks/bench_precision.py --quick           # smoke test: tiny sizes, seconds; writes to a temp dir
    python benchmarks/bench_precision.py --agents sac --sizes 512x2/512 --profile
    python benchmarks/bench_precision.py --device cuda --out benchmarks/results/precision_cuda

Writes ``benchmarks/results/precision.md`` and ``precision.json`` (``--out`` changes the stem).
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
for _p in (ROOT, ROOT / "benchmarks"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from bench_update import matmul_shapes, profile_top  # noqa: E402

from integrations.common import fast  # noqa: E402
from integrations.common.buffer import ReplayBuffer  # noqa: E402
from integrations.common.datasets import OfflineDataset  # noqa: E402
from integrations.common.population import Population, member_configs  # noqa: E402
from integrations.common.precision import cpu_bf16_support, cpu_model  # noqa: E402
from integrations.common.runtime.startup import seed_everything  # noqa: E402
from integrations.cql_ace import CQLAgent, CQLConfig, dataset_buffer  # noqa: E402
from integrations.redq_ace import REDQAgent, REDQConfig  # noqa: E402
from integrations.sac_ace import SACAgent, SACConfig  # noqa: E402
from integrations.td3_ace import TD3Agent, TD3Config  # noqa: E402

OBS_DIM, ACTION_DIM, TRANSITIONS = 17, 6, 10_000
SPACE = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
#: agent -> (class, config class)
CLASSES: dict[str, tuple[Any, Any]] = {"sac": (SACAgent, SACConfig), "td3": (TD3Agent, TD3Config),
                                       "redq": (REDQAgent, REDQConfig), "cql": (CQLAgent, CQLConfig)}
AGENTS: tuple[str, ...] = tuple(CLASSES)
SIZES: tuple[str, ...] = ("64x2/128", "256x2/256", "512x2/512", "1024x3/512")
#: population sizes measured at a size on top of ``--population``
EXTRA_POPULATIONS: dict[str, tuple[int, ...]] = {"64x2/128": (16,)}
#: variant -> (--precision, --gradients)
VARIANTS: dict[str, tuple[str, str]] = {"fp32": ("fp32", "auto"), "bf16": ("bf16", "auto"),
                                        "bf16-autocast": ("bf16", "autograd")}
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
#: issue 41's targets: (agent, size, P, least bf16 / fp32)
TARGETS: tuple[tuple[str, str, int, float], ...] = (
    ("sac", "512x2/512", 1, 4.0), ("sac", "256x2/256", 1, 2.5), ("sac", "256x2/256", 8, 2.5),
    ("sac", "64x2/128", 16, 1.5))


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


# ----------------------------------------------------------------------------- FLOPs and the limit


def update_flops(agent: str, size: Size, utd_ratio: int = 20) -> float:
    """Matmul FLOPs of one member's ``update``: ``bench_update.agent_flops``'s count at any
    depth and G (SAC and CQL: :func:`integrations.common.fast.update_flops`; TD3: its critic
    step and half an actor step through ``Q_1``; REDQ: G critic steps of 10 critics with 2
    target critics, one actor step through all 10).

    Example:
        >>> round(update_flops("sac", Size(64, 2, 128)) / 1e6, 1)
        22.4
    """
    h, layers, b = size.hidden, size.layers, size.batch
    if agent in ("sac", "cql"):
        return float(fast.update_flops(OBS_DIM, ACTION_DIM, h, layers, b))
    td3 = agent == "td3"
    actor_out, critics = (ACTION_DIM, 2) if td3 else (2 * ACTION_DIM, 10)
    step = fast.update_flops(OBS_DIM, ACTION_DIM, h, layers, b, critics=critics, policy_update=False,
                             target_critics=2, actor_out=actor_out)
    actor = (fast.mlp_flops([OBS_DIM] + [h] * layers + [actor_out], b, weight_grad=True, input_grad=False)
             + fast.mlp_flops([OBS_DIM + ACTION_DIM] + [h] * layers + [1], b, weight_grad=False, input_grad=True,
                              members=1 if td3 else critics))
    return float(step + 0.5 * actor) if td3 else float(utd_ratio * step + actor)


def rate_shapes(agent: str, size: Size, population: int) -> list[tuple[int, int, int, int]]:
    """The update's forward matmuls ``(members, m, k, n)``: ``bench_update.matmul_shapes``
    with each further hidden layer's product added and the members times P."""
    base = matmul_shapes(size.hidden, size.batch, OBS_DIM, ACTION_DIM, critics=10 if agent == "redq" else 2,
                         actor_out=ACTION_DIM if agent == "td3" else None)
    hidden_layer = [s for s in base if s[2] == s[3] == size.hidden]  # one per network at 2 layers
    shapes = [s for s in base if s not in hidden_layer] + hidden_layer * (size.layers - 1)
    return [(e * population, m, k, n) for e, m, k, n in shapes]


# ----------------------------------------------------------------------------- building and timing


def _transitions(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = TRANSITIONS
    return {
        "obs": rng.normal(size=(n, OBS_DIM)), "actions": rng.uniform(-1, 1, (n, ACTION_DIM)),
        "rewards": rng.normal(size=n), "next_obs": rng.normal(size=(n, OBS_DIM)),
        "terminated": np.zeros(n), "truncated": np.zeros(n),
    }


def _member(agent: str, cfg: Any) -> tuple[Any, ReplayBuffer]:
    """One agent of ``cfg.seed`` on ``cfg.device`` and its replay buffer (CQL: its dataset's)."""
    seed_everything(cfg.seed)
    device = torch.device(cfg.device)
    cls, _ = CLASSES[agent]
    data = _transitions(cfg.seed)
    if agent == "cql":
        dataset = OfflineDataset(data["obs"], data["actions"], data["rewards"], data["next_obs"],
                                 data["terminated"], data["truncated"], name="random")
        return (cls(dataset, SPACE, cfg, device),
                dataset_buffer(dataset, np.zeros(OBS_DIM), np.ones(OBS_DIM), seed=cfg.seed))
    buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, TRANSITIONS, seed=cfg.seed)
    buffer.add(data["obs"], data["actions"], data["rewards"], data["next_obs"], data["terminated"], data["truncated"])
    return cls(OBS_DIM, SPACE, cfg, device), buffer


def build(agent: str, size: Size, variant: str, population: int = 1, utd_ratio: int = 1,
          device: str = "cpu") -> tuple[Callable[[int], float], dict[str, str]]:
    """``(run, plan)`` of one variant: ``run(n)`` -> seconds of ``n`` (fused) updates, ``plan``
    the agent's ``plan.record()``. ``population > 1``: the members of seeds 0 .. P-1, fused.
    ``device="cuda"``: built on the GPU, ``run`` timed between ``torch.cuda.synchronize()``."""
    cls, cfg_cls = CLASSES[agent]
    precision, gradients = VARIANTS[variant]
    extra: dict[str, Any] = {"utd_ratio": utd_ratio} if agent == "redq" else {}
    if population > 1:
        if cls.POPULATION_UNSUPPORTED:
            raise ValueError(f"{agent} has no populations: {cls.POPULATION_UNSUPPORTED}")
        extra["population"] = population
    cfg = cfg_cls(algo=agent, hidden=size.hidden, layers=size.layers, batch_size=size.batch, device=device,
                  progress=False, precision=precision, gradients=gradients, seed=0, **extra)
    built = [_member(agent, mc) for mc in (member_configs(cfg) if population > 1 else [cfg])]
    if population == 1:
        (one, buffer), = built
        step: Callable[[], Any] = lambda: one.update(buffer)  # noqa: E731
        plan = one.plan
    else:
        pop = Population([a for a, _ in built], [b for _, b in built], networks=cls.NETWORKS, scalars=cls.SCALARS,
                         counters=cls.COUNTERS, seeds=list(range(population)))
        step, plan = pop.update, pop.fused.plan

    def run(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            step()
        return time.perf_counter() - start

    if device == "cpu":
        return run, plan.record()

    def run_synced(n: int) -> float:  # the kernels of n updates, not only their launches
        torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(n):
            step()
        torch.cuda.synchronize()
        return time.perf_counter() - start

    return run_synced, plan.record()


def cuda_matmul_rate(shapes: Sequence[tuple[int, int, int, int]], *, seconds: float = 0.3, repeats: int = 5,
                     dtype: torch.dtype = torch.float32) -> float:
    """:func:`integrations.common.fast.matmul_rate` on the GPU: the same ``addmm`` / ``baddbmm``
    products on CUDA tensors, each timing between ``torch.cuda.synchronize()`` calls (GFLOP/s)."""
    if not shapes:
        raise ValueError("cuda_matmul_rate needs at least one shape")
    ops: list[Callable[[], torch.Tensor]] = []
    flops = 0
    for e, m, k, n in shapes:
        if e == 1:
            x, w, b = (torch.randn(m, k, dtype=dtype, device="cuda"), torch.randn(k, n, dtype=dtype, device="cuda"),
                       torch.randn(n, dtype=dtype, device="cuda"))
            ops.append(functools.partial(torch.addmm, b, x, w))
        else:
            x, w, b = (torch.randn(e, m, k, dtype=dtype, device="cuda"), torch.randn(e, k, n, dtype=dtype, device="cuda"),
                       torch.randn(e, 1, n, dtype=dtype, device="cuda"))
            ops.append(functools.partial(torch.baddbmm, b, x, w))
        flops += 2 * e * m * k * n

    def timed(reps: int) -> float:
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(reps):
            for op in ops:
                op()
        torch.cuda.synchronize()
        return max(time.perf_counter() - t0, 1e-7)

    timed(1)  # cuBLAS's first call of each shape picks its kernel
    reps = max(1, int(seconds / repeats / timed(1)))
    rates = sorted(reps * flops / timed(reps) / 1e9 for _ in range(repeats))
    return rates[len(rates) // 2]


def matmul_rate(shapes: Sequence[tuple[int, int, int, int]], *, seconds: float, dtype: torch.dtype,
                device: str = "cpu") -> float:
    """The matmul rate of one round: :func:`integrations.common.fast.matmul_rate` on the CPU,
    :func:`cuda_matmul_rate` on the GPU (one timing each)."""
    if device == "cpu":
        return fast.matmul_rate(shapes, seconds=seconds, repeats=1, dtype=dtype)
    return cuda_matmul_rate(shapes, seconds=seconds, repeats=1, dtype=dtype)


def measure(agent: str, size: Size, population: int, threads: int, args: argparse.Namespace) -> dict[str, Any]:
    """One table row: every variant's member updates/s, the matmul rates, the shares of the limit."""
    torch.set_num_threads(threads)
    built = {v: build(agent, size, v, population, args.utd_ratio, args.device) for v in VARIANTS}
    runs = {v: r for v, (r, _) in built.items()}
    counts = {}
    for v, run in runs.items():  # warm-up; the last update's time sets the round's count
        run(args.warmup - 1)
        counts[v] = max(1, round(args.seconds / run(1)))
    shapes = rate_shapes(agent, size, population)
    ups: dict[str, list[float]] = {v: [] for v in VARIANTS}
    rates: dict[str, list[float]] = {d: [] for d in DTYPES}
    for r in range(args.rounds):
        order = list(VARIANTS) if r % 2 == 0 else list(reversed(VARIANTS))
        for i, v in enumerate(order):
            if i == len(order) // 2:  # the limit moves with the load: measured in every round
                for d in (DTYPES if r % 2 == 0 else reversed(DTYPES)):
                    rates[d].append(matmul_rate(shapes, seconds=args.rate_seconds, dtype=DTYPES[d],
                                                device=args.device))
            ups[v].append(population * counts[v] / runs[v](counts[v]))
    flops = update_flops(agent, size, args.utd_ratio)
    med = {v: statistics.median(x) for v, x in ups.items()}
    of_limit = {v: statistics.median(u * flops / (g * 1e9) for u, g in zip(x, rates["fp32" if v == "fp32" else "bf16"],
                                                                            strict=True))
                for v, x in ups.items()}
    return {"agent": agent, "size": str(size), "P": population, "threads": threads, **med,
            "speedup": med["bf16"] / med["fp32"], "autocast_speedup": med["bf16-autocast"] / med["fp32"],
            "paired": {v: [a / f for a, f in zip(x, ups["fp32"], strict=True)] for v, x in ups.items() if v != "fp32"},
            "rounds": ups, "fused_updates_per_round": counts, "gflop_per_member_update": flops / 1e9,
            "matmul_gflops": {d: statistics.median(x) for d, x in rates.items()}, "matmul_gflops_rounds": rates,
            "of_limit": of_limit, "plans": {v: plan for v, (_, plan) in built.items()}}


def profile(size: Size, args: argparse.Namespace) -> dict[str, Any]:
    """torch.profiler's top operators of SAC's update at ``size``, bf16 and fp32 (P = 1)."""
    out = {}
    for v in ("bf16", "fp32"):
        run, _ = build("sac", size, v, device=args.device)
        run(args.warmup)
        n = max(3, round(args.seconds / run(1)))
        out[v] = {"updates": n, "top": profile_top(run, n, rows=12)}
        del run
        gc.collect()
    return out


# ----------------------------------------------------------------------------- report


def machine(threads: Sequence[int], device: str = "cpu") -> dict[str, Any]:
    """What the numbers depend on: CPU, its bf16 support, torch, cores, threads; on ``cuda`` the
    GPU too (name, compute capability, memory, bf16 support, torch's CUDA version)."""
    out = {"cpu_model": cpu_model(), **cpu_bf16_support(), "torch": torch.__version__,
           "python": platform.python_version(), "cores": os.cpu_count(), "threads": list(threads), "device": device}
    if device == "cuda":
        props = torch.cuda.get_device_properties(torch.cuda.current_device())
        out["gpu"] = {"name": props.name, "capability": f"{props.major}.{props.minor}",
                      "memory_gib": props.total_memory / 2**30, "multiprocessors": props.multi_processor_count,
                      "bf16": bool(torch.cuda.is_bf16_supported()), "cuda": torch.version.cuda}
    return out


def targets(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 41's targets against this run's bf16 / fp32 ratios (threads: the first measured)."""
    out = []
    for agent, size, pop, least in TARGETS:
        rows = [r for r in results if (r["agent"], r["size"], r["P"]) == (agent, size, pop)]
        row: dict[str, Any] = {"agent": agent, "size": size, "P": pop, "target": least}
        if rows:
            ratio = rows[0]["speedup"]
            row |= {"threads": rows[0]["threads"], "ratio": ratio, "met": ratio >= least,
                    "short_x": max(0.0, least - ratio), "reached": ratio / least,
                    "paired": [min(rows[0]["paired"]["bf16"]), max(rows[0]["paired"]["bf16"])]}
        out.append(row)
    return out


def _verdict(t: dict[str, Any]) -> str:
    if "ratio" not in t:
        return "not measured in this run"
    if t["met"]:
        return "met"
    return f"missed by {t['short_x']:.2f}x ({1 - t['reached']:.0%} short of the target)"


def _gpu_line(gpu: dict[str, Any]) -> str:
    return (f"GPU: {gpu['name']} (compute capability {gpu['capability']}, {gpu['memory_gib']:.0f} GiB, "
            f"{gpu['multiprocessors']} multiprocessors, bf16: {'yes' if gpu['bf16'] else 'no'}), CUDA {gpu['cuda']}: "
            "the updates and the matmul rate ran there (`--device cuda`), every timing between "
            "`torch.cuda.synchronize()` calls.")


def to_markdown(record: dict[str, Any]) -> str:
    m, s = record["machine"], record["settings"]
    load = " / ".join(f"{x:.2f}" for x in record["load_before"]), " / ".join(f"{x:.2f}" for x in record["load_after"])
    lines = [
        "# Update throughput: fp32 against bf16 (closed forms) and bf16 autocast", "",
        f"Written by `{record['command']}` ({record['started']}, {record['minutes']:.1f} minutes).", "",
        f"CPU: {m['cpu_model']} ({m['cores']} cores), torch {m['torch']} (capability {m['capability']}); "
        f"AMX bf16: {'yes' if m['amx_bf16'] else 'no'}, AVX512-BF16: {'yes' if m['avx512_bf16'] else 'no'}; "
        f"torch threads: {', '.join(map(str, m['threads']))}. Load average (1 / 5 / 15 min) before: {load[0]}; "
        f"after: {load[1]}.", "",
        *([_gpu_line(m["gpu"]), ""] if m.get("device") == "cuda" else []),
        "**Member updates per second** (P x fused updates/s; medians over "
        f"{s['rounds']} interleaved rounds of about {s['seconds']:g} s per variant; REDQ's update is "
        f"{s['utd_ratio']} critic step(s) and one actor step), HalfCheetah-v5 sizes, random transitions. "
        "`fp32`: closed-form gradients; `bf16`: closed forms with bfloat16 matmuls; `autocast`: "
        "`--gradients autograd --precision bf16`. `of limit`: (the update's matmul FLOPs / the matmul rate "
        "measured in the same rounds on its shapes, fp32's for fp32, bf16's for both bf16 variants) / the measured "
        "time per update. CQL's critic step is autograd in every variant (its conservative penalty); its FLOPs are "
        "SAC's count (a lower bound).", "",
        "| agent | size | P | threads | fp32 | bf16 | autocast | bf16 / fp32 | autocast / fp32 | of limit fp32 | "
        "of limit bf16 | of limit autocast | matmul GFLOP/s fp32 / bf16 |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in record["results"]:
        lim, g = r["of_limit"], r["matmul_gflops"]
        lines.append(f"| {r['agent']} | {r['size']} | {r['P']} | {r['threads']} | {r['fp32']:.1f} | {r['bf16']:.1f} | "
                     f"{r['bf16-autocast']:.1f} | {r['speedup']:.2f}x | {r['autocast_speedup']:.2f}x | "
                     f"{lim['fp32']:.0%} | {lim['bf16']:.0%} | {lim['bf16-autocast']:.0%} | "
                     f"{g['fp32']:.0f} / {g['bf16']:.0f} |")
    lines += ["", "## Targets (SAC, bf16 / fp32 in this run)", "",
              "| target | measured (rounds' range) | verdict |", "|---|---:|---|"]
    for t in record["targets"]:
        what = f"{t['size']}" + (f", P = {t['P']}" if t["P"] > 1 else "") + f": bf16 >= {t['target']:g}x fp32"
        got = f"{t['ratio']:.2f}x ({t['paired'][0]:.2f}-{t['paired'][1]:.2f})" if "ratio" in t else "-"
        lines.append(f"| {what} | {got} | {_verdict(t)} |")
    lines += ["", "## Gradient plans (`agent.plan.record()`, the first row of each agent; every row's in the json)", ""]
    seen = set()
    for r in record["results"]:
        for v, plan in r["plans"].items():
            if (r["agent"], v) not in seen:
                seen.add((r["agent"], v))
                lines.append(f"- {r['agent']} {v}: " + "; ".join(f"{k}: {x}" for k, x in plan.items()))
    for v, prof in record.get("profile", {}).items():
        lines += ["", f"## Where SAC's {v} update goes ({record['profile_size']}, P = 1, torch.profiler, self CPU time, "
                  f"{prof['updates']} updates)", "", "| operator | ms per update | share | calls per update |",
                  "|---|---:|---:|---:|"]
        lines += [f"| `{t['op'][:60]}` | {t['self_ms']:.2f} | {t['share']:.0%} | {t['calls']:.0f} |" for t in prof["top"]]
    lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), help="HIDDENxLAYERS/BATCH")
    parser.add_argument("--population", nargs="+", type=int, default=None,
                        help=f"population sizes P (default 1 8, --quick 1), and at a size P in {EXTRA_POPULATIONS} "
                        "too (CQL: 1 only)")
    parser.add_argument("--threads", nargs="+", type=int, default=[1])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per variant")
    parser.add_argument("--seconds", type=float, default=1.0, help="about this long per variant and round (>= 1 update)")
    parser.add_argument("--rate-seconds", type=float, default=0.2, help="matmul rate measurement per dtype and round")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates per variant first (>= 1)")
    parser.add_argument("--utd-ratio", type=int, default=1, help="REDQ's critic steps per update (REDQ's own: 20)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="where the agents, populations and matmul-rate products run (cuda: timed between "
                        "torch.cuda.synchronize() calls)")
    parser.add_argument("--profile", action="store_true",
                        help="torch.profiler's top operators of SAC's bf16 and fp32 update at the largest size")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: size 32x2/32, 1 thread, 2 short rounds; writes to a temp dir")
    parser.add_argument("--out", default=None, help="file stem of the .md / .json (default "
                        "benchmarks/results/precision; with --quick, a temp dir)")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.threads, args.rounds, args.seconds, args.rate_seconds, args.warmup = (
            ["32x2/32"], [1], 2, 0.02, 0.01, 1)
    args.population = args.population or ([1] if args.quick else [1, 8])
    for name, value in (("--rounds", args.rounds), ("--warmup", args.warmup), ("--utd-ratio", args.utd_ratio)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    if min(args.threads + args.population) < 1 or min(args.seconds, args.rate_seconds) <= 0:
        parser.error("--threads and --population must be >= 1, --seconds and --rate-seconds > 0")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device cuda: no CUDA device here (torch {torch.__version__}, torch.cuda.is_available() "
                     "is False)")
    try:
        sizes = [Size.parse(s) for s in args.sizes]
    except ValueError as err:
        parser.error(str(err))
    if args.out is not None:
        stem = Path(args.out)
    elif args.quick:
        stem = Path(tempfile.mkdtemp(prefix="bench_precision_")) / "precision_quick"
    else:
        stem = ROOT / "benchmarks" / "results" / "precision"
    command = "python benchmarks/bench_precision.py " + " ".join(argv if argv is not None else sys.argv[1:])
    started, t0, load_before = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), time.perf_counter(), os.getloadavg()
    results, prof = [], {}
    with warnings.catch_warnings():  # the "bf16 is slower here" warning: the table says it
        warnings.filterwarnings("ignore", message="--precision bf16", category=RuntimeWarning)
        for threads in args.threads:
            for agent in args.agents:
                for size in sizes:
                    pops = sorted(set(args.population) | set(EXTRA_POPULATIONS.get(str(size), ())))
                    for pop in pops if agent != "cql" else [1]:
                        start = time.perf_counter()
                        row = measure(agent, size, pop, threads, args)
                        row["seconds"] = time.perf_counter() - start
                        gc.collect()  # the variants' networks go before the next row's are built
                        if args.device == "cuda":
                            torch.cuda.empty_cache()
                        print(f"{agent:4s} {size!s:10s} P={pop:<2d} threads {threads}: fp32 {row['fp32']:8.1f}/s  "
                              f"bf16 {row['bf16']:8.1f}/s ({row['speedup']:.2f}x, {row['of_limit']['bf16']:.0%} of "
                              f"limit)  autocast {row['bf16-autocast']:8.1f}/s ({row['autocast_speedup']:.2f}x)  "
                              f"[{row['seconds']:.1f} s]",
                              flush=True)
                        results.append(row)
        largest = max(sizes, key=lambda s: update_flops("sac", s))
        if args.profile:
            torch.set_num_threads(args.threads[0])
            prof = profile(largest, args)
            for v, p in prof.items():
                print(f"profile, SAC {v} at {largest}: " + "; ".join(
                    f"{t['op'][:40]} {t['self_ms']:.2f} ms ({t['share']:.0%})" for t in p["top"][:8]), flush=True)
    record: dict[str, Any] = {
        "command": command.strip(), "started": started, "minutes": (time.perf_counter() - t0) / 60,
        "machine": machine(args.threads, args.device), "load_before": list(load_before), "load_after": list(os.getloadavg()),
        "quick": bool(args.quick),
        "settings": {"rounds": args.rounds, "seconds": args.seconds, "rate_seconds": args.rate_seconds,
                     "warmup": args.warmup, "utd_ratio": args.utd_ratio, "obs_dim": OBS_DIM, "action_dim": ACTION_DIM},
        "results": results, "targets": targets(results),
    }
    if prof:
        record |= {"profile": prof, "profile_size": str(largest)}
    for t in record["targets"]:
        print(f"target {t['size']} P={t['P']} bf16 >= {t['target']:g}x fp32: "
              + (f"{t['ratio']:.2f}x, " if "ratio" in t else "") + _verdict(t))
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2))
    stem.with_suffix(".md").write_text(to_markdown(record))
    print(f"wrote {stem.with_suffix('.md')} and {stem.with_suffix('.json')}")
    return record


if __name__ == "__main__":
    main()
